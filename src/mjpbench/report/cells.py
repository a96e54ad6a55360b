"""What every report table shares: the methods' names, labels and order, the comparison's common
columns and notes, and the cell arithmetic on selected rows (means over seeds, Table III's average
over the two tasks, Δ against the same-budget control paired by seed or by scene bootstrap, the
training budgets).
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from mjpbench.report.aggregate import (
    Selection,
    Stat,
    column,
    compared,
    delta_stat,
    int_values,
    is_number,
    mixed_configs,
    sorted_ratios,
    stat,
    subset,
)
from mjpbench.report.intervals import paired_seed_delta, scene_delta
from mjpbench.report.table import Column

MAIN_METHOD = "mjp"
# Table III's order: the paper's four baselines, MJP, then the input-pruning baselines it lacks.
METHOD_ORDER: tuple[str, ...] = ("weight", "filter", "structural", "learned", "magnitude", "mjp", "mjp_std", "mjp_lidar", "mjp_fusedin", "mjp_consfg", "mjp_camheat", "mjp_distill", "mjp_occupied", "mjp_heatmap", "mjp_ada3d", "mjp_ada3d_long", "mjp_ada3d_floor", "mjp_ada3d_sample", "random", "random_cells", "geometric", "lidar_density", "feature_magnitude", "oracle", "anchor_ft")
METHOD_LABELS: dict[str, str] = {
    "weight": "Weight",
    "filter": "Filter",
    "structural": "Structural",
    "learned": "Learning",
    # Unstructured zeros save no dense compute: its GFLOPs column is dense MACs.
    "magnitude": "Magnitude (dense MACs)",
    "mjp": "MJP",
    "mjp_std": "MJP (standardised logits)",
    # The MJP design ablation (sweeps/mjp_design.toml): one ingredient each, then Ada3D's recipe.
    "mjp_lidar": "MJP, LiDAR BEV predictor",
    "mjp_fusedin": "MJP, camera + LiDAR BEV predictor",
    "mjp_consfg": "MJP, foreground-weighted L_cons",
    "mjp_camheat": "MJP, heatmap target",
    "mjp_distill": "MJP, L_cons + head distillation (DynamicViT)",
    "mjp_occupied": "MJP, top-k among occupied cells",
    "mjp_heatmap": "MJP, LiDAR BEV + heatmap + occupied cells (Ada3D)",
    "mjp_ada3d": "MJP, Ada3D's recipe and schedule (predictor alone, then hard finetune)",
    "mjp_ada3d_long": "MJP, Ada3D's recipe and schedule, predictor to its plateau (4x stage 2)",
    "mjp_ada3d_floor": "MJP, Ada3D's recipe and schedule, predictor to its plateau, half the kept units uniform",
    "mjp_ada3d_sample": "MJP, Ada3D's recipe and schedule, predictor to its plateau, Gumbel-top-k sample (T = 1)",
    "random": "Random drop",
    "random_cells": "Random cells",
    "geometric": "Geometric ROI",
    "lidar_density": "LiDAR density",
    "feature_magnitude": "Feature magnitude (SPS-Conv)",
    "oracle": "Oracle (GT)",
    "anchor_ft": "Anchor + finetune (control, nothing pruned)",
}
# The paper's comparison and views-ablation ratio; preferred when several ratios qualify.
PAPER_COMPARISON_RATIO = 0.5
GFLOPS_COLUMN = Column("gflops", "GFLOPs (MACs)", "GFLOPs (MACs)", "sig")
DROP_COLUMNS_OUT: tuple[Column, ...] = (
    Column("drop_voxels", "Drop vox. (%)", r"Drop vox.\ (\%)", "pct"),
    Column("drop_points", "Drop pts (%)", r"Drop pts (\%)", "pct"),
    Column("drop_tokens", "Drop tok. (%)", r"Drop tok.\ (\%)", "pct"),
    Column("object_kept", "Obj. vox. kept (%)", r"Obj.\ vox.\ kept (\%)", "pct"),
    Column("object_tokens_kept", "Obj. tok. kept (%)", r"Obj.\ tok.\ kept (\%)", "pct"),
)
PREDICTOR_COLUMNS: tuple[Column, ...] = (
    Column("predictor_macs", "Pred. MACs (%)", r"Pred.\ MACs (\%)", "pct"),
    Column("predictor_latency", "Pred. lat. (%)", r"Pred.\ lat.\ (\%)", "pct"),
)
PREDICTOR_NOTE = ("Pred.: the pruning predictor's share of the pruned model's MACs and of its batch-1 latency "
                  "(both from the run's own measurement, module by module); 0 where no predictor runs.")
STATS_NOTE = ("Cells: mean over runs (seeds); with 2-9 seeds ± the half-width of the mean's 95 % t-interval "
              "(t(0.975, n - 1) · s / √n), from 10 seeds [low, high] a 95 % percentile bootstrap over seeds.")
CONTROL_METHOD = "anchor_ft"
ITERS_COLUMN = Column("iters", "Iters (all/backbone)", "Iters (all/backbone)")
ITERS_NOTE = ("Iters: training iterations the weights saw, the shared anchor's included, in all / with the "
              "backbones updated (MJP's stage 2 trains only its predictor).")
DELTA_NOTE = ("Δ: the difference from the same-budget control (Anchor + finetune, nothing pruned), in points. "
              "Over two or more seeds: the mean of the per-seed differences (paired by seed) with its 95 % "
              "interval as for cells; with one seed: [low, high] from the paired scene bootstrap over the held-out "
              "scenes (1000 replicates, one fixed RNG seed, the same resamplings for every run), which shows the "
              "evaluation set's noise but not training's. Only the seeds both rows have are paired (a note names "
              "a row with seeds the control lacks). * marks an interval that excludes 0.")
DROP_NOTE = ("Drop: the realized fraction of non-empty LiDAR voxels, LiDAR points and camera tokens removed; "
             "r is the target ratio. Obj. vox. kept: the share of object voxels (centre in a GT box for det, "
             "on a map element for seg) that survive pruning; Obj. tok. kept: the same for camera tokens (frustum "
             "meets a GT box for det, shows a map element for seg); pruning blind to content keeps 1 - r of them.")


@dataclass(frozen=True)
class BuildOptions:
    with_paper: bool = False


def mean_cell(frame: pd.DataFrame, name: str, scale: float = 1.0) -> Stat:
    return stat(column(frame, name)).scaled(scale)


def with_predictor_shares(frame: pd.DataFrame) -> pd.DataFrame:
    """The predictor's share of each row's MACs and latency, as fractions (NaN where none ran)."""
    def share(part: str, whole: str) -> list[float]:
        return [float(p) / float(w) if is_number(p) and is_number(w) and float(w) > 0 else float("nan")
                for p, w in zip(column(frame, part), column(frame, whole))]
    return frame.assign(predictor_macs=share("gflops.predictor", "gflops"),
                        predictor_latency=share("latency_ms.predictor", "latency_ms_median"))


def mix_notes(label: str, frame: pd.DataFrame) -> list[str]:
    hashes = mixed_configs(frame)
    if not hashes:
        return []
    return [f"Warning: {label} averages rows of {len(hashes)} configurations (config_hash {', '.join(hashes)}); "
            "select one sweep with --sweep to separate them."]


def pick_ratio(counts: dict[float, int]) -> float:
    """The ratio with the most distinct methods (or views); ties go to the paper's 0.5, then the
    smallest ratio."""
    best = max(counts.values())
    tied = sorted(r for r, n in counts.items() if n == best)
    return PAPER_COMPARISON_RATIO if PAPER_COMPARISON_RATIO in tied else tied[0]


def sweep_rows(frame: pd.DataFrame, prefix: str) -> pd.DataFrame:
    """Rows of a sweep named `prefix` or `prefix-...` (e.g. "methods-quick")."""
    names = column(frame, "sweep")
    mask = [isinstance(s, str) and (s == prefix or s.startswith(prefix + "-")) for s in names]
    return frame[mask].reset_index(drop=True)


def at_sweep_ratios(frame: pd.DataFrame, prefix: str) -> pd.DataFrame:
    """Every row at a ratio the sweep `prefix` ran, whichever sweep wrote it; empty without such
    a sweep. A run is named by its key, not by the sweep that ran it first: the ratio sweep's
    r = 0.5 row is also the views ablation's 1-view row and Table III's MJP row, and a later sweep
    skips it as done."""
    ratios = set(sorted_ratios(sweep_rows(frame, prefix)))
    mask = [r in ratios for r in column(frame, "ratio")]
    return frame[mask].reset_index(drop=True)


def seed_means(frame: pd.DataFrame, name: str) -> dict[int, float]:
    """Seed -> the mean of `name` over that seed's rows."""
    out = {}
    for seed in int_values(frame, "seed"):
        value = stat(column(subset(frame, seed=seed), name))
        if value.mean is not None:
            out[seed] = value.mean
    return out


def delta_cell(sel: Selection, runs: pd.DataFrame, control: pd.DataFrame, name: str) -> Stat:
    """`name` of `runs` minus the control's, in points: paired by seed over two or more common
    seeds, else by the two runs' scene-bootstrap replicates (see DELTA_NOTE)."""
    mine, theirs = seed_means(runs, name), seed_means(control, name)
    delta = paired_seed_delta(mine, theirs)
    common = sorted(set(mine) & set(theirs))
    if delta is None and len(common) == 1:
        a, b = subset(runs, seed=common[0]), subset(control, seed=common[0])
        boot_a = sel.bootstraps.get(str(a["run_id"].iloc[0])) if len(a) == 1 else None
        boot_b = sel.bootstraps.get(str(b["run_id"].iloc[0])) if len(b) == 1 else None
        metric = name.removeprefix("metric.")
        if boot_a is not None and boot_b is not None and boot_a.pairs_with(boot_b) and metric in boot_a.replicates:
            delta = scene_delta(boot_a.metrics[metric], boot_b.metrics[metric], boot_a.replicates[metric],
                                boot_b.replicates[metric])
    return delta_stat(None if delta is None else delta.scaled(100.0))


def control_at(sel: Selection, task: str, views: int | None, ratio: float) -> pd.DataFrame:
    """The same-budget control's rows for a comparison at `ratio`: its rows at that ratio, else those
    at the ratio where it has the most seeds (ties: the smallest). It prunes nothing, so its ratio
    only names the comparison it was run for; one control serves a whole ratio sweep."""
    rows = subset(compared(sel.ok, "plain"), task=task, method=CONTROL_METHOD)
    rows = subset(rows, views=views) if views is not None else rows
    if rows.empty or not subset(rows, ratio=ratio).empty:
        return subset(rows, ratio=ratio)
    seeds = {r: len(int_values(subset(rows, ratio=r), "seed")) for r in sorted_ratios(rows)}
    return subset(rows, ratio=min(r for r, n in seeds.items() if n == max(seeds.values())))


def budget_pairs(frame: pd.DataFrame) -> set[tuple[int, int]]:
    """The distinct (total, backbone) training iterations of the rows that record them."""
    pairs = zip(column(frame, "budget.total_iters"), column(frame, "budget.backbone_iters"))
    return {(int(t), int(b)) for t, b in pairs if is_number(t) and is_number(b)}


def iters_text(frame: pd.DataFrame) -> str:
    budgets = budget_pairs(frame)
    if not budgets:
        return "–"
    if len(budgets) > 1:
        return "varies"
    total, backbone = next(iter(budgets))
    return f"{total}/{backbone}"


def predictor_iters_text(frame: pd.DataFrame) -> str:
    """The predictor's training iterations the rows record (MJP's stages 2 and 3), one value or "varies"."""
    values = {int(v) for v in column(frame, "budget.predictor_iters") if is_number(v)}
    return "–" if not values else str(values.pop()) if len(values) == 1 else "varies"


def seeds_text(frame: pd.DataFrame) -> str:
    return ", ".join(str(s) for s in int_values(frame, "seed"))


def pairing_note(label: str, runs: pd.DataFrame, control: pd.DataFrame) -> list[str]:
    """A note when a method has seeds the control lacks: its cells average every seed of its own,
    its Δ only the seeds it shares with the control."""
    mine, theirs = set(int_values(runs, "seed")), set(int_values(control, "seed"))
    extra = sorted(mine - theirs)
    if not extra or not theirs:
        return []
    shared = sorted(mine & theirs)
    paired = f"seed{'s' if len(shared) != 1 else ''} {', '.join(map(str, shared))}" if shared else "no seed"
    return [f"{label}: seed{'s' if len(extra) > 1 else ''} {', '.join(map(str, extra))} without a control row yet; "
            f"its cells average seeds {', '.join(map(str, sorted(mine)))}, its Δ pairs {paired}."]


def budget_note(label: str, runs: pd.DataFrame, control: pd.DataFrame) -> list[str]:
    """A note when a method's backbones saw another number of iterations than the control's."""
    mine, theirs = budget_pairs(runs), budget_pairs(control)
    if len(mine) != 1 or len(theirs) != 1 or mine == theirs:
        return []
    (total, backbone), (c_total, c_backbone) = next(iter(mine)), next(iter(theirs))
    if backbone == c_backbone:
        return []
    return [f"{label}: its backbones trained {backbone} iterations ({total} in all), the control's {c_backbone} "
            f"({c_total}); the Δ columns compare unequal backbone budgets."]


def _unmatched_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """The matched runs that missed their target's GFLOPs: the knob cannot reach them within 5 %
    (the weight baseline prunes only the dense tail, magnitude pruning saves no dense MACs), so the
    search ran it at the knob nearest (`match.matched` false)."""
    matched = compared(runs, "matched")
    return matched[[isinstance(ok, bool) and not ok for ok in column(matched, "match.matched")]]


def unmatched_seeds(runs: pd.DataFrame) -> list[int]:
    """The seeds of a method's unmatched runs (`_unmatched_runs`)."""
    return int_values(_unmatched_runs(runs), "seed")


def unmatched_note(label: str, runs: pd.DataFrame) -> list[str]:
    """How far a method's unmatched runs are from their target's GFLOPs (and, where the row has it,
    the theoretical count of its non-zero weights, which no stock kernel realises)."""
    missed = _unmatched_runs(runs)
    seeds = int_values(missed, "seed")
    if not seeds:
        return []

    def times_target(name: str) -> float | None:
        ratios = [float(v) / float(t) for v, t in zip(column(missed, name), column(missed, "match.target_gflops"))
                  if is_number(v) and is_number(t) and float(t) > 0]
        return sum(ratios) / len(ratios) if ratios else None

    spent, theoretical = times_target("gflops"), times_target("gflops_nonzero_theoretical")
    text = (f"{label} (unmatched): on seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))} no knob brings "
            "its GFLOPs within 5 % of the target's, so it ran at the knob nearest them, or at its default where "
            "the knob does not move its GFLOPs")
    if spent is not None:
        text += f": {spent:.2f}x the target's GFLOPs"
    if theoretical is not None:
        text += f" ({theoretical:.2f}x counting only its non-zero weights, which no stock kernel skips)"
    return [text + "; its Δ compares a model that spends more than MJP."]


def method_order(methods: set[str]) -> list[str]:
    known = [m for m in METHOD_ORDER if m in methods]
    return known + sorted(methods - set(known))

