"""The README's headline table: Table III's detection columns, as `mjpbench report` computes them
from the det rows alone (Table III averages GFLOPs over det and seg as the paper does, so a seed
with a seg run would otherwise move its det rows' GFLOPs cells).

`headline.md` is written beside `tables.md`, and `mjpbench report --readme README.md` pastes it
between two marker lines of the README, so the README's headline numbers are the report's and a
test can check that they still are (no number in the README is typed by hand).
"""

from __future__ import annotations

from dataclasses import replace

from mjpbench.errors import InputError
from mjpbench.report.aggregate import Selection, Stat, subset
from mjpbench.report.markdown import markdown_rows
from mjpbench.report.paper_tables import methods_table
from mjpbench.report.table import Cell, Table

HEADLINE_FILE = "headline.md"
# The columns the headline keeps, in Table III's order; a column the table lacks (Δ without a
# control) is left out.
HEADLINE_COLUMNS: tuple[str, ...] = ("method", "ratio", "matched_knob", "gflops", "gflops_vs_control", "mAP",
                                     "d_mAP", "NDS", "object_kept", "object_tokens_kept", "runs")
BEGIN_MARKER = "<!-- headline: made by `mjpbench report --readme`, do not edit -->"
END_MARKER = "<!-- end of headline -->"


def headline_table(sel: Selection) -> Table | None:
    """Table III of `sel`'s det rows, in its columns of `HEADLINE_COLUMNS`; None without a Table III
    (no det rows, or several configurations, where no one table is the headline)."""
    det = replace(sel, ok=subset(sel.ok, task="det"))
    if det.ok.empty:
        return None
    table = methods_table(det)
    if isinstance(table, str):  # why Table III is left out
        return None
    keys = [key for key in HEADLINE_COLUMNS if any(col.key == key for col in table.columns)]
    rows = tuple(tuple(row[table.index(key)] for key in keys) for row in table.rows
                 if _has_value(row[table.index("mAP")]))
    return Table("headline", table.title, table.caption, tuple(table.columns[table.index(k)] for k in keys), rows)


def _has_value(cell: Cell) -> bool:
    return isinstance(cell, Stat) and cell.mean is not None


def headline_markdown(sel: Selection, store: str) -> str | None:
    """The headline as a Markdown pipe table and one line naming the command that made it."""
    table = headline_table(sel)
    if table is None or not table.rows:
        return None
    return ("\n".join(markdown_rows(table)) + "\n\n"
            f"Table III of `mjpbench report --store {store}` over its det runs alone (preset `{sel.preset}`; with "
            "2-9 seeds a cell is the mean ± its 95 % t-interval; Δ is paired against the same-budget control, * where "
            "its interval excludes 0; a method marked (unmatched) has no knob that reaches MJP's GFLOPs, and the "
            "report's notes say how far it stayed; the report's caption says how each column is computed).\n")


def paste_headline(readme: str, headline: str, where: str) -> str:
    """`readme` with the text between its two marker lines replaced by `headline`.

    Raises `InputError` naming `where` when the markers are missing, repeated or out of order."""
    begin, end = readme.count(BEGIN_MARKER), readme.count(END_MARKER)
    if begin != 1 or end != 1 or readme.index(BEGIN_MARKER) > readme.index(END_MARKER):
        raise InputError(f"{where}: needs one line {BEGIN_MARKER!r} and, after it, one line {END_MARKER!r}")
    head, rest = readme.split(BEGIN_MARKER)
    _, tail = rest.split(END_MARKER)
    return f"{head}{BEGIN_MARKER}\n{headline}{END_MARKER}{tail}"


def pasted_headline(readme: str) -> str | None:
    """The text between the README's markers (None without them): what `paste_headline` put there."""
    if readme.count(BEGIN_MARKER) != 1 or readme.count(END_MARKER) != 1:
        return None
    return readme.split(BEGIN_MARKER)[1].split(END_MARKER)[0].removeprefix("\n")
