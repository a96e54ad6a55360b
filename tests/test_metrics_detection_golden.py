"""Our detection metrics equal the nuScenes devkit's on golden cases (tools/devkit_golden.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from mjpbench.metrics import evaluate_detection
from mjpbench.metrics.detection.config import TP_METRICS
from mjpbench.metrics.io import parse_detection_results

GOLDEN = Path(__file__).parent / "data" / "devkit_golden.json"
CASES = json.loads(GOLDEN.read_text())["cases"]
TOL = 1e-9


def _close(ours: float, theirs: float | None) -> bool:
    if theirs is None:  # NaN in the devkit's output
        return math.isnan(ours)
    return abs(ours - theirs) <= TOL


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_equals_devkit(case: dict) -> None:
    gt = parse_detection_results(case["gt"], "gt", is_gt=True)
    pred = parse_detection_results(case["pred"], "pred", is_gt=False)
    result = evaluate_detection(gt, pred)
    exp = case["expected"]
    for name, aps in exp["label_aps"].items():
        for th, ap in aps.items():
            assert _close(result.label_aps[name][float(th)], ap), (name, th, result.label_aps[name][float(th)], ap)
    for name, errs in exp["label_tp_errors"].items():
        for metric, err in errs.items():
            assert _close(result.label_tp_errors[name][metric], err), (name, metric, result.label_tp_errors[name][metric], err)
    for metric in TP_METRICS:
        assert _close(result.tp_errors[metric], exp["tp_errors"][metric]), metric
    assert _close(result.mAP, exp["mean_ap"])
    assert _close(result.NDS, exp["nd_score"])


def test_golden_cases_cover_the_rules() -> None:
    names = {c["name"] for c in CASES}
    for required in ("empty_classes", "class_without_predictions", "no_predictions", "equal_scores",
                     "barrier_yaw_flip", "class_ranges", "zero_point_gt", "nan_velocity_gt",
                     "threshold_boundaries", "tie_order_across_samples"):
        assert required in names
    # The golden values are not trivial: some case has a non-zero, non-one mAP and NaN TP errors.
    assert any(0.05 < c["expected"]["mean_ap"] < 0.95 for c in CASES)
    assert any(c["expected"]["label_tp_errors"]["traffic_cone"]["attr_err"] is None for c in CASES)
