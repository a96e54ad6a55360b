"""The MJP design ablation's tables (issue 14), from selected store rows: each design of the
"mjp_design" sweep with its ingredients beside the control and the zero-cost references, and what
each keeps of the objects; each design against each reference and each other design; and the runs
class by class (AP per class). Every builder returns a `Table`, or a `str` saying why it is omitted.
"""

from __future__ import annotations

import pandas as pd

from mjpbench.data.classes import DETECTION_CLASSES
from mjpbench.model.design import DESIGN_INGREDIENTS, LATER_OPTIONS, NAMED_DESIGNS
from mjpbench.report.aggregate import (
    MISSING,
    Selection,
    column,
    compared,
    int_values,
    matched_to,
    primary_views,
    sorted_ratios,
    subset,
)
from mjpbench.report.cells import (
    BuildOptions,
    CONTROL_METHOD,
    DELTA_NOTE,
    DROP_COLUMNS_OUT,
    DROP_NOTE,
    GFLOPS_COLUMN,
    ITERS_COLUMN,
    ITERS_NOTE,
    METHOD_LABELS,
    PREDICTOR_COLUMNS,
    PREDICTOR_NOTE,
    STATS_NOTE,
    at_sweep_ratios,
    budget_note,
    delta_cell,
    iters_text,
    mean_cell,
    method_order,
    mix_notes,
    pairing_note,
    pick_ratio,
    predictor_iters_text,
    seeds_text,
    with_predictor_shares,
)
from mjpbench.report.table import Cell, Column, Table, format_cell
from mjpbench.store import DEFAULT_MATCH_TARGET

# Rows of the design table besides the MJP designs: the control and the content-blind / zero-cost rules.
DESIGN_REFERENCES: tuple[str, ...] = ("anchor_ft", "random", "random_cells", "geometric", "lidar_density",
                                      "feature_magnitude", "oracle")
DESIGN_NOTE = ("Input: what the predictor reads; Supervision: what trains it (L_cons, L_cons weighted by a "
               "box foreground map, a Gaussian box heatmap, or L_cons + KL to the unpruned head); Cells: which "
               "cells top-k ranks (every cell, or occupied ones only); Token cells: which cells score a camera token "
               "(ray: the max along its frustum, the paper's; ground: the cell where its centre ray meets the road); "
               "Pred. grad: what reaches the predictor in "
               "stage 3 (every loss, or its own target only); Schedule: the paper's stages 2-4, or Ada3D's (the "
               "predictor alone, then the backbones under its hard masks on the control's budget and schedule); "
               "each as the run recorded it (? where the row predates that record); Pred. iters: the iterations "
               "that trained the predictor (stages 2 and 3), where a longer stage 2 shows. References (–) are "
               "rules or the control, no predictor.")


def _recorded(group: pd.DataFrame, name: str) -> str:
    """The one value of `name` the rows record; "?" where they do not (rows from before designs
    were recorded), "mixed" where they disagree. A row that records its design but not an option
    added later (`LATER_OPTIONS`) was made before that option existed: it had the default."""
    option = name.removeprefix("info.design.")
    values = set()
    for i in range(len(group)):
        value = group[name].iloc[i] if name in group.columns else None
        if not isinstance(value, str) and option in LATER_OPTIONS:
            first = f"info.design.{DESIGN_INGREDIENTS[0]}"
            if first in group.columns and isinstance(group[first].iloc[i], str):
                value = str(LATER_OPTIONS[option])
        if isinstance(value, str):
            values.add(value)
    return "?" if not values else values.pop() if len(values) == 1 else "mixed"


def design_rows(sel: Selection, task: str = "det") -> tuple[pd.DataFrame, float, int | None] | None:
    """The design ablation's rows (one task's, the MJP designs and `DESIGN_REFERENCES` only, at the
    "mjp_design" sweep ratio with the most of them, its primary view count), that ratio and view
    count; None without an MJP design."""
    pool = subset(at_sweep_ratios(compared(sel.ok, "plain"), "mjp_design"), task=task)
    views = primary_views(pool)
    pool = subset(pool, views=views) if views is not None else pool
    wanted = set(NAMED_DESIGNS) | set(DESIGN_REFERENCES)
    present = {str(m) for m in column(pool, "method")} & wanted
    if not present & set(NAMED_DESIGNS):
        return None
    counts = {r: len({str(m) for m in column(subset(pool, ratio=r), "method")} & wanted) for r in sorted_ratios(pool)}
    ratio = pick_ratio(counts)
    rows = subset(pool, ratio=ratio)
    rows = rows[[str(m) in wanted for m in column(rows, "method")]].reset_index(drop=True)
    return with_predictor_shares(rows), ratio, views


def matched_rows(sel: Selection, ratio: float, views: int | None, task: str, target: str,
                 wanted: set[str]) -> pd.DataFrame:
    """The rows of the `wanted` methods that `compare-methods` matched to `target`'s GFLOPs, at the
    design ablation's ratio and view count."""
    pool = subset(matched_to(sel.ok, target), task=task, ratio=ratio)
    pool = subset(pool, views=views) if views is not None else pool
    return pool[[str(m) in wanted for m in column(pool, "method")]].reset_index(drop=True)


def matched_reference_rows(sel: Selection, ratio: float, views: int | None, task: str = "det",
                           target: str = DEFAULT_MATCH_TARGET) -> pd.DataFrame:
    """The zero-cost references run by `compare-methods` at `target`'s GFLOPs (their drop ratio
    searched to within 5 % of the paper MJP's compute, or with `--match-to` of an MJP design's) at the
    design ablation's ratio and view count: issue 14 states its "+5 over random" targets at matched
    compute, which the plain rows do not spend."""
    return matched_rows(sel, ratio, views, task, target, set(DESIGN_REFERENCES) - {CONTROL_METHOD})


def matched_design_rows(sel: Selection, ratio: float, views: int | None, task: str = "det") -> pd.DataFrame:
    """The MJP designs' runs at the paper MJP's GFLOPs (`compare-methods --methods DESIGN`: the drop
    ratio searched on the design's trained predictor), at the design ablation's ratio and view count.
    A design whose run at r spends that compute already has none."""
    return matched_rows(sel, ratio, views, task, DEFAULT_MATCH_TARGET, set(NAMED_DESIGNS))


# Per task: the metric a contrast table compares, its header and the caption's noun (shared with
# the baseline contrasts), then this table's key and title.
CONTRAST_METRICS = {"det": ("metric.mAP", "mAP", "Detection"), "seg": ("metric.mIoU", "mIoU", "Segmentation")}
CONTRAST_TABLES = {"det": ("design_contrasts", "MJP designs against the references"),
                   "seg": ("design_contrasts_seg", "MJP designs against the references, segmentation")}


def design_contrasts_table(sel: Selection, options: BuildOptions = BuildOptions(), task: str = "det") -> Table | str:
    """Each MJP design against each reference of the design ablation (issue 14's targets: the
    control - 2, random and random cells + 5, above the geometric rule) and against each other
    design (two designs one ingredient apart: what that ingredient buys): mAP (seg: mIoU)
    differences with their intervals, and each run's GFLOPs, since the references do not spend
    MJP's compute. An empty string where the design table is omitted too (its reason is reported
    once), and for seg where no seg design row has a reference beside it."""
    del options  # the paper has no such table
    (metric, metric_label, noun), (table_key, title) = CONTRAST_METRICS[task], CONTRAST_TABLES[task]
    chosen = design_rows(sel, task)
    if chosen is None:
        return ""  # the design table's own omission says why, once (seg: no seg design rows, nothing to say)
    rows, ratio, views = chosen
    methods = {str(m) for m in column(rows, "method")}
    designs = method_order(methods & set(NAMED_DESIGNS))
    references = [m for m in DESIGN_REFERENCES if m in methods]
    matched = matched_reference_rows(sel, ratio, views, task)
    matched_refs = {str(m) for m in column(matched, "method")}
    # references matched to a design's own GFLOPs (compare-methods --match-to DESIGN)
    to_design = {d: matched_reference_rows(sel, ratio, views, task, d) for d in designs if d != DEFAULT_MATCH_TARGET}
    to_design = {d: frame for d, frame in to_design.items() if not frame.empty}
    if not references and not matched_refs and not to_design:
        return "" if task != "det" else "Design contrasts omitted: no reference rows beside the MJP designs."
    short = {"anchor_ft": "control", "random_cells": "random cells", "lidar_density": "LiDAR density",
             "feature_magnitude": "feature magnitude"}
    # Every reference, its run at MJP's GFLOPs where there is one, then every design when there are
    # two or more: (column key, the column's rows, header, LaTeX header).
    against = []
    for ref in DESIGN_REFERENCES:
        name = short.get(ref, ref)
        if ref in references:
            against.append((ref, subset(rows, method=ref), name, name))
        if ref in matched_refs:
            against.append((f"{ref}_matched", subset(matched, method=ref), f"{name} @ MJP's GFLOPs",
                            f"{name} @ MJP's GFLOPs"))
        for design, frame in to_design.items():
            if ref in {str(m) for m in column(frame, "method")}:
                tex = r"\texttt{" + design.replace("_", r"\_") + "}"
                against.append((f"{ref}_matched_{design}", subset(frame, method=ref), f"{name} @ {design}'s GFLOPs",
                                f"{name} @ {tex}'s GFLOPs"))
    if len(designs) > 1:
        against += [(d, subset(rows, method=d), d, r"\texttt{" + d.replace("_", r"\_") + "}") for d in designs]
    columns = [Column("method", "Method", "Method"), Column(metric_label, metric_label, metric_label, "pct"),
               GFLOPS_COLUMN,
               *(Column(f"vs_{key}", f"Δ vs {text}", rf"$\Delta$ vs {tex}", "delta") for key, _, text, tex in against)]
    body: list[tuple[Cell, ...]] = [
        (METHOD_LABELS.get(m, m), mean_cell(subset(rows, method=m), metric, 100.0),
         mean_cell(subset(rows, method=m), "gflops"),
         *(MISSING if key == m else delta_cell(sel, subset(rows, method=m), theirs, metric)
           for key, theirs, _, _ in against))
        for m in designs]
    # Each design's run at the paper MJP's GFLOPs where it has one, against the same columns: the
    # design meets the references at the compute Table III compares, and its own column says what
    # spending less costs it.
    at_mjp = matched_design_rows(sel, ratio, views, task)
    at_mjp_designs = [m for m in designs if not subset(at_mjp, method=m).empty]
    for m in at_mjp_designs:
        ours = subset(at_mjp, method=m)
        body.append((f"{METHOD_LABELS.get(m, m)} @ MJP's GFLOPs", mean_cell(ours, metric, 100.0), mean_cell(ours, "gflops"),
                     *(delta_cell(sel, ours, theirs, metric) for _, theirs, _, _ in against)))
    # the columns' compute, as text: a delta column would sign it
    body.append(("(GFLOPs of the column's run)", MISSING, MISSING,
                 *(format_cell(mean_cell(theirs, "gflops"), "sig") for _, theirs, _, _ in against)))
    caption = (f"{noun} at r = {ratio:.2f} (preset {sel.preset}, predictor views {views}): each MJP design's {metric_label} "
               "minus each reference's and each other design's, in points, paired as Δ is against the control "
               "(over two or more seeds by seed, with one seed by the paired scene bootstrap); * where the 95 % "
               "interval excludes 0. The references drop the same ratio of inputs but not the same compute: the "
               "last row gives the GFLOPs of each column's run.")
    # Said once per column (and per design row at MJP's GFLOPs): a run with fewer seeds than the designs
    # pairs only the shared ones.
    design_seeds = set(int_values(rows[[str(m) in designs for m in column(rows, "method")]], "seed"))
    notes = [n for _, theirs, text, _ in against for n in fewer_seeds(design_seeds, f"Δ vs {text}", theirs, "column")]
    notes += [n for m in at_mjp_designs
              for n in fewer_seeds(design_seeds, f"{m} @ MJP's GFLOPs", subset(at_mjp, method=m), "row")]
    if matched_refs or at_mjp_designs:
        caption += (" \"@ MJP's GFLOPs\" is a run by compare-methods with its drop ratio searched so that its "
                    "GFLOPs are within 5 % of the paper MJP's of the same seed (a design's on its trained "
                    "predictor).")
    if to_design:
        caption += (" A column \"@ D's GFLOPs\" is that rule matched likewise to the design D's GFLOPs "
                    "(compare-methods --match-to D).")
    return Table(table_key, title, caption, tuple(columns), tuple(body), (), tuple(notes))


def fewer_seeds(design_seeds: set[int], what: str, frame: pd.DataFrame, where: str) -> list[str]:
    """A note where `frame`'s run has fewer seeds than the designs it is compared with: each Δ in its
    `where` (column, row) pairs only the seeds both have."""
    have = set(int_values(frame, "seed"))
    if not have or not design_seeds - have:
        return []
    return [f"{what}: that run has seed{'s' if len(have) > 1 else ''} {', '.join(map(str, sorted(have)))} only "
            f"so far, so each Δ in its {where} pairs just the seeds both runs have"
            f"{' (one seed: the paired scene bootstrap)' if len(have) == 1 else ''}."]


def seg_design_contrasts_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """The design contrasts on segmentation (mIoU): issue 14's seg targets are against the same
    control, and a seg reference (random thinning at r) is compared here at its own ratio, where
    Table III shows it beside that method's det rows at MJP's GFLOPs."""
    return design_contrasts_table(sel, options, task="seg")


def design_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """The MJP design ablation (issue 14): every MJP design that ran at the "mjp_design" sweep's ratio
    (det, its primary view count) with its ingredients, beside the control and the references."""
    del options  # the paper has no such table
    chosen = design_rows(sel)
    if chosen is None:
        return "MJP design table omitted: no det rows of an MJP design at an 'mjp_design' sweep ratio."
    rows, ratio, views = chosen
    control = subset(rows, method=CONTROL_METHOD)
    columns = [Column("method", "Method", "Method"), Column("input", "Input", "Input"),
               Column("supervision", "Supervision", "Supervision"), Column("cells", "Cells", "Cells"),
               Column("token_cells", "Token cells", "Token cells"), Column("grad", "Pred. grad", "Pred.\\ grad"),
               Column("schedule", "Schedule", "Schedule"),
               Column("mAP", "mAP", "mAP", "pct"),
               Column("d_mAP", "Δ mAP", r"$\Delta$ mAP", "delta"), Column("NDS", "NDS", "NDS", "pct"),
               *DROP_COLUMNS_OUT[3:], PREDICTOR_COLUMNS[0], ITERS_COLUMN,
               Column("predictor_iters", "Pred. iters", "Pred.\\ iters"), Column("seeds", "Seeds", "Seeds")]
    body: list[tuple[Cell, ...]] = []
    notes: list[str] = []
    for method in method_order({str(m) for m in column(rows, "method")}):
        group = subset(rows, method=method)
        ingredients = ["–"] * len(DESIGN_INGREDIENTS) if method not in NAMED_DESIGNS else [
            _recorded(group, f"info.design.{k}") for k in DESIGN_INGREDIENTS]
        label = METHOD_LABELS.get(method, method)
        delta: Cell = "(control)" if method == CONTROL_METHOD else delta_cell(sel, group, control, "metric.mAP")
        body.append((label, *ingredients, mean_cell(group, "metric.mAP", 100.0), delta, mean_cell(group, "metric.NDS", 100.0),
                     mean_cell(group, "object_voxels_kept", 100.0), mean_cell(group, "object_tokens_kept", 100.0),
                     mean_cell(group, PREDICTOR_COLUMNS[0].key, 100.0), iters_text(group),
                     predictor_iters_text(group) if method in NAMED_DESIGNS else "–", seeds_text(group)))
        if method != CONTROL_METHOD:
            notes += pairing_note(label, group, control) + budget_note(label, group, control)
        notes += mix_notes(f"{method} r={ratio:.2f}", group)
    caption = (f"Detection at r = {ratio:.2f} (preset {sel.preset}, predictor views {views}): each MJP design "
               "changes one ingredient of the paper's (Ada3D, Focal Sparse Conv, DynamicViT), then Ada3D's recipe "
               f"combines them. {DESIGN_NOTE} {DROP_NOTE} {PREDICTOR_NOTE} {STATS_NOTE} {ITERS_NOTE}"
               + (f" {DELTA_NOTE}" if not control.empty else " No control rows here, so no Δ."))
    return Table("design", "MJP design ablation", caption, tuple(columns), tuple(body), (), tuple(notes))


CLASS_HEADERS: dict[str, str] = {"construction_vehicle": "Constr. veh.", "traffic_cone": "Traffic cone"}


def design_classes_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """The design ablation's runs class by class: each detection class's AP, so that a gap in mAP
    can be traced to the classes it comes from (one class the finetune finds on some seeds and not
    on others moves mAP by a tenth of its AP). An empty string where the design table is omitted."""
    del options  # the paper has no such table
    chosen = design_rows(sel)
    if chosen is None:
        return ""  # the design table's own omission says why, once
    rows, ratio, views = chosen
    headers = {c: CLASS_HEADERS.get(c, c.replace("_", " ").capitalize()) for c in DETECTION_CLASSES}
    columns = [Column("method", "Method", "Method"), Column("mAP", "mAP", "mAP", "pct"),
               *(Column(f"AP.{c}", headers[c], headers[c], "pct") for c in DETECTION_CLASSES),
               Column("seeds", "Seeds", "Seeds")]
    body = [(METHOD_LABELS.get(m, m), mean_cell(group, "metric.mAP", 100.0),
             *(mean_cell(group, f"metric.AP.{c}", 100.0) for c in DETECTION_CLASSES), seeds_text(group))
            for m in method_order({str(m) for m in column(rows, "method")})
            for group in [subset(rows, method=m)]]
    caption = (f"Detection at r = {ratio:.2f} (preset {sel.preset}, predictor views {views}): the average "
               "precision of each class (%, nuScenes matching by centre distance, averaged over 0.5, 1, 2 and "
               f"4 m) for the design ablation's runs; mAP is their mean. {STATS_NOTE}")
    return Table("design_classes", "MJP design ablation, class by class", caption, tuple(columns), tuple(body))

