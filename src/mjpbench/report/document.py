"""The report as data: which tables were built, which were omitted and why, the failed runs.

`build_report` is a pure function of the selected rows: the same rows (in any order) give an
equal `Report`, and so byte-identical Markdown, LaTeX and figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from mjpbench.fileio import dumps

from mjpbench.report import paper_reference as paper
from mjpbench.report.aggregate import Selection, select_rows
from mjpbench.report.paper_tables import (
    BuildOptions,
    detection_table,
    failed_table,
    methods_table,
    segmentation_table,
    views_table,
)
from mjpbench.report.table import Table


@dataclass(frozen=True)
class Report:
    preset: str
    tables: tuple[Table, ...]
    omitted: tuple[str, ...]
    failed: Table | None
    rows_ok: int
    rows_failed: int
    with_paper: bool
    paper_statements: tuple[str, ...] = ()  # the paper's ratio-ablation statements (with_paper)


def canonical(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows in a fixed order (by run id) with columns sorted, whatever order they were read in."""
    if frame.empty:
        return frame
    frame = frame[sorted(frame.columns)]
    # Ties in run_id (frames concatenated from several stores) are broken by the whole row's
    # content, so no order of the input leaks into the output.
    content = [dumps(rec) for rec in frame.to_dict("records")]
    run_ids = [str(r) for r in frame["run_id"]] if "run_id" in frame.columns else [""] * len(frame)
    order = sorted(range(len(frame)), key=lambda i: (run_ids[i], content[i]))
    return frame.iloc[order].reset_index(drop=True)


def build_report(sel: Selection, with_paper: bool = False) -> Report:
    """Tables I, II, III and the views table from the selected rows (omitted ones get a note)."""
    options = BuildOptions(with_paper=with_paper)
    tables: list[Table] = []
    omitted: list[str] = []
    for build in (detection_table, segmentation_table, methods_table, views_table):
        result = build(sel, options)
        if isinstance(result, str):
            omitted.append(result)
        else:
            tables.append(result)
    return Report(sel.preset, tuple(tables), tuple(omitted), failed_table(sel), len(sel.ok), len(sel.failed),
                  with_paper, paper.RATIO_STATEMENTS if with_paper else ())


def select(frame: pd.DataFrame, source: str, preset: str | None = None, sweep: str | None = None) -> Selection:
    """`select_rows` on the rows in canonical order (so shuffled inputs give the same report)."""
    sel = select_rows(canonical(frame), source, preset, sweep)
    return Selection(sel.preset, canonical(sel.ok), canonical(sel.failed), sel.source)
