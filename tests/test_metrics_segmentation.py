"""BEVFusion map-segmentation IoU: exact values, the formula, streaming, inputs."""

from __future__ import annotations

import numpy as np
import pytest

from mjpbench.data.classes import MAP_LAYERS
from mjpbench.errors import InputError
from mjpbench.metrics import SEG_THRESHOLDS, SegmentationMeter
from mjpbench.metrics.io import evaluate_segmentation_npz, iter_npz_chunks


def direct_miou(pred: np.ndarray, gt: np.ndarray) -> tuple[float, list[float]]:
    """The issue's formula, written out plainly: per class and threshold, TP/FP/FN summed over
    the set; IoU = TP / (TP + FP + FN + 1e-7); best over thresholds; mean over classes."""
    best = []
    for c in range(pred.shape[1]):
        ious = []
        for t in SEG_THRESHOLDS:
            p = pred[:, c] >= np.float32(t)
            g = gt[:, c]
            tp = int(np.sum(p & g))
            fp = int(np.sum(p & ~g))
            fn = int(np.sum(~p & g))
            ious.append(tp / (tp + fp + fn + 1e-7))
        best.append(max(ious))
    return float(np.mean(best)), best


def test_hand_built_exact_values():
    pred = np.zeros((1, 6, 1, 4), np.float32)
    gt = np.zeros((1, 6, 1, 4), bool)
    pred[0, 0, 0] = [0.9, 0.5, 0.2, 0.7]
    gt[0, 0, 0] = [True, True, False, False]
    pred[0, 1, 0] = [0.6, 0.6, 0.1, 0.1]  # class 1: perfect at thresholds <= 0.6 (0.6 >= 0.6)
    gt[0, 1, 0] = [True, True, False, False]
    meter = SegmentationMeter()
    meter.update(pred, gt)
    iou = meter.iou()
    # class 0: thresholds 0.35..0.5 -> positives {0.9, 0.5, 0.7}: TP 2, FP 1, FN 0;
    #          0.55..0.65 -> {0.9, 0.7}: TP 1, FP 1, FN 1.
    assert iou[0].tolist() == [2 / (3 + 1e-7)] * 4 + [1 / (3 + 1e-7)] * 3
    assert iou[1].tolist() == [2 / (2 + 1e-7)] * 6 + [0.0]
    # Classes with no positives anywhere: IoU 0 (0 / 1e-7).
    assert iou[2:].max() == 0.0
    out = meter.compute()
    assert out["per_class_IoU"]["drivable_area"] == 2 / (3 + 1e-7)
    assert out["mIoU"] == pytest.approx((2 / (3 + 1e-7) + 2 / (2 + 1e-7)) / 6, abs=1e-15)
    assert list(out["per_class_IoU"]) == list(MAP_LAYERS)


def test_matches_direct_formula_and_streams():
    rng = np.random.default_rng(0)
    pred = rng.random((7, 6, 9, 11)).astype(np.float32)
    gt = rng.random((7, 6, 9, 11)) < np.linspace(0.1, 0.6, 6)[None, :, None, None]
    expected_miou, expected_best = direct_miou(pred, gt)
    whole = SegmentationMeter()
    whole.update(pred, gt)
    streamed = SegmentationMeter()
    for lo in range(0, 7, 3):
        streamed.update(pred[lo: lo + 3], gt[lo: lo + 3])
    assert np.array_equal(whole.tp, streamed.tp) and np.array_equal(whole.fp, streamed.fp)
    assert streamed.num_samples == 7
    out = streamed.compute()
    assert out["mIoU"] == expected_miou
    assert list(out["per_class_IoU"].values()) == expected_best


def test_threshold_boundary_is_float32_and_inclusive():
    torch = pytest.importorskip("torch")
    # A float32 probability of exactly 0.35 counts as positive at 0.35 (BEVFusion compares with
    # float32 thresholds), also when given as float64 or a torch tensor.
    for make in (lambda a: a.astype(np.float32), lambda a: a.astype(np.float64), lambda a: torch.from_numpy(a.astype(np.float32))):
        pred = make(np.full((1, 6, 1, 1), 0.35))
        meter = SegmentationMeter()
        meter.update(pred, torch.ones((1, 6, 1, 1), dtype=torch.bool) if isinstance(pred, torch.Tensor) else np.ones((1, 6, 1, 1), bool))
        assert meter.tp[:, 0].tolist() == [1] * 6
        assert meter.tp[:, 1].tolist() == [0] * 6  # 0.35 < 0.40


def test_nan_probability_is_never_positive_and_int_masks_accepted():
    pred = np.full((1, 6, 1, 2), np.nan, np.float32)
    pred[..., 1] = 0.9
    gt = np.ones((1, 6, 1, 2), np.uint8)
    meter = SegmentationMeter()
    meter.update(pred, gt)
    assert meter.tp[:, 0].tolist() == [1] * 6 and meter.fn[:, 0].tolist() == [1] * 6


def test_bad_inputs():
    meter = SegmentationMeter()
    with pytest.raises(InputError, match=r"gt: shape \(1, 6, 2, 2\) does not match pred shape \(1, 6, 3, 3\)"):
        meter.update(np.zeros((1, 6, 3, 3), np.float32), np.zeros((1, 6, 2, 2), bool))
    with pytest.raises(InputError, match=r"pred: expected shape \(N, 6, H, W\)"):
        meter.update(np.zeros((1, 5, 3, 3), np.float32), np.zeros((1, 5, 3, 3), bool))
    with pytest.raises(InputError, match="gt: expected booleans"):
        meter.update(np.zeros((1, 6, 1, 1), np.float32), np.full((1, 6, 1, 1), 2))
    with pytest.raises(InputError, match="pred: expected float"):
        meter.update(np.zeros((1, 6, 1, 1), np.int64), np.zeros((1, 6, 1, 1), bool))


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_is_read_in_chunks(tmp_path, compressed):
    rng = np.random.default_rng(1)
    pred = rng.random((5, 6, 4, 4)).astype(np.float32)
    gt = rng.random((5, 6, 4, 4)) < 0.3
    path = tmp_path / "seg.npz"
    (np.savez_compressed if compressed else np.savez)(path, pred=pred, gt=gt)
    chunks = list(iter_npz_chunks(path, "pred", 2))
    assert [len(c) for c in chunks] == [2, 2, 1]
    assert np.array_equal(np.concatenate(chunks), pred)
    assert evaluate_segmentation_npz(path, chunk=2) == {"mIoU": direct_miou(pred, gt)[0],
                                                        "per_class_IoU": dict(zip(MAP_LAYERS, direct_miou(pred, gt)[1]))}
