"""Scene evidence and the paired scene bootstrap: evidence reproduces the metrics exactly, a
resampling of scenes equals evaluating the explicitly resampled set, intervals are paired."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mjpbench.errors import InputError
from mjpbench.metrics import evaluate_detection
from mjpbench.metrics.bootstrap import paired_difference, percentile_interval, replicate_metrics, scene_weights
from mjpbench.metrics.detection.boxes import DetectionBoxes
from mjpbench.metrics.detection.evidence import detection_evidence
from mjpbench.metrics.evidence import bootstrap_of, load_bootstrap, load_evidence, save_bootstrap, save_evidence
from mjpbench.metrics.io import parse_detection_results
from mjpbench.metrics.segmentation import SegmentationMeter

GOLDEN = Path(__file__).parent / "data" / "devkit_golden.json"
N_SCENES = 6


def _case(seed: int, n_scenes: int = N_SCENES) -> tuple[DetectionBoxes, DetectionBoxes]:
    """Random ground truth of three classes in `n_scenes` scenes; predictions = jittered copies of
    most boxes plus false positives, with continuous (tie-free) scores."""
    rng = np.random.default_rng(seed)
    gt_cols, pred_cols = [], []
    for _ in range(n_scenes):
        n = int(rng.integers(2, 9))
        t = np.c_[rng.uniform(-30, 30, (n, 2)), np.zeros(n)]
        size = rng.uniform(1, 4, (n, 3))
        yaw = rng.uniform(-np.pi, np.pi, n)
        label = rng.choice([0, 1, 8], n)  # car, truck, pedestrian
        gt_cols.append({"translation": t, "size": size, "yaw": yaw, "label": label})
        keep = rng.random(n) < 0.8
        m_fp = int(rng.integers(0, 4))
        pred_cols.append({
            "translation": np.r_[t[keep] + np.c_[rng.normal(0, 0.8, (keep.sum(), 2)), np.zeros(keep.sum())],
                                 np.c_[rng.uniform(-30, 30, (m_fp, 2)), np.zeros(m_fp)]],
            "size": np.r_[size[keep] * rng.uniform(0.8, 1.2, (keep.sum(), 3)), rng.uniform(1, 4, (m_fp, 3))],
            "yaw": np.r_[yaw[keep] + rng.normal(0, 0.2, keep.sum()), rng.uniform(-np.pi, np.pi, m_fp)],
            "label": np.r_[label[keep], rng.choice([0, 1, 8], m_fp)],
            "score": rng.random(int(keep.sum()) + m_fp),
        })
    tokens = [f"scene{i}" for i in range(n_scenes)]
    return DetectionBoxes.from_per_sample(tokens, gt_cols), DetectionBoxes.from_per_sample(tokens, pred_cols)


def _resampled(boxes: DetectionBoxes, weights: np.ndarray) -> DetectionBoxes:
    """The set with scene s repeated weights[s] times, each copy a scene of its own."""
    rows, sample, tokens = [], [], []
    for s, w in enumerate(weights):
        for copy in range(int(w)):
            mine = np.nonzero(boxes.sample == s)[0]
            rows.append(mine)
            sample.append(np.full(len(mine), len(tokens)))
            tokens.append(f"{boxes.sample_tokens[s]}#{copy}")
    take = np.concatenate(rows)
    columns = {f.name: getattr(boxes, f.name)[take] for f in dataclasses.fields(boxes)
               if f.name not in ("sample_tokens", "sample")}
    return DetectionBoxes(sample_tokens=tuple(tokens), sample=np.concatenate(sample), **columns)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detection_evidence_reproduces_the_metrics_exactly(seed: int) -> None:
    gt, pred = _case(seed)
    result = evaluate_detection(gt, pred)
    metrics = detection_evidence(gt, pred).metrics()
    assert metrics == {"mAP": result.mAP, "NDS": result.NDS}


def test_detection_evidence_equals_the_devkit_on_golden_cases() -> None:
    cases = [c for c in json.loads(GOLDEN.read_text())["cases"] if "gt" in c]
    assert cases
    for case in cases:
        gt = parse_detection_results(case["gt"], "gt", is_gt=True)
        pred = parse_detection_results(case["pred"], "pred", is_gt=False)
        metrics = detection_evidence(gt, pred).metrics()
        assert abs(metrics["mAP"] - case["expected"]["mean_ap"]) <= 1e-9, case["name"]
        assert abs(metrics["NDS"] - case["expected"]["nd_score"]) <= 1e-9, case["name"]


@pytest.mark.parametrize("weights", [[2, 0, 1, 3, 0, 0], [1, 1, 1, 1, 1, 1], [0, 0, 0, 0, 0, 6], [6, 0, 0, 0, 0, 0]])
def test_resampled_detection_metrics_equal_evaluating_the_resampled_set(weights: list[int]) -> None:
    gt, pred = _case(3)
    w = np.asarray(weights)
    result = evaluate_detection(_resampled(gt, w), _resampled(pred, w))
    metrics = detection_evidence(gt, pred).metrics(w)
    assert metrics["mAP"] == pytest.approx(result.mAP, abs=1e-12)
    assert metrics["NDS"] == pytest.approx(result.NDS, abs=1e-12)


def _seg_batches(seed: int, n: int = N_SCENES) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    probs = rng.random((n, 6, 8, 8)).astype(np.float32)
    masks = rng.random((n, 6, 8, 8)) < 0.3
    return probs, masks


def test_segmentation_evidence_resampling_equals_the_meter_on_the_resampled_set() -> None:
    probs, masks = _seg_batches(0)
    meter = SegmentationMeter()
    meter.update(probs[:2], masks[:2])
    meter.update(probs[2:], masks[2:])
    evidence = meter.evidence(tuple(f"s{i}" for i in range(N_SCENES)))
    assert evidence.metrics() == {"mIoU": meter.compute()["mIoU"]}
    w = np.array([0, 3, 1, 0, 2, 0])
    again = SegmentationMeter()
    take = np.repeat(np.arange(N_SCENES), w)
    again.update(probs[take], masks[take])
    assert evidence.metrics(w)["mIoU"] == again.compute()["mIoU"]


def test_scene_weights_are_fixed_draws_of_every_scene_count() -> None:
    w = scene_weights(5, replicates=200)
    assert w.shape == (200, 5) and (w.sum(axis=1) == 5).all() and (w >= 0).all()
    assert np.array_equal(w, scene_weights(5, replicates=200))  # the same replicates for every run
    assert not np.array_equal(w[0], w[1])
    # each scene is drawn once per replicate on average
    assert abs(w.mean() - 1.0) < 0.05


def test_bootstrap_needs_two_scenes() -> None:
    with pytest.raises(InputError, match="at least two held-out scenes, got 1"):
        scene_weights(1)


def test_percentile_interval_on_a_hand_built_sample() -> None:
    reps = np.arange(101, dtype=float)  # percentiles 2.5 and 97.5 of 0..100 are 2.5 and 97.5
    interval = percentile_interval(50.0, reps)
    assert (interval.estimate, interval.low, interval.high) == pytest.approx((50.0, 2.5, 97.5), abs=1e-12)
    assert interval.significant
    assert not percentile_interval(0.0, reps - 50).significant


def test_paired_difference_is_zero_against_itself_and_positive_against_a_worse_run() -> None:
    gt, pred = _case(4, n_scenes=12)
    evidence = detection_evidence(gt, pred)
    same = paired_difference(evidence, evidence, "mAP", replicates=50)
    assert (same.estimate, same.low, same.high) == (0.0, 0.0, 0.0) and not same.significant
    worse = dataclasses.replace(pred, score=np.random.default_rng(9).random(len(pred)))  # scores shuffled
    diff = paired_difference(evidence, detection_evidence(gt, worse), "mAP", replicates=200)
    full = evidence.metrics()["mAP"] - detection_evidence(gt, worse).metrics()["mAP"]
    assert diff.estimate == full and diff.low <= full <= diff.high


def test_paired_difference_refuses_different_scenes() -> None:
    a = detection_evidence(*_case(0))
    b = detection_evidence(*_case(0, n_scenes=5))
    with pytest.raises(InputError, match="same held-out scenes"):
        paired_difference(a, b, "mAP", replicates=5)


def test_replicates_are_the_metric_under_each_weight_row() -> None:
    evidence = detection_evidence(*_case(5))
    w = scene_weights(N_SCENES, replicates=4)
    reps = replicate_metrics(evidence, w)
    assert reps["mAP"].tolist() == [evidence.metrics(row)["mAP"] for row in w]


def test_evidence_files_round_trip(tmp_path: Path) -> None:
    det = detection_evidence(*_case(6))
    save_evidence(tmp_path / "det.npz", det)
    back = load_evidence(tmp_path / "det.npz")
    assert back.scenes == det.scenes and back.metrics() == det.metrics()
    w = scene_weights(N_SCENES, replicates=3)
    assert replicate_metrics(back, w)["NDS"].tolist() == replicate_metrics(det, w)["NDS"].tolist()
    meter = SegmentationMeter()
    meter.update(*_seg_batches(1))
    seg = meter.evidence(tuple(f"s{i}" for i in range(N_SCENES)))
    save_evidence(tmp_path / "seg.npz", seg)
    assert load_evidence(tmp_path / "seg.npz").metrics() == seg.metrics()


def test_a_broken_evidence_file_is_a_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz: not a readable evidence file"):
        load_evidence(bad)
    with pytest.raises(InputError, match="no such evidence file"):
        load_evidence(tmp_path / "absent.npz")


def test_bootstrap_files_store_the_fixed_replicates(tmp_path: Path) -> None:
    gt, pred = _case(7)
    evidence = detection_evidence(gt, pred)
    save_bootstrap(tmp_path / "a.npz", bootstrap_of(evidence, replicates=30))
    worse = dataclasses.replace(pred, score=np.random.default_rng(1).random(len(pred)))
    save_bootstrap(tmp_path / "b.npz", bootstrap_of(detection_evidence(gt, worse), replicates=30))
    a, b = load_bootstrap(tmp_path / "a.npz"), load_bootstrap(tmp_path / "b.npz")
    assert a.pairs_with(b) and a.metrics == evidence.metrics() and a.scenes == evidence.scenes
    expected = replicate_metrics(evidence, scene_weights(N_SCENES, replicates=30))
    assert a.replicates["mAP"].tolist() == expected["mAP"].tolist()
    # the paired difference from stored replicates equals the one computed from the evidence
    direct = paired_difference(evidence, detection_evidence(gt, worse), "mAP", replicates=30)
    stored = percentile_interval(a.metrics["mAP"] - b.metrics["mAP"], a.replicates["mAP"] - b.replicates["mAP"])
    assert stored == direct


def test_one_matching_gives_both_the_metrics_and_the_evidence() -> None:
    from mjpbench.metrics.detection.evidence import evaluate_with_evidence

    gt, pred = _case(8)
    result, evidence = evaluate_with_evidence(gt, pred)
    alone = evaluate_detection(gt, pred)
    assert result.label_aps == alone.label_aps and result.NDS == alone.NDS
    assert evidence.metrics() == detection_evidence(gt, pred).metrics() == {"mAP": alone.mAP, "NDS": alone.NDS}
