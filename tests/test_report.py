"""Report tables, renderers and figures from hand-built store rows: exact cells, paper rows kept
apart, failed runs listed and never averaged, omissions as notes, byte-identical reruns."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from mjpbench.errors import InputError
from mjpbench.model.design import BEST_DESIGN
from mjpbench.report import (
    Stat,
    build_report,
    detection_table,
    failed_table,
    format_cell,
    latex_escape,
    methods_table,
    ratio_figure,
    render_latex,
    render_markdown,
    report_outputs,
    segmentation_table,
    select,
    stat,
    views_figure,
    views_table,
)
from mjpbench.report import paper_reference as paper
from mjpbench.report.figures import pareto_figure
from mjpbench.report.aggregate import comparison, match_target
from mjpbench.report.cells import METHOD_LABELS, BuildOptions, pick_ratio
from mjpbench.report.design_tables import design_contrasts_table
from mjpbench.report.table import Table
from mjpbench.store import rows_frame, write_row, load_rows

PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "mjp-paper.tex"
DEVICE = "cpu (x86_64, 2 threads)"


def make_row(task: str, method: str = "mjp", ratio: float = 0.0, views: int = 1, seed: int = 0, *,
             status: str = "ok", preset: str = "small", sweep: str = "ratio", config: str = "c0ffee00",
             **values: Any) -> dict[str, Any]:
    """A store row as the sweep runner writes it; `values` override metric / measure fields, given
    with '__' for '.' (metric__mAP -> metric.mAP)."""
    run_id = f"{task}-{preset}-{method}-r{ratio:.2f}-v{views}-s{seed}-{config}-{sweep}"
    row: dict[str, Any] = {"run_id": run_id, "status": status, "task": task, "preset": preset, "method": method,
                           "ratio": ratio, "views": views, "seed": seed, "sweep": sweep, "config_hash": config,
                           "selection": "topk", "knob": None, "error": None}
    if status == "ok":
        row.update({"device": DEVICE, "torch": "2.13.0+cpu", "git_sha": "abc123", "gflops": 10.0,
                    "latency_ms_median": 100.0, "latency_ms_p90": 120.0, "ratio_realized_voxels": ratio,
                    "ratio_realized_points": ratio, "ratio_realized_tokens": ratio, "gflops.head": 1.0})
        if task == "det":
            row.update({"metric.mAP": 0.5, "metric.NDS": 0.6, "metric.mATE": 0.3, "metric.mASE": 0.25,
                        "metric.mAOE": 0.4, "metric.mAVE": 0.5, "metric.mAAE": 0.2, "metric.AP.car": 0.7})
        else:
            row.update({"metric.mIoU": 0.4, **{f"metric.iou.{c}": 0.4 for c in
                        ("drivable_area", "ped_crossing", "walkway", "stop_line", "carpark_area", "divider")}})
    row.update({k.replace("__", "."): v for k, v in values.items()})
    return row


def frame_of(*rows: dict[str, Any]) -> pd.DataFrame:
    return rows_frame(rows)


def ratio_store_rows() -> list[dict[str, Any]]:
    """A det + seg ratio sweep (two seeds at r=0), a failed run, and rows Table I must ignore."""
    return [
        make_row("det", ratio=0.0, seed=0, gflops=10.0, latency_ms_median=100.0, metric__mAP=0.60, metric__NDS=0.70,
                 metric__mATE=0.25),
        make_row("det", ratio=0.0, seed=1, gflops=10.0, latency_ms_median=104.0, metric__mAP=0.62, metric__NDS=0.70,
                 metric__mATE=0.27),
        make_row("det", ratio=0.5, seed=0, gflops=6.5, latency_ms_median=70.0, metric__mAP=0.55, metric__NDS=0.66,
                 ratio_realized_voxels=0.5, ratio_realized_points=0.612, ratio_realized_tokens=0.5),
        make_row("det", ratio=0.5, seed=1, status="failed", error="RuntimeError: out of memory | at step 3",
                 gflops=999.0),
        make_row("det", ratio=0.6, views=4, sweep="views", gflops=7.0, metric__mAP=0.9),  # not the primary views
        make_row("det", method="random", ratio=0.5, gflops=6.4, metric__mAP=0.1),  # not mjp
        make_row("seg", ratio=0.0, gflops=12.0, latency_ms_median=110.0, metric__mIoU=0.45,
                 metric__iou__drivable_area=0.80, metric__iou__divider=0.301),
        make_row("seg", ratio=0.3, gflops=9.0, latency_ms_median=90.0, metric__mIoU=0.44),
    ]


@pytest.fixture
def sel():
    return select(frame_of(*ratio_store_rows()), "store")


# --- numbers and formatting -------------------------------------------------------------------

def test_stat_mean_sample_std_and_t_interval_skip_missing():
    s = stat([1.0, None, float("nan"), 3.0])
    assert s.mean == 2.0 and s.std == pytest.approx(np.sqrt(2.0)) and s.n == 2
    # t(0.975, 1) = 12.7062: half-width 12.7062 * sqrt(2) / sqrt(2)
    assert s.spread.half == pytest.approx(12.706204736) and s.spread.basis == "t"
    assert (s.spread.low, s.spread.high) == pytest.approx((2.0 - 12.706204736, 2.0 + 12.706204736))
    # three seeds 1, 2, 6: mean 3, s = sqrt(7), half = 4.302653 * sqrt(7) / sqrt(3)
    assert stat([1.0, 2.0, 6.0]).spread.half == pytest.approx(4.302652730 * np.sqrt(7) / np.sqrt(3))
    assert stat([5.0]) == Stat(5.0, None, 1)
    assert stat([None, float("nan")]).mean is None


def test_cells_format_by_kind():
    assert format_cell(Stat(652.4, None, 1), "sig") == "652.4"
    assert format_cell(Stat(0.17445029, None, 1), "sig") == "0.1745"
    assert format_cell(Stat(3452.62, None, 1), "sig") == "3452.6"
    assert format_cell(stat([7.0, 7.2]), "sig") == "7.100 ± 1.271"  # 12.706 * 0.1414 / sqrt(2)
    assert format_cell(stat([66.5, 67.1]), "pct") == "66.8 ± 3.8"
    assert format_cell(Stat(7.1, 0.1414, 2), "sig") == "7.100"  # a std alone is not an interval
    assert format_cell(Stat(0.2424, None, 1), "err") == "0.242"
    assert format_cell(Stat(None, None, 0), "pct") == "–"
    assert format_cell(Stat(None, None, 0), "pct", missing="--") == "--"


# --- Table I / II -------------------------------------------------------------------------------

def test_detection_table_exact_cells(sel):
    table = detection_table(sel)
    assert isinstance(table, Table)
    assert [table.text(i, "model") for i in range(len(table.rows))] == ["MJP (Anchor)", "MJP (50% Pruned)"]
    assert table.text(0, "ratio") == "0.00" and table.text(1, "ratio") == "0.50"
    # Anchor: two seeds, mean ± the 95 % t half-width, t(0.975, 1) * s / sqrt(2) = 8.985 s.
    assert table.text(0, "mAP") == "61.0 ± 12.7"  # s = 1.414
    assert table.text(0, "NDS") == "70.0 ± 0.0"
    assert table.text(0, "mATE") == "0.260 ± 0.127"  # s = 0.01414
    assert table.text(0, "latency") == "102.0 ± 25.4"  # s = 2.828
    assert table.text(0, "gflops") == "10.00 ± 0.00"
    assert table.text(0, "runs") == "2"
    # r = 0.5: the failed seed-1 run (gflops 999) is not averaged in; views 4 and method random are not rows.
    assert table.text(1, "gflops") == "6.500"
    assert table.text(1, "mAP") == "55.0"
    assert table.text(1, "runs") == "1"
    assert (table.text(1, "drop_voxels"), table.text(1, "drop_points"), table.text(1, "drop_tokens")) == ("50.0", "61.2", "50.0")
    assert [c.header for c in table.columns][:4] == ["Model", "r", "GFLOPs (MACs)", "Latency (ms)"]
    assert "predictor views 1" in table.caption and DEVICE in table.caption
    assert "95 % t-interval" in table.caption


def test_segmentation_table_exact_cells(sel):
    table = segmentation_table(sel)
    assert isinstance(table, Table)
    headers = [c.header for c in table.columns]
    assert headers[:5] == ["Model", "r", "GFLOPs (MACs)", "Latency (ms)", "mIoU"]
    assert headers[5:11] == ["Drivable", "Ped. Cross", "Walkway", "Stopline", "Carpark", "Divider"]
    assert table.text(0, "model") == "MJP (Anchor)" and table.text(1, "model") == "MJP (30% Pruned)"
    assert table.text(0, "mIoU") == "45.0" and table.text(0, "iou.drivable_area") == "80.0"
    assert table.text(0, "iou.divider") == "30.1" and table.text(0, "gflops") == "12.00"
    assert table.text(1, "latency") == "90.0" and table.text(1, "drop_tokens") == "30.0"


def test_threshold_rows_are_not_called_the_anchor():
    s = select(frame_of(make_row("det", selection="threshold"), make_row("det", ratio=0.5, selection="threshold")), "s")
    table = detection_table(s)
    assert [table.text(i, "model") for i in range(2)] == ["MJP (threshold keep, r = 0.00)", "MJP (threshold keep, r = 0.50)"]


def test_missing_task_is_a_note_not_an_error():
    s = select(frame_of(make_row("det"), make_row("det", ratio=0.5)), "store")
    assert isinstance(segmentation_table(s), str)
    report = build_report(s)
    assert [t.key for t in report.tables] == ["detection"]
    assert any(n.startswith("Table II (segmentation) omitted") for n in report.omitted)
    assert any(n.startswith("Table III (methods) omitted") for n in report.omitted)
    md = render_markdown(report)
    assert "## Omitted" in md and "Table II (segmentation) omitted" in md


def test_mixed_configurations_are_flagged():
    s = select(frame_of(make_row("det", config="aaaa0000"), make_row("det", seed=1, config="bbbb1111")), "store")
    table = detection_table(s)
    assert any("2 configurations" in n and "aaaa0000, bbbb1111" in n for n in table.notes)


def test_a_report_never_averages_rows_of_different_configurations_or_scenes():
    rows = [make_row("det", config="aaaa0000", metric__mAP=0.2, eval_samples=50, eval_scenes="a0"),
            make_row("det", seed=1, config="bbbb1111", metric__mAP=0.4, eval_samples=50, eval_scenes="b1"),
            make_row("det", seed=2, config="bbbb1111", metric__mAP=0.6, eval_samples=200, eval_scenes="s200")]
    report = build_report(select(frame_of(*rows), "store"))
    titles = [t.title for t in report.tables]
    assert titles == ["Table I: 3D detection [config aaaa0000]", "Table I: 3D detection [config bbbb1111, 50 held-out scenes]",
                      "Table I: 3D detection [config bbbb1111, 200 held-out scenes]"]
    assert [t.text(0, "mAP") for t in report.tables] == ["20.0", "40.0", "60.0"]  # one run each, never a mean
    assert any("3 variants" in n and "never averaged together" in n for n in report.omitted)
    assert len({t.key for t in report.tables}) == 3
    # a matched-GFLOPs run's hash suffix is the same configuration: no split
    same = [make_row("det", config="aaaa0000"), make_row("det", method="random", ratio=0.5, config="aaaa0000-matched")]
    assert not any("variants" in n for n in build_report(select(frame_of(*same), "store")).omitted)
    out = report_outputs(frame_of(*rows), "store", markdown=False, latex=False)
    assert any(name.startswith("ratio-config-aaaa0000") for name in out.files) or any("[config aaaa0000]" in n for n in out.notes)


def test_seeds_average_over_their_own_held_out_scenes_but_one_seed_never_over_two_sets():
    # Each seed draws its own world, so its held-out scenes (and their hash) differ from every other seed's.
    seeds = [make_row("det", seed=s, metric__mAP=m, eval_samples=200, eval_scenes=f"w{s}") for s, m in ((0, 0.2), (1, 0.4))]
    report = build_report(select(frame_of(*seeds), "store"))
    assert [t.title for t in report.tables if t.title.startswith("Table I")] == ["Table I: 3D detection"]
    table = next(t for t in report.tables if t.title.startswith("Table I"))
    assert table.text(0, "mAP").startswith("30.0") and not any("variants" in n for n in report.omitted)
    # seed 0 evaluated on a second set of the same size: that recipe's rows split by their scenes
    again = make_row("det", seed=0, method="mjp", ratio=0.3, metric__mAP=0.8, eval_samples=200, eval_scenes="other")
    report = build_report(select(frame_of(*seeds, again), "store"))
    titles = sorted(t.title for t in report.tables if t.title.startswith("Table I"))
    assert titles == ["Table I: 3D detection [config c0ffee00, scenes other]", "Table I: 3D detection [config c0ffee00, scenes w0]",
                      "Table I: 3D detection [config c0ffee00, scenes w1]"]


# --- Table III and views ----------------------------------------------------------------------

def methods_rows() -> list[dict[str, Any]]:
    rows = []
    for seed, bump in ((0, 0.0), (1, 0.2)):
        rows += [make_row("det", "mjp", 0.5, seed=seed, sweep="methods", gflops=6.0 + bump, latency_ms_median=60.0,
                          metric__mAP=0.45, ratio_realized_voxels=0.5, ratio_realized_tokens=0.5),
                 make_row("seg", "mjp", 0.5, seed=seed, sweep="methods", gflops=8.0 + bump, latency_ms_median=80.0,
                          metric__mIoU=0.358, ratio_realized_voxels=0.5, ratio_realized_tokens=0.4)]
    rows.append(make_row("det", "filter", 0.5, sweep="methods", gflops=2.0, metric__mAP=0.139,
                         ratio_realized_voxels=0.0, ratio_realized_points=0.0, ratio_realized_tokens=0.0))
    rows.append(make_row("det", "mjp", 0.3, sweep="ratio", gflops=7.0, metric__mAP=0.5))  # not the methods sweep
    return rows


def test_methods_table_averages_tasks_per_seed():
    table = methods_table(select(frame_of(*methods_rows()), "store"))
    assert isinstance(table, Table)
    assert [table.text(i, "method") for i in range(len(table.rows))] == ["Filter", "MJP"]  # the paper's order
    mjp = 1
    assert table.text(mjp, "ratio") == "0.50"
    assert table.text(mjp, "mAP") == "45.0 ± 0.0" and table.text(mjp, "mIoU") == "35.8 ± 0.0"
    # Per seed (det + seg) / 2 = 7.0 and 7.2, then mean ± t half-width over seeds.
    assert table.text(mjp, "gflops") == "7.100 ± 1.271"
    assert table.text(mjp, "latency") == "70.0 ± 0.0"
    assert table.text(mjp, "drop_tokens") == "45.0 ± 0.0"
    assert table.text(mjp, "runs") == "2/2"
    # Filter has det rows only: its mIoU is missing and a note says its costs are det's alone.
    assert table.text(0, "mIoU") == "–" and table.text(0, "gflops") == "2.000" and table.text(0, "runs") == "1/0"
    single = [n for n in table.notes if "only det rows" in n]
    assert len(single) == 1 and single[0].startswith("Filter") and single[0].endswith(
        ": only det rows, so GFLOPs, latency and drops are the det task's alone.")
    assert "average" in table.caption and "'methods' sweep" in table.caption


def test_methods_table_places_the_content_rules_and_shows_object_tokens_kept():
    rows = [make_row("det", "mjp", 0.5, sweep="methods", object_voxels_kept=0.4, object_tokens_kept=0.35),
            make_row("det", "feature_magnitude", 0.5, sweep="methods", object_voxels_kept=0.3, object_tokens_kept=0.6),
            make_row("det", "lidar_density", 0.5, sweep="methods", object_tokens_kept=0.75),
            make_row("det", "oracle", 0.5, sweep="methods")]
    table = methods_table(select(frame_of(*rows), "store"))
    assert isinstance(table, Table)
    assert [table.text(i, "method") for i in range(4)] == ["MJP", "LiDAR density", "Feature magnitude (SPS-Conv)",
                                                           "Oracle (GT)"]
    keys = [c.key for c in table.columns]
    assert keys.index("object_tokens_kept") == keys.index("object_kept") + 1
    assert [table.text(i, "object_tokens_kept") for i in range(4)] == ["35.0", "75.0", "60.0", "–"]
    assert table.text(2, "object_kept") == "30.0" and table.text(1, "object_kept") == "–"


def test_methods_table_shows_the_predictors_share_of_macs_and_latency():
    rows = [make_row("det", "mjp", 0.5, sweep="methods", gflops=8.0, gflops__predictor=0.4,
                     latency_ms_median=80.0, latency_ms__predictor=12.0),
            make_row("det", "mjp_heatmap", 0.5, sweep="methods", gflops=8.0, gflops__predictor=0.04,
                     latency_ms_median=50.0, latency_ms__predictor=1.0),
            make_row("det", "random", 0.5, sweep="methods")]
    table = methods_table(select(frame_of(*rows), "store"))
    assert isinstance(table, Table)
    names = [table.text(i, "method") for i in range(3)]
    mjp, heat, rand = names.index("MJP"), names.index(METHOD_LABELS["mjp_heatmap"]), names.index("Random drop")
    assert (table.text(mjp, "predictor_macs"), table.text(mjp, "predictor_latency")) == ("5.0", "15.0")
    assert (table.text(heat, "predictor_macs"), table.text(heat, "predictor_latency")) == ("0.5", "2.0")
    assert table.text(rand, "predictor_macs") == "–" and table.text(rand, "predictor_latency") == "–"
    assert "Pred.: the pruning predictor's share" in table.caption


def test_methods_table_without_methods_sweep_uses_ratio_with_most_methods():
    rows = [make_row("det", "mjp", 0.3), make_row("det", "random", 0.3, metric__mAP=0.2),
            make_row("det", "mjp", 0.5), make_row("det", "mjp", 0.0)]
    table = methods_table(select(frame_of(*rows), "store"))
    assert isinstance(table, Table)
    assert [table.text(i, "method") for i in range(2)] == ["MJP", "Random drop"]
    assert {table.text(i, "ratio") for i in range(2)} == {"0.30"}
    assert isinstance(methods_table(select(frame_of(make_row("det"), make_row("det", ratio=0.5)), "s")), str)


def test_pick_ratio_prefers_most_then_paper_ratio_then_smallest():
    assert pick_ratio({0.3: 2, 0.5: 3}) == 0.5
    assert pick_ratio({0.3: 4, 0.5: 3}) == 0.3
    assert pick_ratio({0.3: 2, 0.5: 2, 0.6: 2}) == 0.5
    assert pick_ratio({0.3: 2, 0.6: 2}) == 0.3


def views_rows_list() -> list[dict[str, Any]]:
    rows = []
    for views, g, acc in ((1, 6.0, 0.46), (2, 6.5, 0.47), (6, 8.0, 0.49)):
        rows.append(make_row("det", ratio=0.5, views=views, sweep="views", gflops=g, metric__mAP=acc,
                             latency_ms_median=90.0 + views))
        rows.append(make_row("seg", ratio=0.5, views=views, sweep="views", gflops=g + 2, metric__mIoU=acc - 0.14,
                             latency_ms_median=100.0 + views))
    rows.append(make_row("det", ratio=0.0, views=1, seed=5, sweep="ratio"))  # not at the views ratio
    return rows


def test_views_table_rows_per_view_count():
    table = views_table(select(frame_of(*views_rows_list()), "store"))
    assert isinstance(table, Table)
    assert [table.text(i, "views") for i in range(len(table.rows))] == ["1", "2", "6"]
    assert table.text(0, "mAP") == "46.0" and table.text(2, "mIoU") == "35.0"
    assert table.text(0, "gflops") == "7.000"  # (6 + 8) / 2
    assert table.text(2, "latency") == "101.0"  # (96 + 106) / 2
    assert table.text(1, "ratio") == "0.50"
    assert table.notes == ()  # every view count has both tasks
    lone = views_table(select(frame_of(*views_rows_list()[:-2]), "store"))  # drop 6 views' seg row (and the r=0 row)
    assert lone.text(2, "runs") == "1/0" and lone.notes == ("6 views: only det rows, so GFLOPs, latency and drops "
                                                            "are the det task's alone.",)


def test_ratio_tables_give_delta_against_the_one_same_budget_control():
    """The control prunes nothing, so its one run (at r = 0.5) is the reference of every ratio of the
    sweep: Δ per ratio, paired by seed; a task without control rows has no Δ column."""
    rows = []
    for seed in (0, 1):
        rows += [make_row("det", ratio=0.0, seed=seed, metric__mAP=0.40 + 0.01 * seed),
                 make_row("det", ratio=0.3, seed=seed, metric__mAP=0.47 + 0.01 * seed),
                 make_row("det", ratio=0.5, seed=seed, metric__mAP=0.44 + 0.03 * seed),
                 make_row("det", "anchor_ft", 0.5, seed=seed, sweep="methods", metric__mAP=0.48 + 0.01 * seed)]
    rows += [make_row("seg", ratio=0.0), make_row("seg", ratio=0.5, metric__mIoU=0.3)]
    sel = select(frame_of(*rows), "store")
    det = detection_table(sel)
    assert [det.text(i, "model") for i in range(len(det.rows))] == ["MJP (Anchor)", "MJP (30% Pruned)", "MJP (50% Pruned)"]
    # per seed: r=0 -8, -8; r=0.3 -1, -1; r=0.5 -4, -2 -> mean -3, t(1) x s.e. 1 = 12.7
    assert [det.text(i, "d_mAP") for i in range(3)] == ["-8.0 [-8.0, -8.0] *", "-1.0 [-1.0, -1.0] *", "-3.0 [-15.7, +9.7]"]
    assert "one control serves" not in det.caption and "the same-budget control" in det.caption
    seg = segmentation_table(sel)
    assert all(col.key != "d_mIoU" for col in seg.columns) and "Δ:" not in seg.caption
    one_seed = detection_table(select(frame_of(*rows[:4]), "store"))  # one seed, no scene bootstraps stored
    assert all(col.key != "d_mAP" for col in one_seed.columns) and "Δ:" not in one_seed.caption


def test_matched_and_knob_rows_are_never_averaged_with_a_methods_plain_rows():
    """Random thinning run at r = 0.5 (the design sweep) and again at MJP's GFLOPs (compare-methods):
    Table III shows the matched run, the design tables the plain one, and a knob-curve point
    appears in no table; a method with matched rows only keeps them in Table III."""
    rows = [make_row("det", "mjp", 0.5, sweep="mjp_design", metric__mAP=0.30),
            make_row("det", "anchor_ft", 0.5, sweep="mjp_design", metric__mAP=0.50),
            make_row("det", "random", 0.5, sweep="mjp_design", metric__mAP=0.40, gflops=8.0),
            make_row("det", "random", 0.5, sweep="methods", config="c0ffee00-matched", metric__mAP=0.20, gflops=6.0,
                     knob=0.625),
            make_row("det", "random", 0.5, sweep="methods", config="c0ffee00-k0.300", metric__mAP=0.90, gflops=9.0),
            make_row("det", "filter", 0.5, sweep="methods", config="c0ffee00-matched", metric__mAP=0.45)]
    sel = select(frame_of(*rows), "store")
    table = methods_table(sel)
    cells = {table.text(i, "method"): table.text(i, "mAP") for i in range(len(table.rows))}
    assert cells == {"Filter": "45.0", "MJP": "30.0", "Random drop": "20.0",
                     "Anchor + finetune (control, nothing pruned)": "50.0"}
    assert table.text([*cells].index("Random drop"), "runs") == "1/0"
    # the knob each matched run's search found, and "–" for the rows at r with their own compute
    knobs = {table.text(i, "method"): table.text(i, "matched_knob") for i in range(len(table.rows))}
    assert knobs["Random drop"] == "0.625" and knobs["MJP"] == "–" and knobs["Filter"] == "–"  # no knob recorded
    assert "Knob @ MJP's GFLOPs: for a method run by compare-methods" in table.caption
    assert all(c.key != "matched_knob" for c in methods_table(select(frame_of(*rows[:3]), "store")).columns)
    assert ("Random drop: run both at r = 0.50 and at MJP's GFLOPs (compare-methods); shown here at MJP's GFLOPs, "
            "in the design tables at the same r.") in table.notes
    contrasts = design_contrasts_table(sel)  # the GFLOPs of each reference's run: the plain random's
    assert [contrasts.text(1, key) for key in ("vs_anchor_ft", "vs_random")] == ["10.00", "8.000"]
    # ... and the matched random beside it, in a column of its own (issue 14's targets are at matched compute)
    assert [c.key for c in contrasts.columns][3:] == ["vs_anchor_ft", "vs_random", "vs_random_matched"]
    assert contrasts.text(1, "vs_random_matched") == "6.000" and "@ MJP's GFLOPs" in contrasts.caption
    report = build_report(sel)
    assert any(n.startswith("1 knob-curve rows (compare-methods --knobs) are in no table") for n in report.omitted)
    assert any("the Pareto figure's dashed lines" in n for n in report.omitted)
    assert [comparison(h) for h in ("70e43de9", "70e43de9-matched", "70e43de9-k0.300", None,
                                    "70e43de9-matched-mjp_ada3d_sample")] == [
        "plain", "matched", "knob", "plain", "matched_to"]
    assert [match_target(h) for h in ("70e43de9", "70e43de9-matched", "70e43de9-matched-mjp_ada3d_sample")] == [
        None, "mjp", "mjp_ada3d_sample"]


def test_a_method_whose_knob_cannot_reach_mjps_gflops_is_marked_unmatched_in_its_row_and_note():
    """The weight baseline's search stops at its largest knob above the target (seed 0 only: seed 1
    matched), magnitude pruning's dense MACs never move: both rows say (unmatched), and the notes
    give how far each stayed (mean over the unmatched seeds' GFLOPs / target)."""
    rows = [make_row("det", "mjp", 0.5, seed=s, sweep="methods", gflops=2.0) for s in (0, 1)]
    rows += [make_row("det", "weight", 0.5, seed=0, sweep="methods", config="c0ffee00-matched", knob=0.9,
                      gflops=3.0, match__matched=False, match__target_gflops=2.0),
             make_row("det", "weight", 0.5, seed=1, sweep="methods", config="c0ffee00-matched", knob=0.7,
                      gflops=2.05, match__matched=True, match__target_gflops=2.0),
             make_row("det", "magnitude", 0.5, seed=0, sweep="methods", config="c0ffee00-matched", knob=0.5,
                      gflops=4.0, gflops_nonzero_theoretical=2.5, match__matched=False, match__target_gflops=2.0),
             make_row("det", "filter", 0.5, seed=0, sweep="methods", config="c0ffee00-matched", knob=0.6,
                      gflops=2.0, match__matched=True, match__target_gflops=2.0)]
    table = methods_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    assert labels == ["Weight (unmatched)", "Filter", "Magnitude (dense MACs) (unmatched)", "MJP"]
    assert ("Weight (unmatched): on seed 0 no knob brings its GFLOPs within 5 % of the target's, so it ran at the "
            "knob nearest them, or at its default where the knob does not move its GFLOPs: 1.50x the target's GFLOPs; its Δ compares a model that spends more than MJP.") in table.notes
    assert ("Magnitude (dense MACs) (unmatched): on seed 0 no knob brings its GFLOPs within 5 % of the target's, so "
            "it ran at the knob nearest them, or at its default where the knob does not move its GFLOPs: 2.00x the "
            "target's GFLOPs (1.25x counting only its non-zero weights, which "
            "no stock kernel skips); its Δ compares a model that spends more than MJP.") in table.notes
    assert not any(n.startswith("Filter") for n in table.notes)
    assert "A method marked (unmatched) has no knob" in table.caption


def test_rows_matched_to_a_design_reach_the_design_tables_and_no_other_table_silently():
    """Random cells at the best design's GFLOPs (compare-methods --match-to) get a column of their own
    in the design contrasts; a baseline matched to it, which no table shows, is named as omitted."""
    rows = [make_row("det", m, 0.5, seed=s, sweep="mjp_design", metric__mAP=v, gflops=g)
            for m, v, g in (("anchor_ft", 0.50, 4.0), (BEST_DESIGN, 0.48, 3.3), ("random_cells", 0.30, 2.9))
            for s in (0, 1)]
    rows += [make_row("det", m, 0.5, seed=s, sweep="methods", config=f"c0ffee00-matched-{BEST_DESIGN}",
                      metric__mAP=v, gflops=3.3) for m, v in (("random_cells", 0.33), ("filter", 0.20)) for s in (0, 1)]
    report = build_report(select(frame_of(*rows), "store"))
    contrasts = next(t for t in report.tables if t.key == "design_contrasts")
    keys = [c.key for c in contrasts.columns]
    assert f"vs_random_cells_matched_{BEST_DESIGN}" in keys and "vs_random_cells" in keys
    i = keys.index(f"vs_random_cells_matched_{BEST_DESIGN}")
    assert contrasts.text(0, keys[i]).startswith("+15.0")  # 0.48 - 0.33 on both seeds
    assert any(n.startswith(f"2 rows matched to another method's GFLOPs (compare-methods --match-to: filter)")
               for n in report.omitted)
    methods = next(t for t in report.tables if t.key == "methods")
    assert not any("Filter" in methods.text(r, "method") or methods.text(r, "method") == "filter"
                   for r in range(len(methods.rows)))


def test_a_designs_run_at_mjps_gflops_meets_every_column_of_the_design_contrasts():
    """The best design run by compare-methods at the paper MJP's GFLOPs (seeds 0-1 of 0-2) gets a row
    of its own in the design contrasts, against the control, the reference at MJP's GFLOPs and the
    designs at r (its own included: what spending less costs it), with hand-computed t-intervals."""
    long = "mjp_ada3d_long"
    rows = [make_row("det", m, 0.5, seed=s, sweep="mjp_design", metric__mAP=v + (0.01 * s if m == BEST_DESIGN else 0),
                     gflops=g)
            for m, v, g in (("anchor_ft", 0.50, 4.0), (BEST_DESIGN, 0.48, 3.3), (long, 0.47, 3.0), ("random", 0.40, 3.3))
            for s in (0, 1, 2)]
    rows += [make_row("det", m, 0.5, seed=s, sweep="methods", config="c0ffee00-matched", metric__mAP=v[s], gflops=2.9)
             for m, v in (("random", (0.40, 0.40)), (BEST_DESIGN, (0.46, 0.45))) for s in (0, 1)]
    contrasts = design_contrasts_table(select(frame_of(*rows), "store"))
    labels = [contrasts.text(i, "method") for i in range(len(contrasts.rows))]
    i = labels.index(f"{METHOD_LABELS[BEST_DESIGN]} @ MJP's GFLOPs")
    assert labels[i + 1] == "(GFLOPs of the column's run)"
    assert [contrasts.text(i, k) for k in ("mAP", "gflops")] == ["45.5 ± 6.4", "2.900 ± 0.000"]
    # per seed: vs the control -4, -5; vs random at MJP's GFLOPs +6, +5; vs long -1, -2; vs itself at r
    # -2, -4; n = 2: mean ± t(1) = 12.706 x s.e. (0.5, 0.5, 0.5, 1.0)
    assert [contrasts.text(i, f"vs_{k}") for k in ("anchor_ft", "random_matched", long, BEST_DESIGN)] == [
        "-4.5 [-10.9, +1.9]", "+5.5 [-0.9, +11.9]", "-1.5 [-7.9, +4.9]", "-3.0 [-15.7, +9.7]"]
    assert (f"{BEST_DESIGN} @ MJP's GFLOPs: that run has seeds 0, 1 only so far, so each Δ in its row pairs just "
            "the seeds both runs have.") in contrasts.notes
    assert "a design's on its trained predictor" in contrasts.caption
    # without that run, no such row
    plain = design_contrasts_table(select(frame_of(*rows[:12], *rows[12:14]), "store"))
    assert not any("@ MJP's GFLOPs" in plain.text(r, "method") for r in range(len(plain.rows)))


def test_views_table_shows_the_best_design_below_a_rule_at_the_views_ratio():
    """The best MJP design (`BEST_DESIGN`, a LiDAR BEV predictor) reads no camera view: one reference
    row at the views ablation's ratio, under its own rule, not a point of the view-count curve."""
    best = [make_row("det", BEST_DESIGN, 0.5, sweep="mjp_design-core", gflops=5.0, metric__mAP=0.52,
                     latency_ms_median=80.0),
            make_row("det", BEST_DESIGN, 0.5, seed=1, sweep="mjp_design-core", gflops=5.0, metric__mAP=0.50,
                     latency_ms_median=82.0),
            make_row("det", BEST_DESIGN, 0.3, sweep="ratio", metric__mAP=0.99)]  # not at the views ratio
    table = views_table(select(frame_of(*views_rows_list(), *best), "store"))
    assert [table.text(i, "views") for i in range(len(table.rows))] == ["1", "2", "6", f"– ({BEST_DESIGN}, lidar BEV)"]
    assert table.blocks == (3,)
    assert table.text(3, "mAP") == "51.0 ± 12.7" and table.text(3, "mIoU") == "–"  # t(1) = 12.706, s.e. 1.0
    assert table.text(3, "gflops") == "5.000 ± 0.000" and table.text(3, "runs") == "2/0" and table.text(3, "ratio") == "0.50"
    assert f"Below the rule: the best MJP design, {BEST_DESIGN}" in table.caption
    assert "one level, not a curve" in table.caption
    assert table.notes == (f"{BEST_DESIGN}: only det rows, so GFLOPs, latency and drops are the det task's alone.",)
    with_paper = views_table(select(frame_of(*views_rows_list(), *best), "store"), BuildOptions(with_paper=True))
    assert with_paper.blocks == (3, 4) and with_paper.text(4, "source") == paper.PAPER_SOURCE
    without = views_table(select(frame_of(*views_rows_list(), best[2]), "store"))
    assert len(without.rows) == 3 and without.blocks == () and "Below the rule" not in without.caption
    fig = views_figure(select(frame_of(*views_rows_list(), *best), "store"))
    map_ax, miou_ax = fig.axes[:2]
    level = next(ln for ln in map_ax.get_lines() if ln.get_label() == f"det: {BEST_DESIGN}")
    assert list(level.get_ydata()) == pytest.approx([51.0, 51.0]) and level.get_linestyle() == "--"
    assert [ln.get_label() for ln in miou_ax.get_lines()] == ["seg"]  # no seg row of the best design


def test_ablations_take_shared_runs_from_the_sweep_that_ran_them_first():
    """The ratio sweep's r = 0.5 MJP row is the views ablation's 1-view row and Table III's MJP row
    (a later sweep skips it as done), so the ablations read rows at their sweep's ratio from any sweep."""
    rows = [make_row("det", ratio=0.5, views=1, sweep="ratio", metric__mAP=0.30),
            make_row("det", ratio=0.3, views=2, sweep="ratio", metric__mAP=0.99),  # not at the views ratio
            make_row("det", ratio=0.5, views=2, sweep="views", metric__mAP=0.40),
            make_row("det", "random", 0.5, sweep="methods", metric__mAP=0.20)]
    views = views_table(select(frame_of(*rows), "store"))
    assert [views.text(i, "views") for i in range(len(views.rows))] == ["1", "2"]
    assert views.text(0, "mAP") == "30.0" and views.text(1, "mAP") == "40.0"
    methods = methods_table(select(frame_of(*rows[:1], rows[3]), "store"))
    assert [methods.text(i, "method") for i in range(len(methods.rows))] == ["MJP", "Random drop"]


# --- the paper's rows --------------------------------------------------------------------------

def test_with_paper_adds_labelled_rows_in_their_own_block(sel):
    ours = detection_table(sel)
    both = detection_table(sel, BuildOptions(with_paper=True))
    assert isinstance(ours, Table) and isinstance(both, Table)
    assert len(both.rows) == len(ours.rows) + 2 and both.blocks == (len(ours.rows),)
    for i in range(len(ours.rows)):  # our cells are unchanged by adding the paper's rows
        for col in ours.columns:
            assert both.text(i, col.key) == ours.text(i, col.key)
        assert both.text(i, "source") == "ours (small)"
    anchor, pruned = len(ours.rows), len(ours.rows) + 1
    assert both.text(anchor, "source") == paper.PAPER_SOURCE == "paper (nuScenes val, reported)"
    assert (both.text(anchor, "model"), both.text(anchor, "gflops"), both.text(anchor, "mAP")) == ("Ours (Anchor)", "652.4", "68.4")
    assert (both.text(pruned, "latency"), both.text(pruned, "NDS"), both.text(pruned, "mAOE")) == ("97.3", "70.8", "0.353")
    assert both.text(pruned, "drop_voxels") == "–" and both.text(pruned, "runs") == ""

    seg = segmentation_table(sel, BuildOptions(with_paper=True))
    assert seg.text(2, "mIoU") == "62.2" and seg.text(3, "iou.ped_crossing") == "59.2" and seg.text(3, "ratio") == "0.30"
    methods = methods_table(sel, BuildOptions(with_paper=True))  # ours: MJP and random at r = 0.5, then the paper's
    assert [methods.text(i, "method") for i in range(7)] == [
        "MJP", "Random drop", "Weight", "Filter", "Structural", "Learning", "Ours (MJP)"]
    assert methods.blocks == (2,) and methods.text(1, "source") == "ours (small)"
    assert methods.text(6, "gflops") == "423.4" and methods.text(3, "latency") == "49.4" and methods.text(2, "ratio") == "–"
    only_paper = methods_table(select(frame_of(make_row("det")), "s"), BuildOptions(with_paper=True))
    assert len(only_paper.rows) == 5 and only_paper.blocks == () and "only the paper's" in only_paper.caption


def test_views_table_with_paper_has_the_quoted_end_points():
    table = views_table(select(frame_of(*views_rows_list()), "store"), BuildOptions(with_paper=True))
    paper_rows = [i for i in range(len(table.rows)) if table.text(i, "source") == paper.PAPER_SOURCE]
    assert [table.text(i, "views") for i in paper_rows] == ["1", "6"]
    assert [table.text(i, "mAP") for i in paper_rows] == ["46.6", "48.9"]
    assert [table.text(i, "mIoU") for i in paper_rows] == ["32.2", "33.1"]
    assert [table.text(i, "gflops") for i in paper_rows] == ["423.8", "511.5"]
    assert [table.text(i, "latency") for i in paper_rows] == ["97.3", "123.9"]


def _paper_row_numbers(tex: str, label: str, table_label: str) -> list[float]:
    block = tex[: tex.index(r"\label{" + table_label + "}")]
    block = block[block.rindex(r"\begin{tabular}"):]
    line = next(ln for ln in block.splitlines() if ln.strip().startswith(label))
    cells = line.split("&")[2:]  # drop the label and the input modality
    return [float(re.sub(r"\\bf|\\\\", "", c).strip()) for c in cells]


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason=f"paper source not found at {PAPER_TEX}")
def test_paper_reference_matches_the_tex_tables():
    tex = PAPER_TEX.read_text()
    det_keys = ["gflops", "latency_ms_median", "mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE"]
    for row, label in zip(paper.DETECTION, ("Ours (Anchor)", r"Ours (50\% Pruned)")):
        assert [row.values[k] for k in det_keys] == _paper_row_numbers(tex, label, "table:sota_3d")
    seg_keys = ["gflops", "latency_ms_median", "mIoU", "iou.drivable_area", "iou.ped_crossing", "iou.walkway",
                "iou.stop_line", "iou.carpark_area", "iou.divider"]
    for row, label in zip(paper.SEGMENTATION, ("Ours (Anchor)", r"Ours (30\% Pruned)")):
        assert [row.values[k] for k in seg_keys] == _paper_row_numbers(tex, label, "table:sota_map")
    block = tex[tex.index(r"\begin{tabular}{c|c|c|c|c}"): tex.index(r"\label{table:deletion_method}")]
    for row in paper.METHODS:
        line = next(ln for ln in block.splitlines() if ln.strip().startswith(row.label))
        numbers = [float(re.sub(r"\\bf|\\\\", "", c).strip()) for c in line.split("&")[1:]]
        assert [row.values[k] for k in ("mAP", "mIoU", "gflops", "latency_ms_median")] == numbers
    for quoted in ("46.6 to 48.9", "32.2 to 33.1", "423.8 to 511.5", "97.3 to 123.9"):
        assert quoted in tex
    assert paper.VIEWS.mAP == (46.6, 48.9) and paper.VIEWS.latency_ms == (97.3, 123.9)


# --- failed runs, selection ----------------------------------------------------------------------

def test_failed_runs_are_listed_with_their_error(sel):
    table = failed_table(sel)
    assert table is not None and len(table.rows) == 1
    assert table.text(0, "run_id") == "det-small-mjp-r0.50-v1-s1-c0ffee00-ratio"
    assert table.text(0, "error") == "RuntimeError: out of memory | at step 3"
    md = render_markdown(build_report(sel))
    assert r"RuntimeError: out of memory \| at step 3" in md  # the pipe is escaped in the Markdown cell
    assert "1 failed" in md
    assert failed_table(select(frame_of(make_row("det")), "s")) is None


def test_selection_errors_name_the_option():
    with pytest.raises(InputError, match=r"^results/x: no result rows$"):
        select(rows_frame([]), "results/x")
    two = frame_of(make_row("det", preset="small"), make_row("det", preset="tiny"))
    with pytest.raises(InputError, match=r"--preset: .*several presets \(small, tiny\)"):
        select(two, "store")
    assert select(two, "store", preset="tiny").preset == "tiny"
    with pytest.raises(InputError, match=r"--preset: no rows of preset 'paper'"):
        select(two, "store", preset="paper")
    with pytest.raises(InputError, match=r"--sweep: no rows of sweep 'views'.*holds: ratio"):
        select(two, "store", sweep="views")
    s = select(frame_of(*ratio_store_rows()), "store", sweep="views")
    assert len(s.ok) == 1 and int(s.ok["views"][0]) == 4


# --- renderers -------------------------------------------------------------------------------

def test_markdown_tables_have_headers_and_right_aligned_numbers(sel):
    md = render_markdown(build_report(sel, with_paper=True))
    assert "## Table I: 3D detection" in md and "## Table II: map segmentation" in md
    assert "| Model | Source | r | GFLOPs (MACs) | Latency (ms) | mAP | NDS |" in md
    assert "| MJP (Anchor) | ours (small) | 0.00 | 10.00 ± 0.00 | 102.0 ± 25.4 | 61.0 ± 12.7 |" in md
    assert "| Ours (Anchor) | paper (nuScenes val, reported) | 0.00 | 652.4 | 141.2 | 68.4 | 72.2 |" in md
    assert "| --- | --- | ---: | ---: |" in md
    assert "at 60%" in md  # the paper's ratio-ablation statements


def test_latex_is_booktabs_with_everything_escaped(sel):
    tex = render_latex(build_report(sel, with_paper=True))
    assert tex.count(r"\begin{table}") == tex.count(r"\end{table}") == 5  # I, II, III, views (paper), failed
    assert tex.count(r"\toprule") == tex.count(r"\bottomrule") == 5
    assert r"\midrule" in tex and r"\caption{" in tex and r"\label{tab:mjpbench-detection}" in tex
    # Comment lines, and the "%" that ends \resizebox's opening line, are LaTeX comments on purpose.
    body = [ln.removesuffix("{%") for ln in tex.splitlines() if not ln.startswith("%")]
    for line in body:
        assert re.search(r"(?<!\\)_", line) is None, line  # every underscore escaped
        assert re.search(r"(?<!\\)%", line) is None, line
        assert re.search(r"(?<!\\)&", line) is None or line.rstrip().endswith("\\\\"), line  # & only in rows
    assert r"x86\_64" in tex and r"Ours (50\% Pruned)" in tex and r"$\pm$" in tex
    assert r"out of memory \textbar{} at step 3" in tex
    assert all(ord(ch) < 128 for ch in tex)


def test_latex_escape_specials():
    assert latex_escape("a_b 50% & {x} #1 $ ~ ^ \\") == (
        r"a\_b 50\% \& \{x\} \#1 \$ \textasciitilde{} \textasciicircum{} \textbackslash{}")
    assert latex_escape("3 ± 1 – ü") == r"3 $\pm$ 1 -- ?"


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_latex_compiles_with_pdflatex(tmp_path, sel):
    out = report_outputs(frame_of(*ratio_store_rows(), *methods_rows()), "store", with_paper=True, figures=False)
    for name, data in out.files.items():
        (tmp_path / name).write_bytes(data)
    proc = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "main.tex"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert (tmp_path / "main.pdf").stat().st_size > 1000


# --- figures ---------------------------------------------------------------------------------

def test_ratio_figure_plots_the_means(sel):
    fig = ratio_figure(sel)
    assert not isinstance(fig, str)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}  # not error caps
    assert set(lines) == {"det: mAP", "seg: mIoU"}
    assert list(lines["det: mAP"].get_xdata()) == [0.0, 50.0]
    assert list(lines["det: mAP"].get_ydata()) == pytest.approx([61.0, 55.0])
    assert list(lines["seg: mIoU"].get_xdata()) == [0.0, 30.0]
    assert list(lines["seg: mIoU"].get_ydata()) == pytest.approx([45.0, 44.0])
    assert "bars: 95 % CI" in ax.get_title()  # the anchor has two seeds
    single = ratio_figure(select(frame_of(make_row("det"), make_row("det", ratio=0.5)), "s"))
    assert "std" not in single.axes[0].get_title()
    assert isinstance(ratio_figure(select(frame_of(make_row("det")), "s")), str)


def test_views_figure_has_four_panels():
    s = select(frame_of(*views_rows_list()), "store")
    fig = views_figure(s)
    assert not isinstance(fig, str) and len(fig.axes) == 4
    map_ax, miou_ax, gflops_ax, latency_ax = fig.axes
    assert list(map_ax.get_lines()[0].get_ydata()) == pytest.approx([46.0, 47.0, 49.0])
    assert list(miou_ax.get_lines()[0].get_xdata()) == [1.0, 2.0, 6.0]
    assert [ln.get_label() for ln in gflops_ax.get_lines()] == ["det", "seg"]
    assert list(latency_ax.get_lines()[1].get_ydata()) == pytest.approx([101.0, 102.0, 106.0])
    assert isinstance(views_figure(select(frame_of(make_row("det")), "s")), str)


def test_pareto_figure_one_line_per_method_per_task():
    s = select(frame_of(*ratio_store_rows()), "store")
    fig = pareto_figure(s)
    det_ax, seg_ax = fig.axes
    det = {ln.get_label(): ln for ln in det_ax.get_lines()}
    assert set(det) == {"MJP", "Random drop"}
    assert list(det["MJP"].get_xdata()) == [6.5, 10.0]  # sorted by GFLOPs
    assert list(det["MJP"].get_ydata()) == pytest.approx([55.0, 61.0])
    assert [ln.get_label() for ln in seg_ax.get_lines()] == ["MJP"]


def test_pareto_figure_draws_knob_curves_dashed_beside_the_methods_ratio_points():
    """`compare-methods --knobs` rows (config "-k…") of one method: a dashed line over its knobs, by
    GFLOPs, means over seeds; never averaged into the method's point at the comparison ratio."""
    rows = ratio_store_rows()
    for seed in (0, 1):
        for knob, g, acc in ((0.2, 8.0, 0.50), (0.4, 6.0, 0.40)):
            rows.append(make_row("det", "structural", 0.5, seed=seed, sweep="methods", config=f"c0ffee00-k{knob:.3f}",
                                 knob=knob, gflops=g + seed, metric__mAP=acc + 0.02 * seed))
    rows.append(make_row("det", "structural", 0.5, sweep="methods", config="c0ffee00-matched", knob=0.3, gflops=7.0,
                         metric__mAP=0.45))
    fig = pareto_figure(select(frame_of(*rows), "store"))
    det = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    assert {"MJP", "Random drop", "Structural", "Structural (knobs)"} <= set(det)
    curve = det["Structural (knobs)"]
    assert curve.get_linestyle() == "--"
    assert list(curve.get_xdata()) == [6.5, 8.5] and list(curve.get_ydata()) == pytest.approx([41.0, 51.0])
    assert list(det["Structural"].get_xdata()) == [7.0]  # the matched run alone
    assert det["Structural"].get_color() == curve.get_color()


def test_pareto_figure_keeps_its_panels_wide_under_a_long_legend():
    """The design labels run to ninety characters: one legend under both panels (every method
    once, det and seg alike), and the panels keep their width (a legend under each panel once
    squeezed them to nothing)."""
    designs = ("mjp_heatmap", "mjp_ada3d", "mjp_ada3d_long", "mjp_ada3d_floor", "mjp_ada3d_sample")
    rows = ratio_store_rows() + [make_row(task, m, 0.5, sweep="design", gflops=7.0 + i)
                                 for i, m in enumerate(designs) for task in ("det", "seg")]
    fig = pareto_figure(select(frame_of(*rows), "store"))
    fig.canvas.draw()
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert len(labels) == len(set(labels)) == 2 + len(designs)  # MJP, random drop and the designs
    assert all(ax.get_legend() is None for ax in fig.axes)
    assert all(ax.get_position().width > 0.3 for ax in fig.axes)


def test_pareto_figure_never_draws_two_methods_alike():
    """Twelve methods (Table III's), ten colours: no two share both colour and marker."""
    methods = ("weight", "filter", "structural", "learned", "magnitude", "mjp", "mjp_std", "random", "random_cells",
               "geometric", "oracle", "anchor_ft")
    rows = [make_row("det", m, 0.5, sweep="methods", gflops=5.0 + i) for i, m in enumerate(methods)]
    lines = pareto_figure(select(frame_of(*rows), "store")).axes[0].get_lines()
    styles = {(ln.get_color(), ln.get_marker()) for ln in lines}
    assert len(lines) == len(methods) == len(styles)


# --- purity: the same rows give the same bytes ---------------------------------------------------

def test_outputs_are_byte_identical_for_equal_rows_in_any_order(tmp_path):
    rows = ratio_store_rows() + methods_rows() + views_rows_list()
    frame = frame_of(*rows)
    first = report_outputs(frame, "store", with_paper=True)
    again = report_outputs(frame, "store", with_paper=True)
    shuffled = frame.sample(frac=1.0, random_state=3)
    shuffled = shuffled[list(reversed(shuffled.columns))]
    third = report_outputs(shuffled, "store", with_paper=True)
    assert set(first.files) == {"tables.md", "headline.md", "tables.tex", "main.tex", "ratio.png", "views.png", "pareto.png"}
    assert first.files == again.files == third.files
    assert first.files["ratio.png"].startswith(b"\x89PNG\r\n\x1a\n")
    assert b"Software" not in first.files["ratio.png"]

    # Row files written to a store in another order load to the same report.
    for order, name in ((rows, "a"), (list(reversed(rows)), "b")):
        for row in order:
            write_row(tmp_path / name, row)
    a = report_outputs(load_rows(tmp_path / "a"), "store", with_paper=True)
    b = report_outputs(load_rows(tmp_path / "b"), "store", with_paper=True)
    assert a.files == b.files == first.files


def test_format_selection_flags():
    frame = frame_of(*ratio_store_rows())
    assert set(report_outputs(frame, "s", latex=False, figures=False).files) == {"tables.md", "headline.md"}
    assert set(report_outputs(frame, "s", markdown=False, figures=False).files) == {"tables.tex", "main.tex"}
    out = report_outputs(frame, "s", markdown=False, latex=False)
    assert set(out.files) == {"ratio.png", "pareto.png"}  # views omitted: one view count per ratio
    assert any(n.startswith("Views figure omitted") for n in out.notes)


def test_single_task_rows_get_one_note_per_task_naming_every_row():
    from mjpbench.report.paper_tables import _single_task_notes

    assert _single_task_notes([("Weight", "det"), ("2 views", "seg"), ("MJP, 6 views", "det")]) == [
        "Weight; MJP, 6 views: only det rows, so GFLOPs, latency and drops are the det task's alone.",
        "2 views: only seg rows, so GFLOPs, latency and drops are the seg task's alone.",
    ]
    assert _single_task_notes([]) == []
