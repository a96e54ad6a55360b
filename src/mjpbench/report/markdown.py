"""The report as Markdown (`tables.md`): one pipe table per paper table, captions, notes, the
tables that were omitted and why, and the failed runs."""

from __future__ import annotations

from mjpbench.report import paper_reference as paper
from mjpbench.report.document import Report
from mjpbench.report.table import Table


def _escape(text: str) -> str:
    # A pipe would end the cell; newlines would end the row.
    return " ".join(text.replace("|", r"\|").split())


def markdown_rows(table: Table) -> list[str]:
    """The table's lines as a GitHub pipe table: header, alignment, one line per row."""
    header = "| " + " | ".join(_escape(c.header) for c in table.columns) + " |"
    align = "| " + " | ".join("---" if c.kind == "text" else "---:" for c in table.columns) + " |"
    return [header, align, *("| " + " | ".join(_escape(cell) for cell in row) + " |" for row in table.formatted())]


def markdown_table(table: Table) -> str:
    """A table as a GitHub pipe table with its caption and notes.

    Paper rows are separated from ours by their Source column (pipe tables have no rules)."""
    lines = [f"## {table.title}", "", _escape(table.caption), "", *markdown_rows(table)]
    if table.notes:
        lines += ["", *(f"- {_escape(n)}" for n in table.notes)]
    return "\n".join(lines) + "\n"


def render_markdown(report: Report) -> str:
    lines = [
        "# mjpbench report",
        "",
        f"Preset `{report.preset}`: {report.rows_ok} successful runs, {report.rows_failed} failed. "
        "Every number below is computed from the results store's rows"
        + (f", except rows marked '{paper.PAPER_SOURCE}'." if report.with_paper else "."),
        "",
    ]
    parts = ["\n".join(lines)]
    parts += [markdown_table(t) for t in report.tables]
    if report.paper_statements:
        parts.append("## Cropping-ratio ablation: " + paper.PAPER_SOURCE + "\n\n"
                     "The paper's ratio figure has no numbers in its source; its text states:\n\n"
                     + "\n".join(f"- {s}" for s in report.paper_statements) + "\n")
    if report.omitted:
        parts.append("## Omitted\n\n" + "\n".join(f"- {_escape(n)}" for n in report.omitted) + "\n")
    if report.failed is not None:
        parts.append(markdown_table(report.failed))
    else:
        parts.append("## Failed runs\n\nNone.\n")
    return "\n".join(parts)
