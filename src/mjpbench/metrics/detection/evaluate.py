"""`evaluate_detection`: nuScenes mAP, TP errors and NDS of predictions against ground truth.

This is the one detection evaluation of mjpbench: the CLI (`mjpbench eval det`), training-time
evaluation and every sweep call it. It follows the devkit's `DetectionEval.evaluate` and
`DetectionMetrics` (mean over thresholds, NaN-aware mean over classes, NDS with TP scores
`max(0, 1 - err)`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mjpbench.data.classes import DETECTION_CLASSES
from mjpbench.errors import InputError
from mjpbench.metrics.detection.algo import (
    DetectionMetricData,
    accumulate,
    calc_ap,
    calc_tp,
    devkit_order,
    filter_boxes,
    ClassMatches,
    match_class,
)
from mjpbench.metrics.detection.boxes import DetectionBoxes
from mjpbench.metrics.detection.config import (
    DETECTION_CVPR_2019,
    TP_METRIC_SHORT,
    TP_METRICS,
    UNDEFINED_TP_METRICS,
    DetectionConfig,
)


@dataclass(frozen=True)
class DetectionResult:
    """Summary metrics of one evaluation.

    Attributes:
        label_aps: class -> distance threshold -> AP.
        label_tp_errors: class -> TP metric (`trans_err`, ...) -> error; NaN where undefined.
        config: the configuration used.
        metric_data: (class, threshold) -> curves, for plots and debugging.
    """

    label_aps: dict[str, dict[float, float]]
    label_tp_errors: dict[str, dict[str, float]]
    config: DetectionConfig
    metric_data: dict[tuple[str, float], DetectionMetricData]

    @property
    def mean_dist_aps(self) -> dict[str, float]:
        """AP per class, averaged over distance thresholds."""
        return {name: float(np.mean(list(aps.values()))) for name, aps in self.label_aps.items()}

    @property
    def mAP(self) -> float:  # noqa: N802 - the metric's name
        return float(np.mean(list(self.mean_dist_aps.values())))

    @property
    def tp_errors(self) -> dict[str, float]:
        """Mean of each TP error over the classes where it is defined."""
        out = {}
        for metric in TP_METRICS:
            values = np.array([self.label_tp_errors[name][metric] for name in self.config.class_names])
            out[metric] = float(np.nanmean(values)) if not np.isnan(values).all() else math.nan
        return out

    @property
    def tp_scores(self) -> dict[str, float]:
        """1 - error, floored at 0 (errors such as AVE are unbounded)."""
        return {metric: max(0.0, 1.0 - err) for metric, err in self.tp_errors.items()}

    @property
    def NDS(self) -> float:  # noqa: N802 - the metric's name
        weight = self.config.mean_ap_weight
        total = float(weight * self.mAP + np.sum(list(self.tp_scores.values())))
        return total / float(weight + len(TP_METRICS))

    @property
    def mATE(self) -> float:  # noqa: N802
        return self.tp_errors["trans_err"]

    @property
    def mASE(self) -> float:  # noqa: N802
        return self.tp_errors["scale_err"]

    @property
    def mAOE(self) -> float:  # noqa: N802
        return self.tp_errors["orient_err"]

    @property
    def mAVE(self) -> float:  # noqa: N802
        return self.tp_errors["vel_err"]

    @property
    def mAAE(self) -> float:  # noqa: N802
        return self.tp_errors["attr_err"]

    @property
    def per_class(self) -> dict[str, dict[str, float]]:
        """class -> {AP, ATE, ASE, AOE, AVE, AAE}."""
        aps = self.mean_dist_aps
        return {
            name: {"AP": aps[name], **{TP_METRIC_SHORT[m]: self.label_tp_errors[name][m] for m in TP_METRICS}}
            for name in self.config.class_names
        }

    def to_dict(self) -> dict[str, Any]:
        """The CLI's `--json` object: summary metrics and `per_class`; NaN stays NaN here."""
        out: dict[str, Any] = {"mAP": self.mAP, "NDS": self.NDS}
        for metric in TP_METRICS:
            out["m" + TP_METRIC_SHORT[metric]] = self.tp_errors[metric]
        out["per_class"] = self.per_class
        return out


def _aligned_samples(gt: DetectionBoxes, pred: DetectionBoxes) -> DetectionBoxes:
    """`pred` re-indexed onto `gt.sample_tokens`; both must list the same samples (as the
    devkit asserts)."""
    if pred.sample_tokens == gt.sample_tokens:
        return pred
    gt_index = {token: i for i, token in enumerate(gt.sample_tokens)}
    missing = [t for t in pred.sample_tokens if t not in gt_index]
    if missing:
        raise InputError(f"predictions: sample '{missing[0]}' is not in the ground truth")
    if len(pred.sample_tokens) != len(gt.sample_tokens):
        pred_set = set(pred.sample_tokens)
        absent = next(t for t in gt.sample_tokens if t not in pred_set)
        raise InputError(f"predictions: ground-truth sample '{absent}' is missing from the predictions")
    remap = np.array([gt_index[t] for t in pred.sample_tokens], np.int64)
    return DetectionBoxes(
        sample_tokens=gt.sample_tokens,
        sample=remap[pred.sample] if len(pred) else pred.sample,
        translation=pred.translation,
        size=pred.size,
        yaw=pred.yaw,
        velocity=pred.velocity,
        label=pred.label,
        score=pred.score,
        attribute=pred.attribute,
        ego_translation=pred.ego_translation,
        num_pts=pred.num_pts,
    )


def match_classes(
    gt: DetectionBoxes, pred: DetectionBoxes, config: DetectionConfig
) -> tuple[DetectionBoxes, dict[str, ClassMatches]]:
    """The devkit's checks, filtering and greedy matching: `pred` re-indexed onto `gt`'s samples
    and each class's matches at every distance threshold (what every metric is computed from)."""
    counts = np.bincount(pred.sample, minlength=len(pred.sample_tokens)) if len(pred) else np.zeros(1, np.int64)
    if counts.max() > config.max_boxes_per_sample:
        worst = int(np.argmax(counts))
        raise InputError(
            f"predictions: sample '{pred.sample_tokens[worst]}' has {int(counts[worst])} boxes, "
            f"more than max_boxes_per_sample={config.max_boxes_per_sample}"
        )
    # Tie-breaking follows each file's own sample-grouped order, so order rows before re-indexing.
    pred_rows_all = devkit_order(pred, filter_boxes(pred, config))
    gt_rows_all = devkit_order(gt, filter_boxes(gt, config))
    pred = _aligned_samples(gt, pred)
    matches: dict[str, ClassMatches] = {}
    for name in config.class_names:
        label = DETECTION_CLASSES.index(name)
        gt_rows = gt_rows_all[gt.label[gt_rows_all] == label]
        pred_rows = pred_rows_all[pred.label[pred_rows_all] == label]
        matches[name] = match_class(gt, gt_rows, pred, pred_rows, config.dist_ths)
    return pred, matches


def class_tp_errors(md_tp: DetectionMetricData, name: str, config: DetectionConfig) -> dict[str, float]:
    """A class's TP errors from its curves at the TP threshold; NaN where undefined for it."""
    undefined = UNDEFINED_TP_METRICS.get(name, frozenset())
    return {
        metric: math.nan if metric in undefined else calc_tp(md_tp, config.min_recall, metric)
        for metric in TP_METRICS
    }


def evaluate_detection(
    gt: DetectionBoxes,
    pred: DetectionBoxes,
    config: DetectionConfig = DETECTION_CVPR_2019,
) -> DetectionResult:
    """nuScenes detection metrics of `pred` against `gt` (the devkit's `DetectionEval.evaluate`).

    Both sets must list the same sample tokens. Boxes are filtered by class range and point
    count, matched greedily per class and threshold, and summarised; see `algo` for details.

    Example:
        >>> result = evaluate_detection(gt_boxes, pred_boxes)
        >>> result.mAP, result.NDS, result.per_class["car"]["AP"]
    """
    pred, matches = match_classes(gt, pred, config)
    return summarize(gt, pred, matches, config)


def summarize(gt: DetectionBoxes, pred: DetectionBoxes, matches: dict[str, ClassMatches],
              config: DetectionConfig = DETECTION_CVPR_2019) -> DetectionResult:
    """The metrics of matches `match_classes` made (`pred` as it returned it, aligned on `gt`)."""
    label_aps: dict[str, dict[float, float]] = {}
    label_tp_errors: dict[str, dict[str, float]] = {}
    metric_data: dict[tuple[str, float], DetectionMetricData] = {}
    for name, class_matches in matches.items():
        label_aps[name] = {}
        for t, th in enumerate(config.dist_ths):
            md = accumulate(gt, pred, class_matches, t, name)
            metric_data[(name, th)] = md
            label_aps[name][th] = calc_ap(md, config.min_recall, config.min_precision)
        label_tp_errors[name] = class_tp_errors(metric_data[(name, config.dist_th_tp)], name, config)
    return DetectionResult(label_aps=label_aps, label_tp_errors=label_tp_errors, config=config, metric_data=metric_data)
