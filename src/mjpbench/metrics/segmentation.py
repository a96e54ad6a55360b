"""BEV map-segmentation IoU as BEVFusion's `evaluate_map`, accumulated in a streaming meter.

For every class and threshold t in {0.35, 0.40, ..., 0.65}, a cell is predicted positive when
`prob >= t`; TP, FP and FN are summed over the whole set; IoU = TP / (TP + FP + FN + 1e-7); a
class scores its best IoU over the thresholds, and mIoU is the mean over the six classes of
`MAP_LAYERS`. Two deliberate details:

* The thresholds are compared as float32 values, as BEVFusion's `torch.tensor([0.35, ...])` is,
  so a probability stored as float32 0.35 counts as positive at 0.35.
* Counts are exact int64 (BEVFusion sums them in float32, which rounds once a class's count
  passes 2**24 cells); the IoU is computed in float64.

Besides the totals, `update` keeps each sample's (classes, thresholds) counts (a few hundred
integers a sample): `evidence()` returns them for the scene bootstrap, whose replicates sum them
with each scene counted as often as it is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mjpbench.data.classes import MAP_LAYERS
from mjpbench.errors import InputError

SEG_THRESHOLDS: tuple[float, ...] = (0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65)
IOU_EPS = 1e-7


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):  # torch.Tensor
        x = x.detach().cpu()
        if x.dtype.is_floating_point and str(x.dtype) in ("torch.bfloat16", "torch.float16"):
            x = x.float()
        return x.numpy()
    return np.asarray(x)


class SegmentationMeter:
    """Streaming TP/FP/FN counts per class and threshold.

    Example:
        >>> meter = SegmentationMeter()
        >>> for probs, masks in batches:        # (N, 6, H, W) float, (N, 6, H, W) bool
        ...     meter.update(probs, masks)
        >>> meter.compute()["mIoU"]
    """

    def __init__(self, class_names: tuple[str, ...] = MAP_LAYERS, thresholds: tuple[float, ...] = SEG_THRESHOLDS) -> None:
        if list(thresholds) != sorted(thresholds) or len(set(thresholds)) != len(thresholds):
            raise InputError(f"thresholds: must be strictly increasing, got {thresholds}")
        self.class_names = tuple(class_names)
        self.thresholds = tuple(float(t) for t in thresholds)
        # float32 thresholds, widened exactly to float64 for comparing any input dtype.
        self._thr = np.asarray(self.thresholds, dtype=np.float32).astype(np.float64)
        n_c, n_t = len(self.class_names), len(self.thresholds)
        self.tp = np.zeros((n_c, n_t), np.int64)
        self.fp = np.zeros((n_c, n_t), np.int64)
        self.fn = np.zeros((n_c, n_t), np.int64)
        self.num_samples = 0
        self._per_sample: list[np.ndarray] = []  # (3, classes, thresholds): TP, FP, FN

    def update(self, pred: Any, gt: Any) -> None:
        """Add a batch: `pred` (N, C, H, W) probabilities, `gt` (N, C, H, W) booleans (numpy or
        torch; gt may also be 0/1 integers)."""
        p = _to_numpy(pred)
        g = _to_numpy(gt)
        n_c = len(self.class_names)
        if p.ndim != 4 or p.shape[1] != n_c:
            raise InputError(f"pred: expected shape (N, {n_c}, H, W), got {tuple(p.shape)}")
        if g.shape != p.shape:
            raise InputError(f"gt: shape {tuple(g.shape)} does not match pred shape {tuple(p.shape)}")
        if not np.issubdtype(p.dtype, np.floating):
            raise InputError(f"pred: expected float probabilities, got dtype {p.dtype}")
        if g.dtype != np.bool_:
            if not (np.issubdtype(g.dtype, np.integer) or np.issubdtype(g.dtype, np.floating)) or not np.isin(g, (0, 1)).all():
                raise InputError(f"gt: expected booleans (or 0/1), got dtype {g.dtype} with other values")
            g = g.astype(bool)
        for n in range(p.shape[0]):
            counts = self._sample_counts(p[n], g[n])
            self._per_sample.append(counts)
            self.tp += counts[0]
            self.fp += counts[1]
            self.fn += counts[2]
        self.num_samples += int(p.shape[0])

    def _sample_counts(self, p: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(3, classes, thresholds) TP, FP, FN of one sample's (C, H, W) probabilities and masks."""
        n_c, n_t = len(self.class_names), len(self.thresholds)
        counts = np.zeros((3, n_c, n_t), np.int64)
        for c in range(n_c):
            probs = p[c].reshape(-1).astype(np.float64, copy=False)
            mask = g[c].reshape(-1)
            # Number of thresholds each probability reaches; a cell is positive at threshold i
            # exactly when level > i. NaN reaches none (NaN >= t is False).
            level = np.searchsorted(self._thr, probs, side="right")
            level[np.isnan(probs)] = 0
            hist = np.bincount(level + (n_t + 1) * mask, minlength=2 * (n_t + 1))
            neg_hist, pos_hist = hist[: n_t + 1], hist[n_t + 1:]
            # positives at threshold i: cells with level >= i + 1 (a reversed cumulative sum)
            pos_at = np.cumsum(pos_hist[::-1])[::-1][1:]
            neg_at = np.cumsum(neg_hist[::-1])[::-1][1:]
            counts[:, c] = pos_at, neg_at, int(pos_hist.sum()) - pos_at
        return counts

    def iou(self) -> np.ndarray:
        """(classes, thresholds) IoU of everything seen so far."""
        return _iou(self.tp, self.fp, self.fn)

    def compute(self) -> dict[str, Any]:
        """{"mIoU": float, "per_class_IoU": {class: best IoU over thresholds}}."""
        best = self.iou().max(axis=1)
        return {
            "mIoU": float(best.mean()),
            "per_class_IoU": {name: float(v) for name, v in zip(self.class_names, best)},
        }

    def evidence(self, scenes: tuple[str, ...]) -> SegmentationEvidence:
        """The per-sample counts so far, one sample per scene token in `scenes`."""
        if len(scenes) != len(self._per_sample):
            raise ValueError(f"{len(scenes)} scene tokens for {len(self._per_sample)} samples")
        counts = np.stack(self._per_sample) if self._per_sample else np.zeros((0, 3, *self.tp.shape), np.int64)
        return SegmentationEvidence(tuple(scenes), counts)


def _iou(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray) -> np.ndarray:
    return tp / (tp + fp + fn + IOU_EPS)


@dataclass(frozen=True)
class SegmentationEvidence:
    """Per-scene TP, FP, FN counts, (scenes, 3, classes, thresholds): what mIoU is computed
    from, for any resampling of the scenes."""

    scenes: tuple[str, ...]
    counts: np.ndarray

    task = "seg"

    def metrics(self, weights: np.ndarray | None = None) -> dict[str, float]:
        """mIoU with scene s counted `weights[s]` times (None: once each)."""
        total = self.counts.sum(axis=0) if weights is None else np.tensordot(weights, self.counts, axes=1)
        return {"mIoU": float(_iou(*total).max(axis=1).mean())}

    def arrays(self) -> dict[str, np.ndarray]:
        return {"scenes": np.asarray(self.scenes, dtype=str), "counts": self.counts}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> SegmentationEvidence:
        return cls(tuple(str(s) for s in arrays["scenes"]), np.asarray(arrays["counts"], np.int64))
