"""The nuScenes detection algorithm, vectorised: filtering, greedy matching, curves, AP, TP errors.

Mirrors the devkit's `eval/detection/algo.py` (`accumulate`, `calc_ap`, `calc_tp`) and the range
and point-count parts of `eval/common/loaders.py::filter_eval_boxes`, decision for decision:

* Predictions of a class are processed by descending score; equal scores go in *descending*
  order of the box's position in the sample-grouped prediction list (the devkit sorts
  `(score, index)` tuples ascending and reverses the list).
* Each prediction takes the closest not-yet-taken ground-truth box of its class in its sample
  (the first one on equal distances), and is a true positive when that distance is `< dist_th`.
* Precision and confidence are interpolated onto 101 recall points with `np.interp(right=0)`;
  the devkit (v1.2) applies no precision envelope, and neither do we.

Matching differs from the devkit only in *how* it is computed: samples are independent, so
instead of looping over predictions we loop over "rank within sample" and handle the k-th
prediction of every sample at once, for all distance thresholds together.

Not reproduced: the devkit also drops bicycle/motorcycle boxes inside annotated bike racks,
which needs the nuScenes database; results files carry no bike racks, so that filter is skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjpbench.data.classes import DETECTION_CLASSES
from mjpbench.metrics.detection.boxes import NO_ATTRIBUTE, DetectionBoxes
from mjpbench.metrics.detection.config import DetectionConfig
from mjpbench.metrics.detection.utils import (
    attr_acc,
    center_distance,
    cummean,
    scale_iou,
    velocity_l2,
    yaw_diff,
)

N_RECALL = 101  # DetectionMetricData.nelem
ERROR_KEYS: tuple[str, ...] = ("trans_err", "vel_err", "scale_err", "orient_err", "attr_err")


@dataclass(frozen=True)
class DetectionMetricData:
    """Curves of one class at one distance threshold, sampled at 101 recall points."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    trans_err: np.ndarray
    vel_err: np.ndarray
    scale_err: np.ndarray
    orient_err: np.ndarray
    attr_err: np.ndarray

    @classmethod
    def no_predictions(cls) -> DetectionMetricData:
        """The curves of a class with no ground truth or no true positive."""
        return cls(
            recall=np.linspace(0, 1, N_RECALL),
            precision=np.zeros(N_RECALL),
            confidence=np.zeros(N_RECALL),
            **{key: np.ones(N_RECALL) for key in ERROR_KEYS},
        )

    @property
    def max_recall_ind(self) -> int:
        """Index of the highest recall reached: the last point with non-zero confidence."""
        non_zero = np.nonzero(self.confidence)[0]
        return 0 if len(non_zero) == 0 else int(non_zero[-1])


def filter_boxes(boxes: DetectionBoxes, config: DetectionConfig) -> np.ndarray:
    """Rows that take part in the evaluation: within the class's range (`ego_dist < range`)
    and not known to hold zero points."""
    ranges = np.array([config.class_range[name] for name in DETECTION_CLASSES])
    return np.nonzero((boxes.ego_dist < ranges[boxes.label]) & (boxes.num_pts != 0))[0]


def devkit_order(boxes: DetectionBoxes, rows: np.ndarray) -> np.ndarray:
    """`rows` reordered as the devkit's `EvalBoxes.all` lists them: grouped by sample in the
    order of `boxes.sample_tokens` (the results file's key order), keeping row order within a
    sample."""
    return rows[np.argsort(boxes.sample[rows], kind="stable")]


@dataclass(frozen=True)
class ClassMatches:
    """Greedy-matching outcome of one class for every distance threshold."""

    pred_rows: np.ndarray  # (P,) prediction rows in processing order (descending score)
    matched_gt: np.ndarray  # (T, P) ground-truth row matched by each prediction, -1 if none
    gt_rows: np.ndarray  # (G,) the class's evaluated ground-truth rows

    @property
    def npos(self) -> int:
        return len(self.gt_rows)


def _rank_within_group(groups: np.ndarray) -> np.ndarray:
    """For a sequence of group ids, each element's 0-based position among its group's elements."""
    n = len(groups)
    perm = np.argsort(groups, kind="stable")
    g_sorted = groups[perm]
    starts = np.r_[0, np.nonzero(g_sorted[1:] != g_sorted[:-1])[0] + 1]
    run_start = np.repeat(starts, np.diff(np.r_[starts, n]))
    rank = np.empty(n, np.int64)
    rank[perm] = np.arange(n) - run_start
    return rank


def match_class(
    gt: DetectionBoxes,
    gt_rows: np.ndarray,
    pred: DetectionBoxes,
    pred_rows: np.ndarray,
    dist_ths: tuple[float, ...],
) -> ClassMatches:
    """Greedy matching of one class's predictions to its ground truth at several thresholds.

    `gt_rows` and `pred_rows` are this class's rows in devkit order; predictions of `pred` refer
    to samples by the same index as `gt` (the caller aligns them).
    """
    n_th = len(dist_ths)
    # Descending score, ties by descending list position: a stable ascending sort, reversed.
    order = pred_rows[np.argsort(pred.score[pred_rows], kind="stable")[::-1]]
    matched = np.full((n_th, len(order)), -1, np.int64)
    if len(order) == 0 or len(gt_rows) == 0:
        return ClassMatches(order, matched, gt_rows)

    # Pad each sample's ground truth (devkit order within the sample) into a (S, G) table.
    gt_sample = gt.sample[gt_rows]
    gt_slot = _rank_within_group(gt_sample)
    samples_with_gt, gt_compact = np.unique(gt_sample, return_inverse=True)
    n_s, n_g = len(samples_with_gt), int(gt_slot.max()) + 1
    gt_table = np.full((n_s, n_g), -1, np.int64)
    gt_table[gt_compact, gt_slot] = gt_rows
    gt_xy = np.zeros((n_s, n_g, 2))
    gt_xy[gt_compact, gt_slot] = gt.translation[gt_rows, :2]
    taken0 = gt_table < 0  # padding counts as taken so it is never matched

    # Only predictions in samples that hold ground truth of this class can match anything.
    compact_of_sample = np.full(len(gt.sample_tokens), -1, np.int64)
    compact_of_sample[samples_with_gt] = np.arange(n_s)
    pred_compact = compact_of_sample[pred.sample[order]]
    live = np.nonzero(pred_compact >= 0)[0]  # positions in `order`
    rank = _rank_within_group(pred_compact[live])
    by_rank = np.argsort(rank, kind="stable")
    live, rank = live[by_rank], rank[by_rank]
    bounds = np.r_[0, np.nonzero(np.diff(rank))[0] + 1, len(rank)]

    taken = np.broadcast_to(taken0, (n_th, n_s, n_g)).copy()
    ths = np.asarray(dist_ths)[:, None]
    pred_xy = pred.translation[order, :2]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        pos = live[lo:hi]  # the k-th prediction of each sample that has one (distinct samples)
        s = pred_compact[pos]
        dist = center_distance(gt_xy[s], pred_xy[pos][:, None, :])  # (n, G)
        masked = np.where(taken[:, s, :], np.inf, dist[None])  # (T, n, G)
        best = np.argmin(masked, axis=2)  # first index on ties, like the devkit's strict `<`
        best_dist = np.take_along_axis(masked, best[..., None], axis=2)[..., 0]
        hit = best_dist < ths
        t_i, p_i = np.nonzero(hit)
        taken[t_i, s[p_i], best[t_i, p_i]] = True
        matched[t_i, pos[p_i]] = gt_table[s[p_i], best[t_i, p_i]]
    return ClassMatches(order, matched, gt_rows)


def tp_errors(gt: DetectionBoxes, pred: DetectionBoxes, gt_rows: np.ndarray, pred_rows: np.ndarray,
              class_name: str) -> dict[str, np.ndarray]:
    """The five TP errors of matched (ground truth, prediction) row pairs, keyed as `ERROR_KEYS`."""
    period = np.pi if class_name == "barrier" else 2 * np.pi
    return {
        "trans_err": center_distance(gt.translation[gt_rows, :2], pred.translation[pred_rows, :2]),
        "vel_err": velocity_l2(gt.velocity[gt_rows], pred.velocity[pred_rows]),
        "scale_err": 1 - scale_iou(gt.size[gt_rows], pred.size[pred_rows]),
        "orient_err": yaw_diff(gt.yaw[gt_rows], pred.yaw[pred_rows], period=period),
        "attr_err": 1 - attr_acc(gt.attribute[gt_rows], pred.attribute[pred_rows], NO_ATTRIBUTE),
    }


def accumulate(
    gt: DetectionBoxes,
    pred: DetectionBoxes,
    matches: ClassMatches,
    th_index: int,
    class_name: str,
) -> DetectionMetricData:
    """Precision/recall curve and TP-error curves of one class at one threshold."""
    matched_gt = matches.matched_gt[th_index]
    is_tp = matched_gt >= 0
    errors = tp_errors(gt, pred, matched_gt[is_tp], matches.pred_rows[is_tp], class_name)
    return curves(is_tp, pred.score[matches.pred_rows], matches.npos, errors)


def curves(is_tp: np.ndarray, conf: np.ndarray, npos: float,
           errors: dict[str, np.ndarray] | None) -> DetectionMetricData:
    """The curves from predictions in processing order: `is_tp` and `conf` per prediction,
    `npos` ground-truth boxes, `errors` per true positive (in the same order; None when only the
    precision curve is wanted: the error curves are then ones). Also what a scene bootstrap
    evaluates, with each prediction repeated as often as its scene is drawn."""
    if npos == 0 or not is_tp.any():
        return DetectionMetricData.no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, N_RECALL)
    prec = np.interp(rec_interp, rec, prec, right=0)
    conf_interp = np.interp(rec_interp, rec, conf, right=0)

    match_conf = conf[is_tp]
    # TP errors as functions of confidence: running means, re-sampled at the curve's confidences
    # (reversed, since np.interp needs increasing x).
    error_curves = {
        key: np.interp(conf_interp[::-1], match_conf[::-1], cummean(err)[::-1])[::-1]
        for key, err in errors.items()
    } if errors is not None else {key: np.ones(N_RECALL) for key in ERROR_KEYS}
    return DetectionMetricData(recall=rec_interp, precision=prec, confidence=conf_interp, **error_curves)


def calc_ap(md: DetectionMetricData, min_recall: float, min_precision: float) -> float:
    """Average precision over recalls above `min_recall`, precision offset by `min_precision`."""
    prec = np.copy(md.precision)
    prec = prec[round(100 * min_recall) + 1:]  # +1 leaves out the min-recall bin itself
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(md: DetectionMetricData, min_recall: float, metric_name: str) -> float:
    """Mean TP error between `min_recall` (exclusive) and the highest recall reached; 1.0 when
    that range is empty."""
    first_ind = round(100 * min_recall) + 1
    last_ind = md.max_recall_ind
    if last_ind < first_ind:
        return 1.0
    return float(np.mean(getattr(md, metric_name)[first_ind: last_ind + 1]))
