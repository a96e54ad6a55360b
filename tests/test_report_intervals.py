"""Intervals in the report: a 3-seed store's cells and Table III's Δ-vs-control, checked against
hand-computed t-intervals; one-seed Δ from the stored scene-bootstrap replicates; the report CLI
reads them from the store."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_report import frame_of, make_row

from mjpbench.metrics.evidence import Bootstrap, save_bootstrap
from mjpbench.report import methods_table, select
from mjpbench.report.intervals import T_975, paired_seed_delta, seed_interval
from mjpbench.store import bootstrap_path, load_bootstraps, write_row

T2 = 4.302652729749464  # t(0.975, 2): three seeds

# seed -> det mAP of each method; the control (anchor_ft) and two methods.
MAP = {"anchor_ft": (0.30, 0.32, 0.31), "mjp": (0.33, 0.36, 0.34), "random": (0.29, 0.33, 0.28)}


def three_seed_rows() -> list[dict]:
    rows = []
    for method, values in MAP.items():
        for seed, value in enumerate(values):
            rows.append(make_row("det", method, 0.5, seed=seed, sweep="methods", metric__mAP=value))
    return rows


def test_t_quantiles_are_the_975_points_of_students_t() -> None:
    # The t density integrated (trapezoid, float64) over [-t, t] is 0.95 for each tabulated df.
    for df, t in T_975.items():
        x = np.linspace(-t, t, 400_001)
        log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
        pdf = np.exp(log_c - (df + 1) / 2 * np.log1p(x * x / df))
        assert np.trapezoid(pdf, x) == pytest.approx(0.95, abs=1e-9), df


def test_seed_interval_is_t_below_ten_seeds_and_a_fixed_bootstrap_from_ten() -> None:
    assert seed_interval([1.0]) is None
    spread = seed_interval([0.30, 0.32, 0.31])
    assert spread.basis == "t" and spread.half == pytest.approx(T2 * 0.01 / math.sqrt(3))
    ten = [float(v) for v in range(10)]
    boot = seed_interval(ten)
    assert boot.basis == "bootstrap" and boot.half is None and boot.low < 4.5 < boot.high
    assert seed_interval(ten) == boot  # fixed RNG: the same interval every time


def test_paired_seed_delta_by_hand() -> None:
    delta = paired_seed_delta({0: 0.33, 1: 0.36, 2: 0.34}, {0: 0.30, 1: 0.32, 2: 0.31, 7: 0.9})
    # differences 0.03, 0.04, 0.03 (seed 7 has no partner): mean 1/30, s = 0.005774
    diffs = [0.03, 0.04, 0.03]
    s = np.std(diffs, ddof=1)
    assert delta.pairs == 3 and delta.estimate == pytest.approx(np.mean(diffs))
    assert delta.spread.half == pytest.approx(T2 * s / math.sqrt(3))
    assert delta.significant
    assert paired_seed_delta({0: 1.0}, {0: 0.5}) is None  # one pair: no seed interval


def test_three_seed_store_cells_and_deltas_by_hand() -> None:
    table = methods_table(select(frame_of(*three_seed_rows()), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    mjp, random_, control = labels.index("MJP"), labels.index("Random drop"), labels.index(
        "Anchor + finetune (control, nothing pruned)")
    # mjp mAP over seeds: 33, 36, 34 -> mean 34.33, s = 1.528, half = 4.3027 * 1.528 / sqrt(3) = 3.79
    assert table.text(mjp, "mAP") == "34.3 ± 3.8"
    # Δ per seed 3, 4, 3 points: mean 3.33, s = 0.577, half = 1.43 -> [1.9, 4.8], excludes 0
    assert table.text(mjp, "d_mAP") == "+3.3 [+1.9, +4.8] *"
    # random: Δ -1, +1, -3: mean -1, s = 2, half = 4.97 -> [-6.0, +4.0], not significant
    assert table.text(random_, "d_mAP") == "-1.0 [-6.0, +4.0]"
    assert table.text(control, "d_mAP") == "(control)"
    assert table.text(mjp, "d_mIoU") == "–"  # no seg rows
    assert "Δ: the difference from the same-budget control" in table.caption


def test_no_control_rows_means_no_delta_columns() -> None:
    rows = [r for r in three_seed_rows() if r["method"] != "anchor_ft"]
    table = methods_table(select(frame_of(*rows), "store"))
    assert "d_mAP" not in [c.key for c in table.columns]


def _bootstrap(metric: float, replicates: list[float], scenes: tuple[str, ...] = ("a", "b", "c")) -> Bootstrap:
    return Bootstrap("det", scenes, 0, {"mAP": metric, "NDS": 0.0},
                     {"mAP": np.asarray(replicates), "NDS": np.zeros(len(replicates))})


def one_seed_rows() -> list[dict]:
    return [make_row("det", m, 0.5, sweep="methods", metric__mAP=v) for m, v in (("anchor_ft", 0.30), ("mjp", 0.34))]


def test_one_seed_delta_comes_from_the_paired_scene_bootstrap() -> None:
    rows = one_seed_rows()
    # replicate differences mjp - control: 0.02 + 0.0004 k for k = 0..100 -> percentiles 2.5 / 97.5
    control = [0.30 + 0.001 * k for k in range(101)]
    mjp = [c + 0.02 + 0.0004 * k for k, c in enumerate(control)]
    boots = {rows[0]["run_id"]: _bootstrap(0.30, control), rows[1]["run_id"]: _bootstrap(0.34, mjp)}
    table = methods_table(select(frame_of(*rows), "store", bootstraps=boots))
    mjp_row = [table.text(i, "method") for i in range(len(table.rows))].index("MJP")
    diff = np.asarray(mjp) - np.asarray(control)
    low, high = np.percentile(diff, [2.5, 97.5]) * 100
    assert table.text(mjp_row, "d_mAP") == f"+4.0 [{low:+.1f}, {high:+.1f}] *"
    # Replicates of other scenes do not pair: no interval rather than a wrong one.
    boots[rows[0]["run_id"]] = _bootstrap(0.30, control, scenes=("x", "y", "z"))
    table = methods_table(select(frame_of(*rows), "store", bootstraps=boots))
    assert table.text(mjp_row, "d_mAP") == "–"


def test_report_cli_reads_bootstrap_files_from_the_store(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from mjpbench.cli import app

    rows = one_seed_rows()
    store = tmp_path / "store"
    control = [0.30 + 0.001 * k for k in range(101)]
    for row, reps in zip(rows, (control, [c + 0.04 for c in control])):
        write_row(store, row)
        save_bootstrap(bootstrap_path(store, row["run_id"]), _bootstrap(row["metric.mAP"], reps))
    assert set(load_bootstraps(store)) == {r["run_id"] for r in rows}
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", "--store", str(store), "--out", str(out), "--markdown"])
    assert result.exit_code == 0, result.output
    assert "+4.0 [+4.0, +4.0] *" in (out / "tables.md").read_text()


def test_table_iii_shows_each_methods_training_budget_and_flags_unequal_backbones() -> None:
    rows = three_seed_rows()
    for r in rows:
        backbone = 600 + (300 if r["method"] == "mjp" else 450)
        r.update({"budget.total_iters": 1050, "budget.backbone_iters": backbone})
    table = methods_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    assert table.text(labels.index("MJP"), "iters") == "1050/900"
    assert table.text(labels.index("Random drop"), "iters") == "1050/1050"
    notes = [n for n in table.notes if "backbones trained" in n]
    assert notes == ["MJP: its backbones trained 900 iterations (1050 in all), the control's 1050 (1050); "
                     "the Δ columns compare unequal backbone budgets."]


def test_a_method_with_seeds_the_control_lacks_averages_them_but_its_delta_pairs_only_the_shared() -> None:
    # the control at seeds 0 and 1 only; mjp and random at 0, 1, 2
    rows = [r for r in three_seed_rows() if not (r["method"] == "anchor_ft" and r["seed"] == 2)]
    table = methods_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    i = labels.index("MJP")
    mean = (0.33 + 0.36 + 0.34) / 3
    assert table.text(i, "mAP").startswith(f"{100 * mean:.1f}")  # all three seeds
    d = [0.33 - 0.30, 0.36 - 0.32]  # seeds 0 and 1
    half = 12.706204736174707 * np.std(d, ddof=1) / math.sqrt(2) * 100
    m = 100 * np.mean(d)
    assert table.text(i, "d_mAP") == f"+{m:.1f} [{m - half:+.1f}, {m + half:+.1f}]"
    pairing = [n for n in table.notes if "without a control row" in n]
    assert pairing == ["MJP: seed 2 without a control row yet; its cells average seeds 0, 1, 2, its Δ pairs seeds 0, 1.",
                       "Random drop: seed 2 without a control row yet; its cells average seeds 0, 1, 2, its Δ pairs seeds 0, 1."]
    assert not [n for n in methods_table(select(frame_of(*three_seed_rows()), "store")).notes if "without a control" in n]


def test_the_anchor_curve_table_says_whether_the_last_quarter_gained_under_a_point() -> None:
    from mjpbench.report.learning_curves import curve_figure, curve_table

    rising = [{"step": s, "mAP": v, "NDS": 0.2} for s, v in ((750, 0.20), (1500, 0.30), (2250, 0.36), (3000, 0.40))]
    flat = [{"step": s, "mAP": v} for s, v in ((750, 0.30), (1500, 0.38), (2250, 0.405), (3000, 0.41))]
    rows = [make_row("det", seed=0, anchor_curve=rising), make_row("det", seed=1, anchor_curve=flat),
            make_row("seg", seed=0, anchor_curve=[{"step": 10, "mIoU": 0.1}])]
    table = curve_table(select(frame_of(*rows), "store"))
    assert [table.text(i, "seed") for i in range(3)] == ["0", "1", "0"]
    assert table.text(0, "p3") == "40.0 @ 3000" and table.text(0, "gain") == "+4.0" and table.text(0, "plateau") == "no"
    assert table.text(1, "gain") == "+0.5" and table.text(1, "plateau") == "yes"
    assert table.text(2, "gain") == "–" and table.text(2, "plateau") == "–"  # one point: no last quarter
    assert not isinstance(curve_figure(select(frame_of(*rows), "store")), str)
    assert isinstance(curve_table(select(frame_of(make_row("det")), "store")), str)


def test_the_design_contrasts_pair_each_design_with_each_reference_by_seed() -> None:
    from mjpbench.report.design_tables import design_contrasts_table

    values = {"mjp_ada3d": (0.30, 0.32, 0.34), "anchor_ft": (0.31, 0.31, 0.31), "random": (0.25, 0.25, 0.25),
              "geometric": (0.28, 0.33, 0.32)}
    gflops = {"mjp_ada3d": 2.8, "anchor_ft": 4.3, "random": 3.1, "geometric": 2.7}
    rows = [make_row("det", method, 0.5, seed=seed, sweep="mjp_design", metric__mAP=value, gflops=gflops[method])
            for method, per_seed in values.items() for seed, value in enumerate(per_seed)]
    table = design_contrasts_table(select(frame_of(*rows), "store"))
    assert [c.key for c in table.columns] == ["method", "mAP", "gflops", "vs_anchor_ft", "vs_random", "vs_geometric"]
    assert table.text(0, "method") == "MJP, Ada3D's recipe and schedule (predictor alone, then hard finetune)"
    # vs control per seed -1, +1, +3: mean +1, s = 2, half = 4.3027 * 2 / sqrt(3) = 4.97
    assert table.text(0, "vs_anchor_ft") == "+1.0 [-4.0, +6.0]"
    # vs random +5, +7, +9: the interval [+2.0, +12.0] excludes 0
    assert table.text(0, "vs_random") == "+7.0 [+2.0, +12.0] *"
    # vs geometric +2, -1, +2: mean +1, s = 1.732, half = 4.30
    assert table.text(0, "vs_geometric") == "+1.0 [-3.3, +5.3]"
    assert [table.text(1, k) for k in ("method", "vs_anchor_ft", "vs_random", "vs_geometric")] == [
        "(GFLOPs of the column's run)", "4.300 ± 0.000", "3.100 ± 0.000", "2.700 ± 0.000"]  # mean ± half-width over seeds
    assert "omitted" in design_contrasts_table(select(frame_of(*rows[:3]), "store"))  # no reference rows
    # random thinning at MJP's GFLOPs (compare-methods) is a column of its own beside the plain run
    matched = [make_row("det", "random", 0.5, seed=seed, sweep="methods", config="c0ffee00-matched",
                        metric__mAP=value, gflops=2.9) for seed, value in enumerate((0.24, 0.23, 0.22))]
    table = design_contrasts_table(select(frame_of(*rows, *matched), "store"))
    assert [c.key for c in table.columns][3:] == ["vs_anchor_ft", "vs_random", "vs_random_matched", "vs_geometric"]
    assert table.text(0, "vs_random") == "+7.0 [+2.0, +12.0] *"  # the plain run's column is unchanged
    # vs matched random +6, +9, +12: mean +9, s = 3, half = 4.3027 * 3 / sqrt(3) = 7.45
    assert table.text(0, "vs_random_matched") == "+9.0 [+1.5, +16.5] *"
    assert table.text(1, "vs_random_matched") == "2.900 ± 0.000"
    assert not table.notes  # every column has the designs' three seeds
    table = design_contrasts_table(select(frame_of(*rows, matched[0]), "store"))  # seed 0 only so far
    assert table.notes == ("Δ vs random @ MJP's GFLOPs: that run has seed 0 only so far, so each Δ in its column "
                           "pairs just the seeds both runs have (one seed: the paired scene bootstrap).",)
    # a second design: each is also contrasted with the other (the ingredient that differs)
    rows += [make_row("det", "mjp_heatmap", 0.5, seed=seed, sweep="mjp_design", metric__mAP=value, gflops=2.9)
             for seed, value in enumerate((0.29, 0.30, 0.31))]
    table = design_contrasts_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    heat, ada = labels.index("MJP, LiDAR BEV + heatmap + occupied cells (Ada3D)"), labels.index(
        "MJP, Ada3D's recipe and schedule (predictor alone, then hard finetune)")
    # ada3d - heatmap per seed +1, +2, +3: mean +2, s = 1, half = 4.3027 / sqrt(3) = 2.48
    assert table.text(ada, "vs_mjp_heatmap") == "+2.0 [-0.5, +4.5]" and table.text(heat, "vs_mjp_ada3d") == "-2.0 [-4.5, +0.5]"
    assert table.text(ada, "vs_mjp_ada3d") == "–" and table.text(len(labels) - 1, "vs_mjp_heatmap") == "2.900 ± 0.000"


def test_tables_i_and_ii_put_each_mjp_design_with_a_ratio_sweep_beside_the_papers() -> None:
    from mjpbench.report import detection_table
    from mjpbench.report.figures import ratio_figure

    rows = [make_row("det", "mjp", r, metric__mAP=m) for r, m in ((0.0, 0.45), (0.5, 0.40))]
    rows += [make_row("det", "mjp_ada3d", r, metric__mAP=m) for r, m in ((0.3, 0.46), (0.5, 0.44))]
    rows.append(make_row("det", "mjp_heatmap", 0.5, metric__mAP=0.42))  # one ratio: no sweep of its own
    table = detection_table(select(frame_of(*rows), "store"))
    assert [table.text(i, "model") for i in range(len(table.rows))] == [
        "MJP (Anchor)", "MJP (50% Pruned)", "mjp_ada3d (30% Pruned)", "mjp_ada3d (50% Pruned)"]
    assert table.text(3, "mAP") == "44.0" and "methods mjp, mjp_ada3d" in table.caption
    fig = ratio_figure(select(frame_of(*rows), "store"))
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["det: mAP", "det: mAP (mjp_ada3d)"]
    # the paper's MJP alone: its table as before
    only = detection_table(select(frame_of(*rows[:2]), "store"))
    assert len(only.rows) == 2 and "method mjp," in only.caption


def test_the_anchor_curve_comes_from_any_run_of_the_seed_and_prefers_the_anchors_own_row() -> None:
    from mjpbench.report.learning_curves import anchor_curves

    own = [{"step": 3000, "mAP": 0.41}, {"step": 6000, "mAP": 0.45}]
    copied = [{"step": 3000, "mAP": 0.40}, {"step": 6000, "mAP": 0.44}]
    core = [make_row("det", "mjp_heatmap", 0.5, seed=0, anchor_curve=copied), make_row("det", "anchor_ft", 0.5, seed=0)]
    # a store of the core sweep alone (no r = 0 row): the curve of the run that carries one
    (curve,) = anchor_curves(select(frame_of(*core), "store"))
    assert (curve.task, curve.seed, curve.steps, curve.values) == ("det", 0, (3000, 6000), (40.0, 44.0))
    # with the anchor's own row (mjp, r = 0) beside it: that one, and still one curve per seed
    rows = [*core, make_row("det", "mjp", 0.0, seed=0, anchor_curve=own), make_row("det", "mjp", 0.5, seed=1, anchor_curve=own)]
    curves = anchor_curves(select(frame_of(*rows), "store"))
    assert [(c.seed, c.values) for c in curves] == [(0, (41.0, 45.0)), (1, (41.0, 45.0))]


def test_the_design_table_lists_each_designs_ingredients_beside_the_control() -> None:
    from mjpbench.report import design_table

    kept = {"mjp": (0.44, 0.44), "mjp_heatmap": (0.97, 0.89), "anchor_ft": (1.0, 1.0), "random_cells": (0.5, 0.55)}
    recorded = {"mjp_heatmap": ("lidar", "heatmap", "occupied", "target")}  # mjp's rows predate the record
    rows = [make_row("det", method, 0.5, seed=seed, sweep="mjp_design", metric__mAP=value,
                     object_voxels_kept=kept[method][0], object_tokens_kept=kept[method][1],
                     **({"budget__predictor_iters": 750} if method == "mjp_heatmap" else {}),
                     **{f"info__design__{k}": v for k, v in zip(("predictor_input", "supervision", "cells",
                                                                  "predictor_grad"), recorded.get(method, ()))})
            for method, values in {**MAP, "mjp_heatmap": (0.28, 0.30, 0.31), "random_cells": (0.1, 0.1, 0.1)}.items()
            if method in kept for seed, value in enumerate(values)]
    rows.append(make_row("det", "mjp", 0.3, sweep="ratio", metric__mAP=0.9))  # not at the design sweep's ratio
    table = design_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    assert labels == ["MJP", "MJP, LiDAR BEV + heatmap + occupied cells (Ada3D)", "Random cells",
                      "Anchor + finetune (control, nothing pruned)"]
    heat = labels.index("MJP, LiDAR BEV + heatmap + occupied cells (Ada3D)")
    assert [table.text(heat, c) for c in ("input", "supervision", "cells", "grad")] == ["lidar", "heatmap", "occupied", "target"]
    assert [table.text(0, c) for c in ("input", "supervision", "cells", "grad")] == ["?"] * 4
    # a row that records its design but predates the schedule option ran the paper's schedule
    assert table.text(heat, "schedule") == "paper" and table.text(0, "schedule") == "?"
    assert table.text(2, "input") == "–"
    # heatmap Δ per seed -2, -2, 0 points: mean -1.33, s = 1.155, half = 4.3027 * 1.155 / sqrt(3) = 2.87
    assert table.text(heat, "d_mAP") == "-1.3 [-4.2, +1.5]"
    assert table.text(heat, "object_kept") == "97.0 ± 0.0" and table.text(heat, "object_tokens_kept") == "89.0 ± 0.0"
    assert table.text(heat, "seeds") == "0, 1, 2"
    assert table.text(3, "d_mAP") == "(control)"
    # the predictor's iterations as the rows record them; a reference has no predictor
    assert table.text(heat, "predictor_iters") == "750" and table.text(3, "predictor_iters") == "–"
    # no design sweep: omitted, with the reason
    assert "omitted" in design_table(select(frame_of(*three_seed_rows()), "store"))


def test_the_class_by_class_table_gives_each_design_run_its_per_class_ap_over_seeds() -> None:
    from mjpbench.data.classes import DETECTION_CLASSES
    from mjpbench.report.design_tables import design_classes_table

    # motorcycle AP per seed: the design 0, 0, 0.3; the control 0.2, 0.1, 0.3
    motorcycle = {"mjp_ada3d_long": (0.0, 0.0, 0.3), "anchor_ft": (0.2, 0.1, 0.3)}
    rows = [make_row("det", method, 0.5, seed=seed, sweep="mjp_design", metric__mAP=0.4,
                     **{f"metric__AP__{c}": values[seed] if c == "motorcycle" else 0.5 for c in DETECTION_CLASSES})
            for method, values in motorcycle.items() for seed in range(3)]
    table = design_classes_table(select(frame_of(*rows), "store"))
    assert [c.header for c in table.columns][:5] == ["Method", "mAP", "Car", "Truck", "Constr. veh."]
    assert [c.header for c in table.columns][-3:] == ["Pedestrian", "Traffic cone", "Seeds"]
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    assert labels == ["MJP, Ada3D's recipe and schedule, predictor to its plateau (4x stage 2)",
                      "Anchor + finetune (control, nothing pruned)"]
    # design: mean 10, s = 17.32, half = 4.3027 * 17.32 / sqrt(3) = 43.0; control: mean 20, s = 10, half = 24.8
    assert table.text(0, "AP.motorcycle") == "10.0 ± 43.0" and table.text(1, "AP.motorcycle") == "20.0 ± 24.8"
    assert table.text(0, "AP.car") == "50.0 ± 0.0" and table.text(1, "seeds") == "0, 1, 2"
    # without a design sweep there is no such table, and its omission is the design table's to say
    assert design_classes_table(select(frame_of(*three_seed_rows()), "store")) == ""


def test_the_seg_design_contrasts_compare_mIoU_with_the_seg_references() -> None:
    from mjpbench.report.design_tables import seg_design_contrasts_table

    values = {"mjp_ada3d_long": (0.45, 0.47, 0.46), "anchor_ft": (0.54, 0.55, 0.53), "random": (0.53, 0.52, 0.54)}
    rows = [make_row("seg", method, 0.5, seed=seed, sweep="seg-core", metric__mIoU=value, gflops=2.7)
            for method, per_seed in values.items() for seed, value in enumerate(per_seed)]
    det = [make_row("det", "mjp_ada3d_long", 0.5, seed=0, sweep="mjp_design", metric__mAP=0.4)]
    table = seg_design_contrasts_table(select(frame_of(*rows, *det), "store"))
    assert table.key == "design_contrasts_seg"
    assert [c.key for c in table.columns] == ["method", "mIoU", "gflops", "vs_anchor_ft", "vs_random"]
    assert table.text(0, "mIoU") == "46.0 ± 2.5"
    # vs control per seed -9, -8, -7: mean -8, s = 1, half = 4.3027 / sqrt(3) = 2.48
    assert table.text(0, "vs_anchor_ft") == "-8.0 [-10.5, -5.5] *"
    # vs random -8, -5, -8: mean -7, s = 1.732, half = 4.30
    assert table.text(0, "vs_random") == "-7.0 [-11.3, -2.7] *"
    assert table.caption.startswith("Segmentation at r = 0.50")
    # det rows alone: no seg table, and nothing to report as omitted (the det table says its own)
    assert seg_design_contrasts_table(select(frame_of(*det), "store")) == ""


def test_table_iii_keeps_a_methods_plain_seg_rows_where_only_its_det_rows_are_matched() -> None:
    rows = [make_row(task, method, 0.5, seed=0, sweep="methods", metric__mAP=0.40, metric__mIoU=0.50)
            for task in ("det", "seg") for method in ("anchor_ft", "mjp", "random")]
    rows.append(make_row("det", "random", 0.5, seed=0, sweep="methods", config="c0ffee00-matched",
                         metric__mAP=0.30, knob=0.6))
    table = methods_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    random_ = labels.index("Random drop")
    assert table.text(random_, "mAP") == "30.0"  # det: the matched run, not the average with the plain one
    assert table.text(random_, "mIoU") == "50.0"  # seg: its plain run, not hidden
    assert table.text(random_, "runs") == "1/1"
    assert ("Random drop: det rows at MJP's GFLOPs, seg rows at r = 0.50 with their own compute (not matched on "
            "seg yet), so its GFLOPs and drops average two budgets.") in table.notes
    assert not any(n.startswith("MJP:") and "MJP's GFLOPs" in n for n in table.notes)
    assert any(n.startswith("Random drop: run both at r = 0.50 and at MJP's GFLOPs") for n in table.notes)
    # matched on det, run plainly on seg only: not "run both" (that is on one task), only the budget note
    without = [r for r in rows
               if not (r["method"] == "random" and r["task"] == "det" and "matched" not in r["config_hash"])]
    notes = methods_table(select(frame_of(*without), "store")).notes
    assert not any("run both" in n for n in notes)
    assert any(n.startswith("Random drop: det rows at MJP's GFLOPs, seg rows at r = 0.50") for n in notes)
