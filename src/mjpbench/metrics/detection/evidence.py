"""Scene evidence of a detection evaluation: what mAP and NDS are computed from, per scene.

Greedy matching never crosses samples, so once a set of predictions is matched, the metrics of
any resampling of its scenes follow without matching again: a scene drawn k times contributes
its predictions (with their true-positive flags, scores and TP errors) k times and its
ground-truth boxes k times to the counts. That is what `DetectionEvidence.metrics(weights)`
computes — the devkit's result on the resampled set of scenes — and what the paired scene
bootstrap of `mjpbench.metrics.bootstrap` evaluates a thousand times. With unit weights it
equals `evaluate_detection` (tests check it). One approximation: predictions of *different*
scenes with exactly equal scores keep their order from the unresampled set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjpbench.metrics.detection.algo import ERROR_KEYS, ClassMatches, calc_ap, curves, tp_errors
from mjpbench.metrics.detection.boxes import DetectionBoxes
from mjpbench.metrics.detection.config import DETECTION_CVPR_2019, DetectionConfig
from mjpbench.metrics.detection.evaluate import DetectionResult, class_tp_errors, match_classes, summarize


@dataclass(frozen=True)
class ClassEvidence:
    """One class's matched predictions, in processing order (descending score)."""

    pred_scene: np.ndarray  # (P,) scene index of each prediction
    score: np.ndarray  # (P,)
    is_tp: np.ndarray  # (T, P) true positive at each distance threshold
    errors: np.ndarray  # (len(ERROR_KEYS), P) TP errors at the TP threshold; NaN where not a TP there
    gt_scene: np.ndarray  # (G,) scene index of each evaluated ground-truth box


@dataclass(frozen=True)
class DetectionEvidence:
    scenes: tuple[str, ...]
    classes: dict[str, ClassEvidence]
    config: DetectionConfig = DETECTION_CVPR_2019

    task = "det"

    def metrics(self, weights: np.ndarray | None = None) -> dict[str, float]:
        """mAP and NDS of the scenes resampled with integer `weights` (times each scene is drawn;
        None: every scene once)."""
        config = self.config
        th_tp = config.dist_ths.index(config.dist_th_tp)
        label_aps: dict[str, dict[float, float]] = {}
        label_tp_errors: dict[str, dict[str, float]] = {}
        for name, ev in self.classes.items():
            if weights is None:
                take, npos = slice(None), len(ev.gt_scene)
            else:
                take = np.repeat(np.arange(len(ev.pred_scene)), weights[ev.pred_scene])
                npos = int(weights[ev.gt_scene].sum())
            is_tp, score, errors = ev.is_tp[:, take], ev.score[take], ev.errors[:, take]
            label_aps[name] = {}
            md_tp = None
            for t, th in enumerate(config.dist_ths):
                tp_at = is_tp[t]
                errs = {key: errors[k][tp_at] for k, key in enumerate(ERROR_KEYS)} if t == th_tp else None
                md = curves(tp_at, score, npos, errs)
                label_aps[name][th] = calc_ap(md, config.min_recall, config.min_precision)
                if t == th_tp:
                    md_tp = md
            label_tp_errors[name] = class_tp_errors(md_tp, name, config)
        result = DetectionResult(label_aps=label_aps, label_tp_errors=label_tp_errors, config=config, metric_data={})
        return {"mAP": result.mAP, "NDS": result.NDS}

    def arrays(self) -> dict[str, np.ndarray]:
        """Flat arrays for an `.npz` file (`from_arrays` reads them back)."""
        out: dict[str, np.ndarray] = {"scenes": np.asarray(self.scenes, dtype=str)}
        for name, ev in self.classes.items():
            for field in ("pred_scene", "score", "is_tp", "errors", "gt_scene"):
                out[f"{name}/{field}"] = getattr(ev, field)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], config: DetectionConfig = DETECTION_CVPR_2019) -> DetectionEvidence:
        classes = {
            name: ClassEvidence(*(np.asarray(arrays[f"{name}/{field}"])
                                  for field in ("pred_scene", "score", "is_tp", "errors", "gt_scene")))
            for name in config.class_names
        }
        return cls(tuple(str(s) for s in arrays["scenes"]), classes, config)


def detection_evidence(gt: DetectionBoxes, pred: DetectionBoxes,
                       config: DetectionConfig = DETECTION_CVPR_2019) -> DetectionEvidence:
    """The per-scene evidence of `pred` against `gt` (the same filtering and matching as
    `evaluate_detection`)."""
    pred, matches = match_classes(gt, pred, config)
    return evidence_of_matches(gt, pred, matches, config)


def evaluate_with_evidence(gt: DetectionBoxes, pred: DetectionBoxes,
                           config: DetectionConfig = DETECTION_CVPR_2019) -> tuple[DetectionResult, DetectionEvidence]:
    """`evaluate_detection` and `detection_evidence` from one matching (the costly part)."""
    pred, matches = match_classes(gt, pred, config)
    return summarize(gt, pred, matches, config), evidence_of_matches(gt, pred, matches, config)


def evidence_of_matches(gt: DetectionBoxes, pred: DetectionBoxes, matches: dict[str, ClassMatches],
                        config: DetectionConfig = DETECTION_CVPR_2019) -> DetectionEvidence:
    """The evidence of matches `match_classes` made (`pred` as it returned it, aligned on `gt`)."""
    th_tp = config.dist_ths.index(config.dist_th_tp)
    classes = {}
    for name, m in matches.items():
        is_tp = m.matched_gt >= 0
        errors = np.full((len(ERROR_KEYS), len(m.pred_rows)), np.nan)
        hit = is_tp[th_tp]
        by_key = tp_errors(gt, pred, m.matched_gt[th_tp][hit], m.pred_rows[hit], name)
        for k, key in enumerate(ERROR_KEYS):
            errors[k, hit] = by_key[key]
        classes[name] = ClassEvidence(pred.sample[m.pred_rows].astype(np.int64), pred.score[m.pred_rows].copy(),
                                      is_tp, errors, gt.sample[m.gt_rows].astype(np.int64))
    return DetectionEvidence(tuple(gt.sample_tokens), classes, config)
