"""MJP designs against the model-pruning baselines at the paper MJP's GFLOPs: Table III's claim
("MJP beats the model-pruning baselines at matched compute") as differences with intervals, one
table per task (the paper's Table III has an mAP and an mIoU column).

Table III gives each method's Δ against the same-budget control; whether a design beats a
baseline is the difference of the two, paired by seed (with one common seed, by the paired
scene bootstrap), which the two Δs' intervals do not show. Each baseline's column is its run
by `compare-methods` (its knob searched to the paper MJP's GFLOPs of the same seed); a baseline
no knob brings within 5 % of them is marked "(unmatched)" in its header, as in Table III, since
its Δ compares models of unequal compute.
"""

from __future__ import annotations

from mjpbench.model.design import NAMED_DESIGNS
from mjpbench.report.aggregate import MISSING, Selection, column, int_values, subset
from mjpbench.report.cells import (
    GFLOPS_COLUMN,
    METHOD_LABELS,
    BuildOptions,
    delta_cell,
    mean_cell,
    method_order,
    unmatched_seeds,
)
from mjpbench.report.design_tables import (
    CONTRAST_METRICS,
    design_rows,
    fewer_seeds,
    matched_design_rows,
    matched_rows,
)
from mjpbench.report.table import Cell, Column, Table, format_cell
from mjpbench.store import DEFAULT_MATCH_TARGET

# The registry's model-pruning methods (kind "model"), in Table III's order: the paper's four
# baselines and unstructured magnitude pruning.
MODEL_PRUNING: tuple[str, ...] = ("weight", "filter", "structural", "learned", "magnitude")

# Per task: the table's key and title (the metric compared is `CONTRAST_METRICS`').
BASELINE_CONTRAST_TABLES = {
    "det": ("baseline_contrasts", "MJP designs against the model-pruning baselines"),
    "seg": ("baseline_contrasts_seg", "MJP designs against the model-pruning baselines, segmentation"),
}


def _lower_first(label: str) -> str:
    return label[:1].lower() + label[1:]


def baseline_contrasts_table(sel: Selection, options: BuildOptions = BuildOptions(), task: str = "det") -> Table | str:
    """Each MJP design (at the design ablation's ratio, and at the paper MJP's GFLOPs where it has
    such a run) minus each model-pruning baseline at the paper MJP's GFLOPs, the task's metric in
    points (module docstring). An empty string where no design or no baseline has a row (Table III
    shows what there is)."""
    del options  # the paper has no such table
    (metric, metric_label, noun), (table_key, title) = CONTRAST_METRICS[task], BASELINE_CONTRAST_TABLES[task]
    chosen = design_rows(sel, task)
    if chosen is None:
        return ""
    rows, ratio, views = chosen
    baselines = matched_rows(sel, ratio, views, task, DEFAULT_MATCH_TARGET, set(MODEL_PRUNING))
    against = [(m, subset(baselines, method=m)) for m in MODEL_PRUNING if not subset(baselines, method=m).empty]
    if not against:
        return ""
    designs = method_order({str(m) for m in column(rows, "method")} & set(NAMED_DESIGNS))
    headers = {m: _lower_first(METHOD_LABELS.get(m, m)) + (" (unmatched)" if unmatched_seeds(theirs) else "")
               for m, theirs in against}
    columns = [Column("method", "Method", "Method"), Column(metric_label, metric_label, metric_label, "pct"),
               GFLOPS_COLUMN,
               *(Column(f"vs_{m}", f"Δ vs {headers[m]}", rf"$\Delta$ vs {headers[m]}", "delta") for m, _ in against)]
    ours = [(METHOD_LABELS.get(m, m), subset(rows, method=m)) for m in designs]
    at_mjp = matched_design_rows(sel, ratio, views, task)
    ours += [(f"{METHOD_LABELS.get(m, m)} @ MJP's GFLOPs", subset(at_mjp, method=m)) for m in designs
             if not subset(at_mjp, method=m).empty]
    body: list[tuple[Cell, ...]] = [
        (label, mean_cell(frame, metric, 100.0), mean_cell(frame, "gflops"),
         *(delta_cell(sel, frame, theirs, metric) for _, theirs in against))
        for label, frame in ours]
    # the columns' own metric and compute, as text: a delta column would sign them
    body.append((f"({metric_label} of the column's run)", MISSING, MISSING,
                 *(format_cell(mean_cell(theirs, metric, 100.0), "pct") for _, theirs in against)))
    body.append(("(GFLOPs of the column's run)", MISSING, MISSING,
                 *(format_cell(mean_cell(theirs, "gflops"), "sig") for _, theirs in against)))
    design_seeds = set(int_values(rows[[str(m) in designs for m in column(rows, "method")]], "seed"))
    notes = [n for m, theirs in against for n in fewer_seeds(design_seeds, f"Δ vs {headers[m]}", theirs, "column")]
    if any(unmatched_seeds(theirs) for _, theirs in against):
        notes.append("(unmatched): on at least one seed no knob brings that baseline within 5 % of the paper "
                     "MJP's GFLOPs, so it ran at the knob nearest them (Table III's notes give how far): its "
                     "Δ compares a model that spends more than the design.")
    caption = (f"{noun} at r = {ratio:.2f} (preset {sel.preset}, predictor views {views}): each MJP design's "
               f"{metric_label} minus each model-pruning baseline's, in points, the baseline run by compare-methods "
               "at the paper MJP's GFLOPs of the same seed (its knob searched to within 5 %); paired as Δ is against the "
               "control (over two or more seeds by seed, with one seed by the paired scene bootstrap); * where "
               "the 95 % interval excludes 0. A design's row at r spends its own compute (the GFLOPs column); "
               "its row \"@ MJP's GFLOPs\" is its run with the drop ratio searched on its trained predictor.")
    return Table(table_key, title, caption, tuple(columns), tuple(body), (), tuple(notes))


def seg_baseline_contrasts_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """The baseline contrasts on segmentation (mIoU): Table III's mIoU column as differences."""
    return baseline_contrasts_table(sel, options, task="seg")
