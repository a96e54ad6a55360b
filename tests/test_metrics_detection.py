"""Detection metrics on hand-built boxes: exact values, the devkit's rules, invariants, inputs."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from mjpbench.data.classes import ATTRIBUTES, CLASS_ATTRIBUTES, DETECTION_CLASSES
from mjpbench.data.sample import Boxes
from mjpbench.errors import InputError
from mjpbench.metrics import DETECTION_CVPR_2019, DetectionBoxes, DetectionConfig, evaluate_detection
from mjpbench.metrics.detection.algo import calc_ap, calc_tp, DetectionMetricData
from mjpbench.metrics.detection.utils import cummean, quaternion_yaw, yaw_diff, yaw_to_quaternion
from mjpbench.metrics.io import detection_results_dict, parse_detection_results

CAR = DETECTION_CLASSES.index("car")
SIZE = (1.9, 4.5, 1.6)


def boxes(tokens, rows, is_gt):
    """rows: (sample index, class name, x, y, score, yaw, attribute name or '')."""
    n = len(rows)
    return DetectionBoxes.from_arrays(
        tokens,
        [r[0] for r in rows],
        [(r[2], r[3], 0.0) for r in rows] if n else np.zeros((0, 3)),
        [SIZE] * n if n else np.zeros((0, 3)),
        [r[5] for r in rows],
        [DETECTION_CLASSES.index(r[1]) for r in rows],
        score=None if is_gt else [r[4] for r in rows],
        attribute=[ATTRIBUTES.index(r[6]) if r[6] else -1 for r in rows],
    )


def all_classes_gt_and_perfect_preds():
    rows = []
    for i, name in enumerate(DETECTION_CLASSES):
        attr = CLASS_ATTRIBUTES[name][0] if CLASS_ATTRIBUTES[name] else ""
        rows.append((0, name, 3.0 * i - 12, 5.0, 0.5, 0.1 * i, attr))
        rows.append((1, name, 3.0 * i - 12, -5.0, 0.7, -0.2 * i, attr))
    gt = boxes(["a", "b"], rows, True)
    pred = boxes(["a", "b"], rows, False)
    return gt, pred


def test_perfect_predictions_give_map_and_nds_one():
    gt, pred = all_classes_gt_and_perfect_preds()
    r = evaluate_detection(gt, pred)
    assert r.mAP == pytest.approx(1.0, abs=1e-12)
    assert r.NDS == pytest.approx(1.0, abs=1e-12)
    for name, row in r.per_class.items():
        assert row["AP"] == pytest.approx(1.0, abs=1e-12)
        assert row["ATE"] == 0.0 and row["ASE"] == pytest.approx(0.0, abs=1e-12)
    # NaN rules: cones have no attribute / velocity / heading error, barriers no attribute / velocity.
    assert all(math.isnan(r.per_class["traffic_cone"][k]) for k in ("AAE", "AVE", "AOE"))
    assert all(math.isnan(r.per_class["barrier"][k]) for k in ("AAE", "AVE"))
    assert not math.isnan(r.per_class["barrier"]["AOE"])


def test_gt_without_attributes_gives_attribute_error_one():
    # attr_acc is NaN for every match, and cummean of all-NaN is ones.
    gt = boxes(["s"], [(0, "car", 10, 0, 0, 0, "")], True)
    pred = boxes(["s"], [(0, "car", 10, 0, 0.9, 0, "vehicle.moving")], False)
    assert evaluate_detection(gt, pred).per_class["car"]["AAE"] == 1.0


def test_hand_computed_ap_with_repeated_recall_values():
    # 2 car GT. Predictions by score: 0.9 at 0.3 m from GT0, 0.8 far away (FP), 0.7 at 1.5 m from GT1.
    gt = boxes(["s"], [(0, "car", 10, 0, 0, 0, ""), (0, "car", 20, 0, 0, 0, "")], True)
    pred = boxes(["s"], [(0, "car", 10.3, 0, 0.9, 0, ""), (0, "car", 40, 0, 0.8, 0, ""),
                         (0, "car", 21.5, 0, 0.7, 0, "")], False)
    r = evaluate_detection(gt, pred)
    # th 0.5 and 1.0: TP, FP, FP -> recall 0.5 three times, precision 1, 1/2, 1/3. np.interp gives
    # 1 below recall 0.5, the *last* precision (1/3) at exactly 0.5 and 0 above; AP averages
    # recall bins 11..100 of max(prec - 0.1, 0) / 0.9.
    ap_half = (39 * 0.9 + (1 / 3 - 0.1)) / 90 / 0.9
    assert r.label_aps["car"][0.5] == pytest.approx(ap_half, abs=1e-12)
    assert r.label_aps["car"][1.0] == pytest.approx(ap_half, abs=1e-12)
    # th 2.0 and 4.0: TP, FP, TP -> (rec, prec) = (.5, 1), (.5, .5), (1, 2/3); between recall 0.5
    # and 1 precision is interpolated linearly from 0.5 to 2/3.
    rec = np.linspace(0, 1, 101)
    prec = np.interp(rec, [0.5, 0.5, 1.0], [1.0, 0.5, 2 / 3], right=0)
    ap_two = float(np.mean(np.maximum(prec[11:] - 0.1, 0))) / 0.9
    assert r.label_aps["car"][2.0] == pytest.approx(ap_two, abs=1e-12)
    assert r.label_aps["car"][4.0] == pytest.approx(ap_two, abs=1e-12)
    # Classes without GT: AP 0, TP errors 1.
    assert r.label_aps["truck"] == {0.5: 0.0, 1.0: 0.0, 2.0: 0.0, 4.0: 0.0}
    assert r.label_tp_errors["truck"]["trans_err"] == 1.0
    # ATE at 2 m: running mean of (0.3, 1.5) interpolated over confidence and averaged over recall
    # bins 11..100: conf is 0.9 at recall <= 0.5 (running mean 0.3) and falls linearly 0.8 -> 0.7.
    conf = np.interp(rec, [0.5, 0.5, 1.0], [0.9, 0.8, 0.7], right=0)
    ate_curve = np.interp(conf[::-1], [0.7, 0.9], [0.9, 0.3])[::-1]
    assert r.label_tp_errors["car"]["trans_err"] == pytest.approx(float(np.mean(ate_curve[11:101])), abs=1e-12)
    assert r.mAP == pytest.approx((2 * ap_half + 2 * ap_two) / 4 / 10, abs=1e-12)


def test_equal_scores_later_prediction_goes_first():
    # Both predictions are 0.2 m from the single GT at equal scores; the devkit processes the
    # later-listed one first, so its (larger) yaw error is the one that counts.
    gt = boxes(["s"], [(0, "car", 10, 0, 0, 0.0, "")], True)
    pred = boxes(["s"], [(0, "car", 10.2, 0, 0.5, 0.1, ""), (0, "car", 9.8, 0, 0.5, 0.4, "")], False)
    r = evaluate_detection(gt, pred)
    assert r.metric_data[("car", 2.0)].orient_err[0] == pytest.approx(0.4, abs=1e-12)


def test_ties_in_distance_go_to_the_first_listed_gt():
    gt = boxes(["s"], [(0, "car", 10, 0, 0, 0.0, "vehicle.parked"), (0, "car", 12, 0, 0, 0.0, "vehicle.moving")], True)
    pred = boxes(["s"], [(0, "car", 11, 0, 0.9, 0.0, "vehicle.parked")], False)
    r = evaluate_detection(gt, pred)
    assert r.metric_data[("car", 2.0)].attr_err[0] == 0.0  # matched GT0 (parked), not GT1


def test_match_needs_distance_strictly_below_threshold():
    gt = boxes(["s"], [(0, "car", 10, 0, 0, 0, "")], True)
    pred = boxes(["s"], [(0, "car", 11, 0, 0.9, 0, "")], False)  # exactly 1 m
    r = evaluate_detection(gt, pred)
    assert r.label_aps["car"][0.5] == 0.0 and r.label_aps["car"][1.0] == 0.0
    assert r.label_aps["car"][2.0] == pytest.approx(1.0, abs=1e-12)


def test_class_range_and_zero_point_filters():
    tokens = ["s"]
    gt = DetectionBoxes.from_arrays(
        tokens, [0, 0, 0], [(49.99, 0, 0), (50.0, 0, 0), (10, 0, 0)], [SIZE] * 3, [0, 0, 0], [CAR] * 3,
        num_pts=[5, 5, 0])
    pred = DetectionBoxes.from_arrays(
        tokens, [0, 0, 0], [(49.99, 0.1, 0), (50.0, 0.1, 0), (10, 0.1, 0)], [SIZE] * 3, [0, 0, 0], [CAR] * 3,
        score=[0.9, 0.8, 0.7])
    r = evaluate_detection(gt, pred)
    # Only GT 0 survives (GT 1 is at the range, GT 2 has no points); pred 1 is dropped by range
    # too, pred 2 remains as a false positive: precision 1 then 1/2 at recall 1.
    rec = np.linspace(0, 1, 101)
    prec = np.interp(rec, [1.0, 1.0], [1.0, 0.5], right=0)
    expected = float(np.mean(np.maximum(prec[11:] - 0.1, 0))) / 0.9
    assert r.label_aps["car"][2.0] == pytest.approx(expected, abs=1e-12)
    # An ego translation, not the translation, decides the range.
    far = DetectionBoxes.from_arrays(tokens, [0], [(10, 0, 0)], [SIZE], [0], [CAR], ego_translation=[(60, 0, 0)])
    assert evaluate_detection(far, boxes(tokens, [(0, "car", 10, 0, 0.9, 0, "")], False)).label_aps["car"][2.0] == 0.0


def test_barrier_heading_has_period_pi():
    gt = boxes(["s"], [(0, "barrier", 5, 5, 0, 0.3, ""), (0, "car", 15, 0, 0, 0.3, "")], True)
    pred = boxes(["s"], [(0, "barrier", 5, 5, 0.9, 0.3 + math.pi, ""), (0, "car", 15, 0, 0.9, 0.3 + math.pi, "")], False)
    r = evaluate_detection(gt, pred)
    assert r.label_tp_errors["barrier"]["orient_err"] == pytest.approx(0.0, abs=1e-12)
    assert r.label_tp_errors["car"]["orient_err"] == pytest.approx(math.pi, abs=1e-12)


def test_no_predictions_at_all():
    gt, _ = all_classes_gt_and_perfect_preds()
    r = evaluate_detection(gt, boxes(["a", "b"], [], False))
    assert r.mAP == 0.0 and r.NDS == 0.0
    assert r.mATE == 1.0


def test_invariant_to_row_and_sample_order_without_ties():
    rng = np.random.default_rng(3)
    n_s, n = 4, 60
    sample = rng.integers(0, n_s, n)
    xyz = np.c_[rng.uniform(-40, 40, (n, 2)), np.zeros(n)]
    label = rng.integers(0, 10, n)
    size = np.abs(rng.normal(2, 0.5, (n, 3))) + 0.1
    yaw = rng.uniform(-3, 3, n)
    tokens = [f"t{i}" for i in range(n_s)]
    gt = DetectionBoxes.from_arrays(tokens, sample, xyz, size, yaw, label, velocity=rng.normal(0, 1, (n, 2)))
    m = 150
    src = rng.integers(0, n, m)
    pred = DetectionBoxes.from_arrays(
        tokens, sample[src], xyz[src] + rng.normal(0, 1, (m, 3)) * [1, 1, 0], size[src], yaw[src] + rng.normal(0, 0.2, m),
        label[src], velocity=rng.normal(0, 1, (m, 2)), score=rng.random(m))
    base = evaluate_detection(gt, pred).to_dict()
    # Predictions shuffled across rows (unique scores, so no tie depends on order), samples
    # listed in another order: same metrics.
    perm = rng.permutation(m)
    new_tokens = tokens[::-1]
    remap = np.array([new_tokens.index(t) for t in tokens])
    shuffled = DetectionBoxes.from_arrays(
        new_tokens, remap[pred.sample[perm]], pred.translation[perm], pred.size[perm], pred.yaw[perm],
        pred.label[perm], velocity=pred.velocity[perm], score=pred.score[perm])
    assert evaluate_detection(gt, shuffled).to_dict() == base


def test_interleaved_rows_are_grouped_by_sample_like_the_devkit():
    # Equal scores: the order decides. Rows a0, b0, a1 must behave as the grouped list a0, a1, b0.
    gt = boxes(["a", "b"], [(0, "car", 10, 0, 0, 0.0, ""), (1, "car", 10, 0, 0, 0.0, "")], True)
    inter = boxes(["a", "b"], [(0, "car", 10.4, 0, 0.5, 0.1, ""), (1, "car", 50, 0, 0.5, 0.0, ""),
                               (0, "car", 9.9, 0, 0.5, 0.2, "")], False)
    grouped = boxes(["a", "b"], [(0, "car", 10.4, 0, 0.5, 0.1, ""), (0, "car", 9.9, 0, 0.5, 0.2, ""),
                                 (1, "car", 50, 0, 0.5, 0.0, "")], False)
    assert evaluate_detection(gt, inter).to_dict() == evaluate_detection(gt, grouped).to_dict()


def test_sample_sets_must_agree_and_box_limit():
    gt = boxes(["a", "b"], [(0, "car", 10, 0, 0, 0, "")], True)
    with pytest.raises(InputError, match="sample 'c' is not in the ground truth"):
        evaluate_detection(gt, boxes(["a", "c"], [], False))
    with pytest.raises(InputError, match="ground-truth sample 'b' is missing"):
        evaluate_detection(gt, boxes(["a"], [], False))
    crowd = boxes(["a", "b"], [(1, "car", float(i), 0, 0.5, 0, "") for i in range(501)], False)
    with pytest.raises(InputError, match="sample 'b' has 501 boxes, more than max_boxes_per_sample=500"):
        evaluate_detection(gt, crowd)


def test_config_validation():
    assert DETECTION_CVPR_2019.class_names[0] == "car" and DETECTION_CVPR_2019.class_range["barrier"] == 30
    with pytest.raises(InputError, match="dist_th_tp"):
        DetectionConfig(dist_th_tp=3.0)
    with pytest.raises(InputError, match="class_range"):
        DetectionConfig(class_range={"car": 50.0})
    with pytest.raises(InputError, match="min_precision"):
        DetectionConfig(min_precision=1.0)


def test_calc_ap_and_calc_tp_rules():
    md = DetectionMetricData.no_predictions()
    assert calc_ap(md, 0.1, 0.1) == 0.0
    assert calc_tp(md, 0.1, "trans_err") == 1.0  # max recall below min_recall
    conf = np.linspace(1, 0, 101)
    conf[60:] = 0
    md = DetectionMetricData(np.linspace(0, 1, 101), np.ones(101), conf, *(np.arange(101.0),) * 5)
    assert calc_tp(md, 0.1, "trans_err") == float(np.mean(np.arange(11, 60)))
    assert calc_ap(md, 0.1, 0.1) == pytest.approx(1.0)


def test_error_helpers():
    assert cummean(np.array([np.nan, 1.0, np.nan, 3.0])).tolist() == [0.0, 1.0, 1.0, 2.0]
    assert cummean(np.array([np.nan, np.nan])).tolist() == [1.0, 1.0]
    assert yaw_diff(np.array([0.1]), np.array([0.1 + np.pi]), period=np.pi)[0] == pytest.approx(0.0, abs=1e-12)
    assert yaw_diff(np.array([3.1]), np.array([-3.1]))[0] == pytest.approx(2 * np.pi - 6.2, abs=1e-12)
    yaw = np.array([-3.0, -1.0, 0.0, 0.5, 3.1])
    assert np.allclose(quaternion_yaw(yaw_to_quaternion(yaw)), yaw, atol=1e-12)
    assert np.allclose(quaternion_yaw(3 * yaw_to_quaternion(yaw)), yaw, atol=1e-12)  # not unit length


def test_constructors_numpy_torch_and_sample_boxes():
    torch = pytest.importorskip("torch")
    to_ego = np.eye(4)
    to_ego[:3, 3] = (0.9, 0.0, 1.8)
    out = {"translation": torch.tensor([[10.0, 0.0, 0.0]]), "size": torch.tensor([SIZE]), "yaw": torch.tensor([0.2]),
           "label": torch.tensor([CAR]), "score": torch.tensor([0.8]), "velocity": torch.tensor([[1.0, 0.0]])}
    b = DetectionBoxes.from_per_sample(["s"], [out], to_ego=[to_ego])
    assert b.ego_translation.tolist() == [[10.9, 0.0, 1.8]]
    assert b.score.dtype == np.float64 and b.score[0] == pytest.approx(0.8)
    gt_boxes = Boxes(center=np.array([[10.0, 0, 0], [5, 5, 0]]), size=np.array([SIZE, SIZE]), yaw=np.array([0.2, 0.0]),
                     velocity=np.array([[1.0, 0], [np.nan, np.nan]]), names=["car", "ignored"],
                     attributes=["vehicle.moving", ""], num_pts=np.array([4, 9]))
    ego_to_global = np.eye(4)
    ego_to_global[:3, 3] = (500.0, 300.0, 0.0)
    ego_to_global[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # ego heading +90 deg in the world
    gt = DetectionBoxes.from_sample_boxes(
        [SimpleNamespace(token="s", boxes=gt_boxes, lidar_to_ego=to_ego, ego_to_global=ego_to_global)])
    # ego offset in world axes: R (lidar_to_ego @ center) = R (10.9, 0, 1.8) = (0, 10.9, 1.8)
    assert np.allclose(gt.ego_translation, [[0.0, 10.9, 1.8]])
    assert len(gt) == 1 and gt.class_names == ["car"] and gt.attribute[0] == ATTRIBUTES.index("vehicle.moving")
    r = evaluate_detection(gt, b)
    assert r.per_class["car"]["AP"] == pytest.approx(1.0) and r.per_class["car"]["AAE"] == 1.0


def test_results_dict_round_trip():
    gt, pred = all_classes_gt_and_perfect_preds()
    back = parse_detection_results(detection_results_dict(pred), "p.json", is_gt=False)
    assert back.sample_tokens == pred.sample_tokens
    grouped = np.argsort(pred.sample, kind="stable")  # the file lists boxes sample by sample
    for name in ("sample", "translation", "size", "label", "score", "attribute", "ego_translation", "num_pts"):
        assert np.array_equal(getattr(back, name), getattr(pred, name)[grouped]), name
    assert np.allclose(back.yaw, pred.yaw[grouped], atol=1e-12)
    assert evaluate_detection(gt, back).NDS == pytest.approx(evaluate_detection(gt, pred).NDS, abs=1e-12)


def test_invalid_boxes_rejected():
    with pytest.raises(InputError, match="size"):
        DetectionBoxes.from_arrays(["s"], [0], [(0, 0, 0)], [(0, 1, 1)], [0], [CAR])
    with pytest.raises(InputError, match="score"):
        DetectionBoxes.from_arrays(["s"], [0], [(0, 0, 0)], [SIZE], [0], [CAR], score=[np.nan])
    with pytest.raises(InputError, match="label"):
        DetectionBoxes.from_arrays(["s"], [0], [(0, 0, 0)], [SIZE], [0], [10])


def test_fast_and_checked_parsers_agree_on_valid_files():
    import json
    from pathlib import Path

    from mjpbench.metrics.io import _parse_checked, _parse_fast

    cases = json.loads((Path(__file__).parent / "data" / "devkit_golden.json").read_text())["cases"]
    for case in [c for c in cases if "gt" in c][-3:]:  # world-frame ego offsets, NaN velocities, num_pts
        for key, is_gt in (("gt", True), ("pred", False)):
            fast = _parse_fast(case[key]["results"], is_gt)
            checked = _parse_checked(case[key]["results"], key, is_gt)
            assert fast is not None
            for name in ("sample", "translation", "size", "yaw", "velocity", "label", "score", "attribute",
                         "ego_translation", "num_pts"):
                assert np.array_equal(getattr(fast, name), getattr(checked, name), equal_nan=True), name
    # A JSON boolean where a number belongs is rejected by both paths (the fast one defers).
    bad = {"t": [{"sample_token": "t", "translation": [True, 0, 0], "size": [1, 1, 1], "rotation": [1, 0, 0, 0],
                  "velocity": [0, 0], "detection_name": "car", "detection_score": 0.5, "attribute_name": ""}]}
    assert _parse_fast(bad, False) is None
    with pytest.raises(InputError, match=r'results\["t"\]\[0\].translation: expected numbers'):
        _parse_checked(bad, "f.json", False)


def test_boxes_copy_inputs_and_are_read_only():
    xyz = np.array([[1.0, 2.0, 0.0]])
    b = DetectionBoxes.from_arrays(["s"], np.array([0], np.int32), xyz, [SIZE], [0.0], [CAR])
    assert xyz.flags.writeable  # the caller's array is not frozen
    xyz[0, 0] = 99.0
    assert b.translation[0, 0] == 1.0 and b.sample.dtype == np.int64
    with pytest.raises(ValueError):
        b.translation[0, 0] = 5.0
