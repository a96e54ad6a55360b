"""The tables that mirror the paper, built from selected store rows.

- Table I (detection): MJP at every ratio present (ratio 0 = the anchor), GFLOPs, latency,
  mAP, NDS, mATE..mAAE.
- Table II (segmentation): the same rows for the seg task, mIoU and the six map classes.
- Table III (methods): every method at the comparison ratio, mAP from det rows, mIoU from seg
  rows, GFLOPs / latency averaged over the two tasks (see `_task_mean`).
- Views: MJP at the views-ablation ratio for each predictor view count.
- Failed runs: listed, never averaged.

The MJP design ablation's tables are in `design_tables`; what every table shares (method names,
columns, notes, the cell arithmetic) in `cells`. Every builder returns a `Table`, or a `str`
saying why the table is omitted (missing data is a note, not an error). Paper rows
(`--with-paper`) come from `paper_reference`, in their own block with source `PAPER_SOURCE`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pandas as pd

from mjpbench.data.classes import MAP_LAYERS
from mjpbench.model.design import BEST_DESIGN, NAMED_DESIGNS
from mjpbench.report import paper_reference as paper
from mjpbench.report.aggregate import (
    DROP_COLUMNS,
    MISSING,
    Selection,
    Stat,
    column,
    compared,
    int_values,
    kinds_chosen,
    preferring,
    primary_views,
    sorted_ratios,
    stat,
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
    MAIN_METHOD,
    METHOD_LABELS,
    PAPER_COMPARISON_RATIO,
    PREDICTOR_COLUMNS,
    PREDICTOR_NOTE,
    STATS_NOTE,
    at_sweep_ratios,
    budget_note,
    control_at,
    delta_cell,
    iters_text,
    mean_cell,
    method_order,
    mix_notes,
    pairing_note,
    pick_ratio,
    unmatched_note,
    unmatched_seeds,
    with_predictor_shares,
)
from mjpbench.report.latency_source import LatencySource, latency_source
from mjpbench.report.table import Cell, Column, Table

MAP_CLASS_HEADERS: dict[str, str] = {
    "drivable_area": "Drivable",
    "ped_crossing": "Ped. Cross",
    "walkway": "Walkway",
    "stop_line": "Stopline",
    "carpark_area": "Carpark",
    "divider": "Divider",
}
DET_ERRORS: tuple[str, ...] = ("mATE", "mASE", "mAOE", "mAVE", "mAAE")

SOURCE_COLUMN = Column("source", "Source", "Source")
GFLOPS_FRACTION_NOTE = ("GFLOPs / control: each seed's GFLOPs over the same seed's control's (every seed has a "
                        "world of its own, so absolute GFLOPs vary between seeds more than between methods), then "
                        "averaged as the other cells.")
GFLOPS_NOTE = ("GFLOPs (MACs): one multiply-accumulate counted as one FLOP (the fvcore/mmcv convention), "
               "averaged over the measured evaluation samples.")
def _source(sel: Selection) -> str:
    return f"ours ({sel.preset})"


def _ratio_label(ratio: float, group: pd.DataFrame) -> str:
    """The paper's row names. Rows kept by the 0.5 threshold (selection "threshold") prune what
    the predictor says rather than exactly r, so r = 0 is no anchor there."""
    if "threshold" in {str(v) for v in column(group, "selection")}:
        return f"MJP (threshold keep, r = {ratio:.2f})"
    return "MJP (Anchor)" if ratio == 0 else f"MJP ({ratio * 100:g}% Pruned)"


def _latency_cells(lat: LatencySource, group: pd.DataFrame, average: Callable[[pd.DataFrame, str], Stat]) -> list[Stat]:
    """The Latency cell and, for the interleaved pass, its "× anchor" cell, averaged like the
    table's other cells (`mean_cell` per task, `_task_mean` across the tasks)."""
    cells = [average(group, lat.field)]
    if lat.ratio_field is not None:
        cells.append(average(group, lat.ratio_field))
    return cells


def _drops(frame: pd.DataFrame) -> list[Stat]:
    return [mean_cell(frame, c, 100.0) for c in DROP_COLUMNS]


def _single_task_notes(rows: list[tuple[str, str]]) -> list[str]:
    """One note per task for the rows that ran only that task (the table averages det and seg). The
    labels are joined by semicolons: an MJP design's label has commas of its own."""
    return [
        f"{'; '.join(label for label, task in rows if task == only)}: only {only} rows, so GFLOPs, latency and "
        f"drops are the {only} task's alone."
        for only in ("det", "seg")
        if any(task == only for _, task in rows)
    ]


def _uneven_tasks_note(label: str, det: pd.DataFrame, seg: pd.DataFrame) -> list[str]:
    """A note for a row whose det and seg runs cover different seeds: its task-averaged cells mix
    seeds with both tasks and seeds with one (the single-task rows have a note of their own)."""
    det_seeds, seg_seeds = int_values(det, "seed"), int_values(seg, "seed")
    if det.empty or seg.empty or det_seeds == seg_seeds:
        return []
    def names(seeds: list[int]) -> str:
        return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))
    return [f"{label}: det runs on {names(det_seeds)}, seg runs on {names(seg_seeds)}, so its GFLOPs, "
            "latency and drops average the two tasks only for the seeds with both."]


def ratio_blocks(sel: Selection, task: str) -> tuple[list[tuple[str, pd.DataFrame]], int | None]:
    """Tables I-II's blocks of rows: the paper's MJP at its primary predictor views, then every other
    MJP design that ran at two or more ratios (a ratio sweep of its own) at the same views, side by
    side; and those views (None without rows of the paper's MJP)."""
    plain = compared(sel.ok, "plain")
    rows = subset(plain, task=task, method=MAIN_METHOD)
    views = primary_views(rows)
    if views is not None:
        rows = subset(rows, views=views)
    blocks = [(MAIN_METHOD, rows)] if not rows.empty else []
    for method in method_order({str(m) for m in column(subset(plain, task=task), "method")} & set(NAMED_DESIGNS)):
        if method == MAIN_METHOD:
            continue
        theirs = subset(plain, task=task, method=method)
        chosen = views if views is not None else primary_views(theirs)
        theirs = subset(theirs, views=chosen) if chosen is not None else theirs
        if len(sorted_ratios(theirs)) >= 2:
            blocks.append((method, theirs))
    return blocks, views


def _ratio_delta(sel: Selection, task: str, views: int | None, group: pd.DataFrame, name: str) -> Stat:
    """Tables I-II's Δ cell: `name` of one ratio's rows minus the same-budget control's."""
    return delta_cell(sel, group, control_at(sel, task, views, sorted_ratios(group)[0]), name)


def _without_empty(columns: list[Column], body: list[tuple[Cell, ...]], key: str) -> tuple[list[Column], list[tuple[Cell, ...]], bool]:
    """`columns` and `body` less the column `key` when none of its cells has a value (a Δ over one seed
    of rows stored without their scene bootstrap), and whether it was kept."""
    keys = [c.key for c in columns]
    if key not in keys:
        return columns, body, False
    i = keys.index(key)
    if any(not isinstance(row[i], Stat) or row[i].mean is not None for row in body):
        return columns, body, True
    return columns[:i] + columns[i + 1:], [row[:i] + row[i + 1:] for row in body], False


RATIO_DELTA_NOTE = ("Δ: the difference from the same-budget control (Anchor + finetune, nothing pruned; its row at "
                    "the same ratio, else its one run, since it prunes nothing), paired as in Table III; the "
                    "anchor row (r = 0) has only the anchor's training, so its Δ is what finetuning adds.")


def _ratio_body(
    sel: Selection, task: str, blocks: list[tuple[str, pd.DataFrame]], lat: LatencySource, options: BuildOptions,
    task_cells: Callable[[pd.DataFrame], list[Cell]],
) -> tuple[list[tuple[Cell, ...]], list[str]]:
    """Tables I-II's rows, one per (block, ratio): label, source, r, GFLOPs, latency, the task's
    metric cells, drops and run count; and the notes on mixed configurations."""
    body: list[tuple[Cell, ...]] = []
    notes: list[str] = list(lat.notes)
    for method, frame in blocks:
        for ratio in sorted_ratios(frame):
            group = subset(frame, ratio=ratio)
            cells: list[Cell] = [_block_label(method, ratio, group)]
            if options.with_paper:
                cells.append(_source(sel))
            cells += [Stat(ratio, None, 1), mean_cell(group, "gflops"), *_latency_cells(lat, group, mean_cell),
                      *task_cells(group), *_drops(group), str(len(group))]
            body.append(tuple(cells))
            where = f"{task} r={ratio:.2f}"
            notes += mix_notes(where if method == MAIN_METHOD else f"{method} {where}", group)
    return body, notes


def _methods_text(blocks: list[tuple[str, pd.DataFrame]]) -> str:
    names = [m for m, _ in blocks] or [MAIN_METHOD]
    return f"method {names[0]}" if len(names) == 1 else f"methods {', '.join(names)}"


def _block_label(method: str, ratio: float, group: pd.DataFrame) -> str:
    if method == MAIN_METHOD:
        return _ratio_label(ratio, group)
    return f"{method} (Anchor)" if ratio == 0 else f"{method} ({ratio * 100:g}% Pruned)"


def _paper_cells(row: paper.PaperRow, columns: tuple[Column, ...], value_keys: dict[str, str]) -> tuple[Cell, ...]:
    cells: list[Cell] = []
    for i, col in enumerate(columns):
        if i == 0:  # the label column (Model / Method)
            cells.append(row.label)
        elif col.key == "source":
            cells.append(paper.PAPER_SOURCE)
        elif col.key == "ratio":
            cells.append(MISSING if row.ratio is None else Stat(row.ratio, None, 1))
        elif col.key in value_keys and value_keys[col.key] in row.values:
            cells.append(Stat(row.values[value_keys[col.key]], None, 1))
        elif col.kind == "text":
            cells.append("")
        else:
            cells.append(MISSING)
    return tuple(cells)


def _assemble(key: str, title: str, caption: str, columns: list[Column], ours: list[tuple[Cell, ...]],
              paper_rows: tuple[paper.PaperRow, ...], value_keys: dict[str, str], options: BuildOptions,
              notes: list[str]) -> Table:
    rows = list(ours)
    blocks: tuple[int, ...] = ()
    if options.with_paper:
        if rows:
            blocks = (len(rows),)
        rows += [_paper_cells(p, tuple(columns), value_keys) for p in paper_rows]
        notes = [*notes, f"Rows marked '{paper.PAPER_SOURCE}' are the paper's published numbers "
                         f"({paper_rows[0].where}; RTX 4090 timings), cited for comparison, not measured here."]
    return Table(key, title, caption, tuple(columns), tuple(rows), blocks, tuple(notes))


@dataclass(frozen=True)
class _RatioRows:
    """What Tables I and II are built from: the task's ratio blocks (`ratio_blocks`) at the primary
    predictor views, their rows together, the latency source they read, and whether the same-budget
    control at the paper's ratio is there to give a Δ column."""

    task: str
    blocks: list[tuple[str, pd.DataFrame]]
    views: int | None
    rows: pd.DataFrame
    lat: LatencySource
    with_delta: bool

    def lead_columns(self, options: BuildOptions) -> list[Column]:
        """The columns before the task's own: model, the paper's source (with `--with-paper`), r,
        GFLOPs and the latency columns."""
        return [Column("model", "Model", "Model"), *([SOURCE_COLUMN] if options.with_paper else []),
                Column("ratio", "r", "$r$", "ratio"), GFLOPS_COLUMN, *self.lat.columns]

    def caption(self, sel: Selection, metrics_text: str, with_delta: bool) -> str:
        if self.rows.empty:
            return f"No successful {self.task} rows of method mjp here; only the paper's reported rows."
        return (f"Preset {sel.preset}, {_methods_text(self.blocks)}, predictor views {self.views}. {metrics_text} "
                f"{GFLOPS_NOTE} {self.lat.caption} {DROP_NOTE} {STATS_NOTE}"
                + (f" {RATIO_DELTA_NOTE}" if with_delta else ""))


def _ratio_rows(sel: Selection, task: str, options: BuildOptions) -> _RatioRows | None:
    """Tables I-II's rows for `task`, or None when the table has nothing to show (no rows of the
    paper's MJP, and no paper rows asked for)."""
    blocks, views = ratio_blocks(sel, task)
    if not blocks and not options.with_paper:
        return None
    rows = pd.concat([frame for _, frame in blocks]) if blocks else sel.ok.iloc[:0]
    with_delta = not rows.empty and not control_at(sel, task, views, PAPER_COMPARISON_RATIO).empty
    return _RatioRows(task, blocks, views, rows, latency_source(rows), with_delta)


def detection_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """Table I: MJP on the det task at every ratio present, at the primary predictor views."""
    ratio_rows = _ratio_rows(sel, "det", options)
    if ratio_rows is None:
        return "Table I (detection) omitted: no successful det rows of method mjp."
    with_delta, views = ratio_rows.with_delta, ratio_rows.views
    columns = [*ratio_rows.lead_columns(options), Column("mAP", "mAP", "mAP", "pct"),
               *([Column("d_mAP", "Δ mAP", r"$\Delta$ mAP", "delta")] if with_delta else []),
               Column("NDS", "NDS", "NDS", "pct"),
               *(Column(e, e, e, "err") for e in DET_ERRORS), *DROP_COLUMNS_OUT, Column("runs", "Runs", "Runs")]
    body, notes = _ratio_body(sel, "det", ratio_rows.blocks, ratio_rows.lat, options, lambda group: [
        mean_cell(group, "metric.mAP", 100.0),
        *([_ratio_delta(sel, "det", views, group, "metric.mAP")] if with_delta else []),
        mean_cell(group, "metric.NDS", 100.0), *(mean_cell(group, f"metric.{e}") for e in DET_ERRORS)])
    columns, body, with_delta = _without_empty(columns, body, "d_mAP")
    caption = ratio_rows.caption(sel, "mAP and NDS in %; mATE..mAAE as the nuScenes devkit reports them.", with_delta)
    value_keys = {"gflops": "gflops", "latency": "latency_ms_median", "mAP": "mAP", "NDS": "NDS",
                  **{e: e for e in DET_ERRORS}}
    return _assemble("detection", "Table I: 3D detection", caption, columns, body, paper.DETECTION, value_keys,
                     options, notes)


def segmentation_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """Table II: MJP on the seg task at every ratio present, mIoU and the six map classes."""
    ratio_rows = _ratio_rows(sel, "seg", options)
    if ratio_rows is None:
        return "Table II (segmentation) omitted: no successful seg rows of method mjp."
    with_delta, views = ratio_rows.with_delta, ratio_rows.views
    columns = [*ratio_rows.lead_columns(options), Column("mIoU", "mIoU", "mIoU", "pct"),
               *([Column("d_mIoU", "Δ mIoU", r"$\Delta$ mIoU", "delta")] if with_delta else []),
               *(Column(f"iou.{c}", MAP_CLASS_HEADERS[c], MAP_CLASS_HEADERS[c], "pct") for c in MAP_LAYERS),
               *DROP_COLUMNS_OUT, Column("runs", "Runs", "Runs")]
    body, notes = _ratio_body(sel, "seg", ratio_rows.blocks, ratio_rows.lat, options, lambda group: [
        mean_cell(group, "metric.mIoU", 100.0),
        *([_ratio_delta(sel, "seg", views, group, "metric.mIoU")] if with_delta else []),
        *(mean_cell(group, f"metric.iou.{c}", 100.0) for c in MAP_LAYERS)])
    columns, body, with_delta = _without_empty(columns, body, "d_mIoU")
    caption = ratio_rows.caption(sel, "IoUs in % (BEVFusion's protocol: best over thresholds 0.35..0.65, mean over "
                                      "the six classes).", with_delta)
    value_keys = {"gflops": "gflops", "latency": "latency_ms_median", "mIoU": "mIoU",
                  **{f"iou.{c}": f"iou.{c}" for c in MAP_LAYERS}}
    return _assemble("segmentation", "Table II: map segmentation", caption, columns, body, paper.SEGMENTATION,
                     value_keys, options, notes)


def _task_mean(frame: pd.DataFrame, name: str, scale: float = 1.0) -> Stat:
    """Table III's "average performance across the tasks": for each seed, the mean of that seed's
    det and seg values (a task with several rows for the seed contributes their mean); then the
    mean (± std) of those per-seed values over seeds. With both tasks at every seed this equals
    the mean of the two per-task means."""
    per_seed: dict[int, list[float]] = {}
    for seed in int_values(frame, "seed"):
        values: list[float] = []
        for task in ("det", "seg"):
            task_stat = stat(column(subset(frame, seed=seed, task=task), name))
            if task_stat.mean is not None:
                values.append(task_stat.mean)
        if values:
            per_seed[seed] = values
    return stat(sum(v) / len(v) for v in per_seed.values()).scaled(scale)


def _task_fraction(frame: pd.DataFrame, control: pd.DataFrame, name: str) -> Stat:
    """`name` as a fraction of the same seed's control, averaged over tasks and seeds as
    `_task_mean` averages: a seed's worlds differ, so its GFLOPs are compared within the seed."""
    per_seed: list[float] = []
    for seed in int_values(frame, "seed"):
        values: list[float] = []
        for task in ("det", "seg"):
            mine = stat(column(subset(frame, seed=seed, task=task), name)).mean
            theirs = stat(column(subset(control, seed=seed, task=task), name)).mean
            if mine is not None and theirs:
                values.append(mine / theirs)
        if values:
            per_seed.append(sum(values) / len(values))
    return stat(per_seed)


MATCHED_KNOB_NOTE = ("Knob @ MJP's GFLOPs: for a method run by compare-methods, the knob its search found so that its "
                     "GFLOPs are within 5 % of the paper MJP's of the same seed (a drop ratio for the input rules and "
                     "the MJP designs, a pruning ratio for the model-pruning baselines), mean over seeds; – where the "
                     "row runs at r with its own compute (MJP, the control, a design whose run at r spends MJP's "
                     "compute already, or a method not matched yet). A method marked (unmatched) has no knob that "
                     "reaches that compute; its note says how far it stayed.")


def methods_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """Table III: each method at the comparison ratio (the "methods" sweep's ratio when the store
    has its rows, else the ratio at which most methods ran)."""
    pool = at_sweep_ratios(sel.ok, "methods")
    from_sweep = not pool.empty
    if not from_sweep:
        pool = sel.ok
    views = primary_views(pool)
    pool = subset(pool, views=views) if views is not None else pool
    counts = {r: len({str(m) for m in column(subset(pool, ratio=r), "method")}) for r in sorted_ratios(pool)}
    if not from_sweep:
        counts = {r: n for r, n in counts.items() if n >= 2}
    if not counts and not options.with_paper:
        return "Table III (methods) omitted: no 'methods' sweep rows and no ratio with two or more methods."
    ratio = pick_ratio(counts) if counts else None
    at_ratio = subset(pool, ratio=ratio) if ratio is not None else pool.iloc[0:0]
    # run both ways on the same task (a method matched on det and run plainly on seg only is not)
    both_ways = _method_tasks(compared(at_ratio, "matched")) & _method_tasks(compared(at_ratio, "plain"))
    twice = sorted({m for m, _ in both_ways})
    # A method run at the comparison ratio and again at MJP's GFLOPs appears here at MJP's GFLOPs
    # (the table's question), never as the average of the two; on a task it was not matched on yet,
    # its plain rows stand in, and a note says so.
    chosen = kinds_chosen(at_ratio, ("matched", "plain"))
    rows = preferring(at_ratio, ("matched", "plain"))
    rows = with_predictor_shares(rows)
    lat = latency_source(rows)
    control = subset(rows, method=CONTROL_METHOD)
    with_delta = not control.empty
    columns = [Column("method", "Method", "Method")]
    if options.with_paper:
        columns.append(SOURCE_COLUMN)
    columns.append(Column("ratio", "r", "$r$", "ratio"))
    # Which rows run at MJP's compute and which at r with their own: said in a column, not only a note,
    # so that a table mixing the two (a lane part-way) cannot be read as all matched.
    with_knob = not compared(rows, "matched").empty
    if with_knob:
        columns.append(Column("matched_knob", "Knob @ MJP's GFLOPs", "Knob @ MJP's GFLOPs", "err"))
    columns.append(Column("mAP", "mAP", "mAP", "pct"))
    if with_delta:
        columns.append(Column("d_mAP", "Δ mAP", r"$\Delta$ mAP", "delta"))
    columns += [Column("NDS", "NDS", "NDS", "pct"), Column("mIoU", "mIoU", "mIoU", "pct")]
    if with_delta:
        columns.append(Column("d_mIoU", "Δ mIoU", r"$\Delta$ mIoU", "delta"))
    columns.append(GFLOPS_COLUMN)
    if with_delta:
        columns.append(Column("gflops_vs_control", "GFLOPs / control", "GFLOPs / control", "frac"))
    columns += [*lat.columns, *DROP_COLUMNS_OUT, *PREDICTOR_COLUMNS, ITERS_COLUMN,
                Column("runs", "Runs (det/seg)", "Runs (det/seg)")]
    body: list[tuple[Cell, ...]] = []
    notes: list[str] = []
    budget_notes: list[str] = []
    single_task: list[tuple[str, str]] = []
    uneven: list[str] = []
    for method in method_order({str(m) for m in column(rows, "method")}):
        group = subset(rows, method=method)
        det, seg = subset(group, task="det"), subset(group, task="seg")
        label = METHOD_LABELS.get(method, method)
        # marked in the row itself, not only in a note: the README's headline copies the rows alone
        cells: list[Cell] = [f"{label} (unmatched)" if unmatched_seeds(group) else label]
        if options.with_paper:
            cells.append(_source(sel))
        cells.append(Stat(float(ratio), None, 1) if ratio is not None else MISSING)
        if with_knob:  # blank for a method without matched runs
            cells.append(mean_cell(compared(group, "matched"), "knob"))
        cells.append(mean_cell(det, "metric.mAP", 100.0))
        is_control = method == CONTROL_METHOD
        if with_delta:
            cells.append("(control)" if is_control else delta_cell(sel, det, subset(control, task="det"), "metric.mAP"))
        cells += [mean_cell(det, "metric.NDS", 100.0), mean_cell(seg, "metric.mIoU", 100.0)]
        if with_delta:
            cells.append("(control)" if is_control else delta_cell(sel, seg, subset(control, task="seg"), "metric.mIoU"))
        cells.append(_task_mean(group, "gflops"))
        if with_delta:
            cells.append(_task_fraction(group, control, "gflops"))
        cells += [*_latency_cells(lat, group, _task_mean),
                  *(_task_mean(group, c, 100.0) for c in DROP_COLUMNS),
                  *(_task_mean(group, c.key, 100.0) for c in PREDICTOR_COLUMNS), iters_text(group), f"{len(det)}/{len(seg)}"]
        body.append(tuple(cells))
        if det.empty or seg.empty:
            single_task.append((label, "det" if seg.empty else "seg"))
        uneven += _uneven_tasks_note(label, det, seg)
        if with_delta and not is_control:
            budget_notes += pairing_note(label, group, control)
            budget_notes += budget_note(label, group, control)
        notes += unmatched_note(label, group)
        notes += mix_notes(f"{method} r={ratio:.2f}" if ratio is not None else method, group)
    notes = _single_task_notes(single_task) + uneven + list(lat.notes) + budget_notes + notes
    if twice:
        notes.append(f"{'; '.join(METHOD_LABELS.get(m, m) for m in method_order(set(twice)))}: run both at r = "
                     f"{ratio:.2f} and at MJP's GFLOPs (compare-methods); shown here at MJP's GFLOPs, in the design "
                     "tables at the same r.")
    if ratio is not None:  # else no row was chosen
        notes += _part_matched_notes(chosen, ratio)
    where = "the 'methods' sweep" if from_sweep else "the ratio at which the most methods ran"
    ratio_text = f"r = {ratio:.2f}" if ratio is not None else "no ratio"
    caption = (f"Methods at {ratio_text} (preset {sel.preset}, predictor views {views}; rows from {where}). "
               "mAP and NDS (%) from det rows, mIoU (%) from seg rows. GFLOPs, latency and drops average the two tasks "
               "as the paper reports the average performance across them: for each seed the mean of its det and "
               "seg runs, then the mean over seeds. "
               f"{GFLOPS_NOTE} {lat.caption} {DROP_NOTE} {PREDICTOR_NOTE} {STATS_NOTE}"
               + f" {ITERS_NOTE}" + (f" {DELTA_NOTE} {GFLOPS_FRACTION_NOTE}" if with_delta else "")
               + (f" {MATCHED_KNOB_NOTE}" if with_knob else ""))
    if not counts:
        caption = ("No 'methods' sweep rows and no ratio with two or more methods here; "
                   "only the paper's reported rows.")
    value_keys = {"gflops": "gflops", "latency": "latency_ms_median", "mAP": "mAP", "mIoU": "mIoU"}
    return _assemble("methods", "Table III: pruning methods", caption, columns, body, paper.METHODS, value_keys,
                     options, notes)


def _method_tasks(frame: pd.DataFrame) -> set[tuple[str, str]]:
    return {(str(m), str(t)) for m, t in zip(column(frame, "method"), column(frame, "task"))}


def _part_matched_notes(chosen: dict[tuple[str, str], str], ratio: float) -> list[str]:
    """A note for each method shown at MJP's GFLOPs on one task and at r with its own compute on
    the other (compare-methods has not matched it there yet): its mAP and mIoU are not of one budget."""
    notes = []
    for method in method_order({m for m, _ in chosen}):
        kinds = {task: chosen.get((method, task), "") for task in ("det", "seg")}
        matched = [t for t, k in kinds.items() if k == "matched"]
        plain = [t for t, k in kinds.items() if k == "plain"]
        if matched and plain:
            notes.append(f"{METHOD_LABELS.get(method, method)}: {'/'.join(matched)} rows at MJP's GFLOPs, "
                         f"{'/'.join(plain)} rows at r = {ratio:.2f} with their own compute (not matched on "
                         f"{'/'.join(plain)} yet), so its GFLOPs and drops average two budgets.")
    return notes


def views_rows(sel: Selection) -> tuple[pd.DataFrame, float | None]:
    """MJP rows of the views ablation: at the "views" sweep's ratio if it ran, else the ratio at
    which the most predictor view counts ran (at least two)."""
    plain = compared(sel.ok, "plain")
    pool = at_sweep_ratios(plain, "views")
    if pool.empty:
        pool = plain
    pool = subset(pool, method=MAIN_METHOD)
    counts = {r: len(int_values(subset(pool, ratio=r), "views")) for r in sorted_ratios(pool)}
    counts = {r: n for r, n in counts.items() if n >= 2}
    if not counts:
        return pool.iloc[0:0], None
    ratio = pick_ratio(counts)
    return subset(pool, ratio=ratio), ratio


def best_design_rows(sel: Selection, ratio: float | None) -> pd.DataFrame:
    """The best MJP design's rows at the views ablation's ratio, at its primary view count: shown
    beside the paper's view counts as one reference level (its predictor may read no camera)."""
    plain = compared(sel.ok, "plain")
    theirs = subset(plain, method=BEST_DESIGN, ratio=ratio) if ratio is not None else plain.iloc[0:0]
    views = primary_views(theirs)
    return subset(theirs, views=views) if views is not None else theirs


def best_design_label(views: int | None) -> str:
    """The best design's label where view counts are the rows: its predictor input when it reads no camera."""
    if NAMED_DESIGNS[BEST_DESIGN].uses_camera:
        return f"{views} ({BEST_DESIGN})"
    return f"– ({BEST_DESIGN}, {NAMED_DESIGNS[BEST_DESIGN].predictor_input} BEV)"


def views_table(sel: Selection, options: BuildOptions = BuildOptions()) -> Table | str:
    """The views ablation as a table: mAP, mIoU, GFLOPs and latency per predictor view count, then
    the best MJP design at the same ratio as a reference row."""
    rows, ratio = views_rows(sel)
    if rows.empty and not options.with_paper:
        return "Views table omitted: no mjp rows with two or more predictor view counts at one ratio."
    best = best_design_rows(sel, ratio)
    lat = latency_source(pd.concat([rows, best]))
    columns = [Column("views", "Views", "Views")]
    if options.with_paper:
        columns.append(SOURCE_COLUMN)
    columns += [Column("ratio", "r", "$r$", "ratio"), Column("mAP", "mAP", "mAP", "pct"),
                Column("mIoU", "mIoU", "mIoU", "pct"), GFLOPS_COLUMN, *lat.columns, *DROP_COLUMNS_OUT,
                Column("runs", "Runs (det/seg)", "Runs (det/seg)")]
    body: list[tuple[Cell, ...]] = []
    notes: list[str] = []
    single_task: list[tuple[str, str]] = []

    def add(label: str, group: pd.DataFrame, where: str, mix_label: str) -> None:
        det, seg = subset(group, task="det"), subset(group, task="seg")
        cells: list[Cell] = [label]
        if options.with_paper:
            cells.append(_source(sel))
        cells += [Stat(float(ratio), None, 1) if ratio is not None else MISSING,
                  mean_cell(det, "metric.mAP", 100.0), mean_cell(seg, "metric.mIoU", 100.0),
                  _task_mean(group, "gflops"), *_latency_cells(lat, group, _task_mean),
                  *(_task_mean(group, c, 100.0) for c in DROP_COLUMNS), f"{len(det)}/{len(seg)}"]
        body.append(tuple(cells))
        if det.empty or seg.empty:
            single_task.append((where, "det" if seg.empty else "seg"))
        notes.extend(_uneven_tasks_note(where, det, seg))
        notes.extend(mix_notes(mix_label, group))

    for views in int_values(rows, "views"):
        add(str(views), subset(rows, views=views), f"{views} views", f"views={views}")
    blocks: tuple[int, ...] = ()
    if not rows.empty and not best.empty:
        blocks = (len(body),)
        add(best_design_label(primary_views(best)), best, BEST_DESIGN, BEST_DESIGN)
    notes = _single_task_notes(single_task) + list(lat.notes) + notes
    caption = (f"Preset {sel.preset}, method mjp"
               f"{f', r = {ratio:.2f}' if ratio is not None else ''}. mAP (%) from det rows, mIoU (%) from seg "
               "rows; GFLOPs, latency and drops averaged over the two tasks as in Table III. "
               f"{GFLOPS_NOTE} {lat.caption} {STATS_NOTE}")
    if len(body) > len(int_values(rows, "views")):
        caption += (f" Below the rule: the best MJP design, {BEST_DESIGN} ({METHOD_LABELS[BEST_DESIGN]}), at the "
                    "same ratio" + ("; its predictor reads no camera view, so it is one level, not a curve."
                                    if not NAMED_DESIGNS[BEST_DESIGN].uses_camera else "."))
    if rows.empty:
        caption = ("No mjp rows with two or more view counts at one ratio here; "
                   "only the paper's reported end points.")
    table = Table("views", "Predictor views ablation", caption, tuple(columns), tuple(body), blocks, tuple(notes))
    if not options.with_paper:
        return table
    v = paper.VIEWS
    paper_rows: list[tuple[Cell, ...]] = []
    for i, count in enumerate(v.views):
        values = {"ratio": v.ratio, "mAP": v.mAP[i], "mIoU": v.mIoU[i], "gflops": v.gflops[i], "latency": v.latency_ms[i]}
        cells = []
        for col in columns:
            if col.key == "views":
                cells.append(str(count))
            elif col.key == "source":
                cells.append(paper.PAPER_SOURCE)
            elif col.key in values:
                cells.append(Stat(values[col.key], None, 1))
            elif col.kind == "text":
                cells.append("")
            else:
                cells.append(MISSING)
        paper_rows.append(tuple(cells))
    blocks = (*blocks, len(body)) if body else ()
    notes.append(f"Rows marked '{paper.PAPER_SOURCE}': the end points the paper's text quotes "
                 f"(§Views): {v.statement}")
    return Table("views", table.title, caption, tuple(columns), tuple(body) + tuple(paper_rows), blocks, tuple(notes))


def failed_table(sel: Selection) -> Table | None:
    """Failed runs, by run id, with their error (None when there are none)."""
    if sel.failed.empty:
        return None
    frame = sel.failed.sort_values("run_id", kind="stable").reset_index(drop=True)
    columns = (Column("run_id", "Run", "Run"), Column("task", "Task", "Task"), Column("method", "Method", "Method"),
               Column("ratio", "r", "$r$", "ratio"), Column("views", "Views", "Views"), Column("seed", "Seed", "Seed"),
               Column("error", "Error", "Error"))
    rows = []
    for rec in frame.to_dict("records"):
        ratio = rec.get("ratio")
        rows.append((str(rec.get("run_id")), str(rec.get("task", "")), str(rec.get("method", "")),
                     Stat(float(ratio), None, 1) if ratio is not None and ratio == ratio else MISSING,
                     _int_text(rec.get("views")), _int_text(rec.get("seed")), _error_text(rec.get("error"))))
    return Table("failed", "Failed runs", f"Runs recorded as failed (preset {sel.preset}); never averaged into the tables.",
                 columns, tuple(rows))


def _int_text(value: object) -> str:
    try:
        return str(int(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return ""


def _error_text(value: object) -> str:
    if value is None or value != value:
        return "(no error recorded)"
    return " ".join(str(value).split())

