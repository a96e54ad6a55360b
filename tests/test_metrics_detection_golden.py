"""Our detection metrics equal the nuScenes devkit's on golden cases (tools/devkit_golden.py)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

from mjpbench.metrics import evaluate_detection
from mjpbench.metrics.detection.config import TP_METRICS
from mjpbench.metrics.io import parse_detection_results
from mjpbench.metrics.nuscenes_gt import lidar_ego_positions, nuscenes_gt_results

GOLDEN = Path(__file__).parent / "data" / "devkit_golden.json"
ALL_CASES = json.loads(GOLDEN.read_text())["cases"]
CASES = [c for c in ALL_CASES if "gt" in c]  # cases that carry their own input files
TOL = 1e-9
NUSCENES_SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"


def _close(ours: float, theirs: float | None) -> bool:
    if theirs is None:  # NaN in the devkit's output
        return math.isnan(ours)
    return abs(ours - theirs) <= TOL


def assert_equals_devkit(result, exp: dict) -> None:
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


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_equals_devkit(case: dict) -> None:
    gt = parse_detection_results(case["gt"], "gt", is_gt=True)
    pred = parse_detection_results(case["pred"], "pred", is_gt=False)
    assert_equals_devkit(evaluate_detection(gt, pred), case["expected"])


def _load_golden_tool():
    spec = importlib.util.spec_from_file_location("devkit_golden", Path(__file__).resolve().parents[1] / "tools" / "devkit_golden.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(not (NUSCENES_SAMPLE / "v1.0-mini").is_dir(), reason="shared/nuscenes-sample not present")
def test_real_nuscenes_sample_equals_devkit_pipeline() -> None:
    # GT from the real tables (the devkit's load_gt + add_center_dist conventions), predictions
    # from the golden tool's deterministic recipe, ego offsets from the LIDAR_TOP ego pose.
    gt_results = nuscenes_gt_results(NUSCENES_SAMPLE, "v1.0-mini")
    (token, boxes), = gt_results["results"].items()
    assert len(boxes) == 68  # 69 annotations, one pushable_pullable has no detection class
    assert all(b["velocity"] == [None, None] for b in boxes)  # one keyframe: no neighbours
    pose = lidar_ego_positions(NUSCENES_SAMPLE, "v1.0-mini")[token]
    preds = _load_golden_tool().perturbed_predictions(gt_results["results"])
    for b in preds[token]:
        b["ego_translation"] = [b["translation"][i] - pose[i] for i in range(3)]
    gt = parse_detection_results(gt_results, "gt", is_gt=True)
    pred = parse_detection_results({"results": preds}, "pred", is_gt=False)
    case = next(c for c in ALL_CASES if c["name"] == "real_nuscenes_sample")
    assert_equals_devkit(evaluate_detection(gt, pred), case["expected"])


def test_golden_cases_cover_the_rules() -> None:
    names = {c["name"] for c in CASES}
    for required in ("empty_classes", "class_without_predictions", "no_predictions", "equal_scores",
                     "barrier_yaw_flip", "class_ranges", "zero_point_gt", "nan_velocity_gt",
                     "threshold_boundaries", "tie_order_across_samples"):
        assert required in names
    # The golden values are not trivial: some case has a non-zero, non-one mAP and NaN TP errors.
    assert any(0.05 < c["expected"]["mean_ap"] < 0.95 for c in CASES)
    assert any(c["expected"]["label_tp_errors"]["traffic_cone"]["attr_err"] is None for c in CASES)
