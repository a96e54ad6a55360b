"""MJP designs against the model-pruning baselines at the paper MJP's GFLOPs (Table III's claim):
hand-built three-seed rows with hand-computed paired t-intervals, the unmatched mark, and the note
for a baseline with fewer seeds."""

from __future__ import annotations

from test_report import frame_of, make_row

from mjpbench.methods.registry import METHODS
from mjpbench.report import select
from mjpbench.report.baseline_contrasts import MODEL_PRUNING, baseline_contrasts_table, seg_baseline_contrasts_table
from mjpbench.report.cells import METHOD_ORDER

PLAIN = {"mjp_ada3d_long": (0.47, 0.46, 0.49), "mjp": (0.25, 0.24, 0.20), "anchor_ft": (0.48, 0.47, 0.50)}
MATCHED = {"structural": (0.43, 0.44, 0.45), "weight": (0.10, 0.05, 0.08), "filter": (0.30, 0.20)}


def rows(matched: dict[str, tuple[float, ...]] = MATCHED, task: str = "det") -> list[dict]:
    metric = {"det": "metric__mAP", "seg": "metric__mIoU"}[task]
    out = [make_row(task, m, 0.5, seed=s, sweep="mjp_design", gflops=3.0, **{metric: v})
           for m, values in PLAIN.items() for s, v in enumerate(values)]
    for m, values in matched.items():
        for s, v in enumerate(values):
            # the weight baseline misses the target's GFLOPs on seed 1 (no knob reaches them)
            out.append(make_row(task, m, 0.5, seed=s, sweep="methods", config="c0ffee00-matched",
                                gflops=3.0 if (m, s) != ("weight", 1) else 4.0,
                                match__matched=(m, s) != ("weight", 1), match__target_gflops=3.0, **{metric: v}))
    return out


def test_each_design_minus_each_baseline_paired_by_seed() -> None:
    table = baseline_contrasts_table(select(frame_of(*rows()), "store"))
    headers = [c.header for c in table.columns]
    assert headers[3:] == ["Δ vs weight (unmatched)", "Δ vs filter", "Δ vs structural"]  # Table III's order
    by_label = {table.text(i, "method"): i for i in range(len(table.rows))}
    long, mjp = by_label["MJP, Ada3D's recipe and schedule, predictor to its plateau (4x stage 2)"], by_label["MJP"]
    # +4, +2, +4: mean 3.33, s = 1.155, half = 4.3027 * 1.155 / sqrt(3) = 2.87
    assert table.text(long, "vs_structural") == "+3.3 [+0.5, +6.2] *"
    # -18, -20, -25: mean -21, s = 3.606, half = 8.96
    assert table.text(mjp, "vs_structural") == "-21.0 [-30.0, -12.0] *"
    # +37, +41, +41: mean 39.67, s = 2.309, half = 5.74
    assert table.text(long, "vs_weight") == "+39.7 [+33.9, +45.4] *"
    # two common seeds, +17, +26: mean 21.5, s = 6.364, half = 12.706 * 6.364 / sqrt(2) = 57.2: spans 0
    assert table.text(long, "vs_filter") == "+21.5 [-35.7, +78.7]"
    assert table.text(by_label["(mAP of the column's run)"], "vs_structural") == "44.0 ± 2.5"
    assert any(n.startswith("Δ vs filter: that run has seeds 0, 1 only so far") for n in table.notes)
    assert any(n.startswith("(unmatched): on at least one seed no knob") for n in table.notes)
    assert not any("structural" in n for n in table.notes)  # matched, all three seeds


def test_no_baseline_rows_no_table() -> None:
    assert baseline_contrasts_table(select(frame_of(*rows(matched={})), "store")) == ""
    # det rows only: no segmentation table
    assert seg_baseline_contrasts_table(select(frame_of(*rows()), "store")) == ""


def test_segmentation_contrasts_compare_miou_in_a_table_of_their_own() -> None:
    seg = baseline_contrasts_table(select(frame_of(*rows(task="seg")), "store"), task="seg")
    assert seg.key == "baseline_contrasts_seg" and seg.title.endswith(", segmentation")
    assert seg.caption.startswith("Segmentation at r = 0.50") and "mIoU" in seg.caption
    assert [c.header for c in seg.columns][1] == "mIoU"
    by_label = {seg.text(i, "method"): i for i in range(len(seg.rows))}
    long = by_label["MJP, Ada3D's recipe and schedule, predictor to its plateau (4x stage 2)"]
    assert seg.text(long, "vs_structural") == "+3.3 [+0.5, +6.2] *"  # the same numbers as det's, on mIoU
    assert seg.text(by_label["(mIoU of the column's run)"], "vs_structural") == "44.0 ± 2.5"
    # a store with both tasks: each table reads its own task's rows
    both = select(frame_of(*rows(), *rows(matched={"structural": (0.10, 0.10, 0.10)}, task="seg")), "store")
    assert baseline_contrasts_table(both).text(long, "vs_structural") == "+3.3 [+0.5, +6.2] *"
    # +37, +36, +39: mean 37.33, s = 1.528, half = 4.3027 * 1.528 / sqrt(3) = 3.80
    assert seg_baseline_contrasts_table(both).text(long, "vs_structural") == "+37.3 [+33.5, +41.1] *"


def test_the_baselines_are_the_registrys_model_pruning_methods_in_table_iiis_order() -> None:
    model = {name for name, method in METHODS.items() if method.kind == "model"}
    assert set(MODEL_PRUNING) == model
    assert list(MODEL_PRUNING) == [m for m in METHOD_ORDER if m in model]
