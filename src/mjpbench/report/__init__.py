"""Reports that mirror the paper, as pure functions of the results store's rows.

    frame = mjpbench.store.load_rows(store)
    out = report_outputs(frame, str(store), with_paper=True)   # {file name: bytes}

Tables are data (`Table`: columns, cells of `Stat` mean ± std) rendered as Markdown and LaTeX;
figures are matplotlib `Figure`s written as reproducible PNGs. The paper's own numbers live in
`paper_reference` and only ever appear in rows labelled as the paper's.
"""

from mjpbench.report.aggregate import Selection, Stat, select_rows, stat
from mjpbench.report.document import Report, build_report, select
from mjpbench.report.figures import pareto_figure, png_bytes, ratio_figure, views_figure
from mjpbench.report.latex import latex_escape, render_latex, render_main
from mjpbench.report.markdown import render_markdown
from mjpbench.report.outputs import ReportOutputs, report_outputs
from mjpbench.report.design_tables import design_table
from mjpbench.report.paper_tables import (
    detection_table,
    failed_table,
    methods_table,
    segmentation_table,
    views_table,
)
from mjpbench.report.table import Column, Table, format_cell

__all__ = [
    "Column", "Report", "ReportOutputs", "Selection", "Stat", "Table", "build_report", "design_table", "detection_table",
    "failed_table", "format_cell", "latex_escape", "methods_table", "pareto_figure", "png_bytes", "ratio_figure",
    "render_latex", "render_main", "render_markdown", "report_outputs", "segmentation_table", "select",
    "select_rows", "stat", "views_figure", "views_table",
]
