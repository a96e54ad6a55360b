"""Every output file of `mjpbench report` as bytes, from the store rows alone.

`report_outputs` is pure: it reads nothing but the DataFrame and writes nothing; the CLI writes
the returned files (atomically) into the output folder. Equal rows, in any order, give equal bytes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import pandas as pd

from mjpbench.metrics.evidence import Bootstrap

from mjpbench.report.document import Report, build_report, select, variant_slug, variants
from mjpbench.report.figures import FIGURES, png_bytes
from mjpbench.report.headline import HEADLINE_FILE, headline_markdown
from mjpbench.report.latex import render_latex, render_main
from mjpbench.report.markdown import render_markdown
from mjpbench.report.table import Table

MARKDOWN_FILE = "tables.md"
LATEX_FILE = "tables.tex"
LATEX_MAIN_FILE = "main.tex"


@dataclass(frozen=True)
class ReportOutputs:
    report: Report
    files: dict[str, bytes]  # file name (inside the output folder) -> content, in writing order
    notes: tuple[str, ...]  # tables and figures omitted, and why


def report_outputs(
    frame: pd.DataFrame,
    source: str,
    *,
    preset: str | None = None,
    sweep: str | None = None,
    with_paper: bool = False,
    markdown: bool = True,
    latex: bool = True,
    figures: bool = True,
    bootstraps: Mapping[str, Bootstrap] | None = None,
    paper_scale: Table | None = None,
) -> ReportOutputs:
    """The report's files. `source` names the rows' origin in error messages (the store path);
    `bootstraps` are the runs' scene-bootstrap replicates by run id (`store.load_bootstraps`);
    `paper_scale` is the paper-preset cost table (`report.paper_scale`), added to the tables.

    Raises `InputError` when there are no rows (or none of the chosen preset / sweep)."""
    sel = select(frame, source, preset, sweep, bootstraps)
    report = build_report(sel, with_paper, paper_scale)
    files: dict[str, bytes] = {}
    notes = list(report.omitted)
    if markdown:
        files[MARKDOWN_FILE] = render_markdown(report).encode()
        headline = headline_markdown(sel, source)
        if headline is not None:
            files[HEADLINE_FILE] = headline.encode()
    if latex:
        files[LATEX_FILE] = render_latex(report).encode()
        files[LATEX_MAIN_FILE] = render_main(LATEX_FILE.removesuffix(".tex")).encode()
    if figures:
        parts = variants(sel)
        for label, part in parts:
            for name, make in FIGURES.items():
                fig = make(part)
                if len(parts) > 1:  # one figure per variant, never averaged together
                    name = name.replace(".png", f"-{variant_slug(label)}.png")
                    fig = fig if not isinstance(fig, str) else f"[{label}] {fig}"
                if isinstance(fig, str):
                    notes.append(fig)
                else:
                    files[name] = png_bytes(fig)
    return ReportOutputs(report, files, tuple(notes))
