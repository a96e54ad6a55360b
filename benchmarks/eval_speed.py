"""Speed of `evaluate_detection` against the nuScenes devkit on nuScenes-val-sized input.

Synthetic, seeded boxes: 6,019 samples with about 40 ground-truth boxes and 300 predictions each
(noisy detections of the ground truth plus false positives, nuScenes-like class frequencies).
Both evaluations get the same boxes; the devkit part times `accumulate`, `calc_ap`, `calc_tp`
and `DetectionMetrics` as `DetectionEval.evaluate` runs them (after `filter_eval_boxes`, which is
not timed); ours times `evaluate_detection`, filtering included. Building the devkit's box
objects is not timed either.

The devkit needs numpy < 2, so run this with the devkit's environment; mjpbench's metrics are
imported from `src/` and need only numpy:

    /tmp/devkit-venv/bin/python benchmarks/eval_speed.py            # full size, both
    /tmp/devkit-venv/bin/python benchmarks/eval_speed.py --samples 600
    .venv/bin/python benchmarks/eval_speed.py                       # ours only (no devkit)

Prints both times, their ratio (measured in the same run) and the largest absolute difference
between the two sets of metrics.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from mjpbench.data.classes import ATTRIBUTES, CLASS_ATTRIBUTES, DETECTION_CLASSES  # noqa: E402
from mjpbench.metrics import DetectionBoxes, evaluate_detection  # noqa: E402
from mjpbench.metrics.detection.utils import yaw_to_quaternion  # noqa: E402

# Approximate share of each class among nuScenes val annotations.
CLASS_FREQ = {
    "car": 0.43, "pedestrian": 0.19, "barrier": 0.13, "traffic_cone": 0.08, "truck": 0.08,
    "trailer": 0.02, "bus": 0.015, "construction_vehicle": 0.015, "motorcycle": 0.01, "bicycle": 0.01,
}
SIZES = {
    "car": (1.95, 4.6, 1.7), "truck": (2.5, 6.9, 2.8), "bus": (2.9, 11.0, 3.5), "trailer": (2.9, 12.3, 3.9),
    "construction_vehicle": (2.7, 6.4, 3.2), "pedestrian": (0.67, 0.73, 1.77), "motorcycle": (0.77, 2.1, 1.47),
    "bicycle": (0.6, 1.7, 1.3), "traffic_cone": (0.41, 0.41, 1.07), "barrier": (2.5, 0.5, 0.98),
}


def _attributes(rng: np.random.Generator, labels: np.ndarray) -> np.ndarray:
    out = np.full(len(labels), -1, np.int64)
    for i, name in enumerate(DETECTION_CLASSES):
        allowed = [ATTRIBUTES.index(a) for a in CLASS_ATTRIBUTES[name]]
        rows = np.nonzero(labels == i)[0]
        if allowed and len(rows):
            out[rows] = rng.choice(allowed, size=len(rows))
    return out


def make_boxes(n_samples: int, n_gt: int, n_pred: int, seed: int) -> tuple[DetectionBoxes, DetectionBoxes]:
    """Seeded ground truth and predictions; every sample gets exactly n_gt and n_pred boxes."""
    rng = np.random.default_rng(seed)
    tokens = [f"sample-{i:05d}" for i in range(n_samples)]
    p = np.array([CLASS_FREQ[c] for c in DETECTION_CLASSES])
    p = p / p.sum()
    sizes = np.array([SIZES[c] for c in DETECTION_CLASSES])

    n = n_samples * n_gt
    g_label = rng.choice(len(DETECTION_CLASSES), size=n, p=p)
    g_xyz = np.c_[rng.uniform(-55, 55, (n, 2)), rng.normal(0, 1, n)]
    g_size = sizes[g_label] * np.exp(rng.normal(0, 0.1, (n, 3)))
    g_yaw = rng.uniform(-np.pi, np.pi, n)
    g_vel = rng.normal(0, 3, (n, 2))
    g_vel[rng.random(n) < 0.05] = np.nan
    g_attr = _attributes(rng, g_label)
    g_attr[rng.random(n) < 0.02] = -1
    g_pts = rng.integers(0, 80, n)
    gt = DetectionBoxes.from_arrays(
        tokens, np.repeat(np.arange(n_samples), n_gt), g_xyz, g_size, g_yaw, g_label,
        velocity=g_vel, attribute=g_attr, num_pts=g_pts)

    # Detections: ~70 % of GT seen with errors of several sizes; the rest of each sample's
    # n_pred boxes are false positives with lower scores.
    seen = rng.random((n_samples, n_gt)) < 0.7
    n_tp_per = np.minimum(seen.sum(axis=1), n_pred)
    rows = []
    for s in range(n_samples):
        idx = s * n_gt + np.nonzero(seen[s])[0][: n_tp_per[s]]
        rows.append(idx)
    src = np.concatenate(rows)
    m = len(src)
    sigma = rng.choice([0.1, 0.4, 1.0, 2.5], size=m)
    det_xyz = g_xyz[src] + np.c_[rng.normal(0, 1, (m, 2)) * sigma[:, None], rng.normal(0, 0.2, m)]
    det_label = np.where(rng.random(m) < 0.9, g_label[src], rng.choice(len(DETECTION_CLASSES), size=m, p=p))
    det_score = np.clip(1 / (1 + sigma) + rng.normal(0, 0.15, m), 0.01, 1.0)
    det_sample = src // n_gt
    n_fp_per = n_pred - n_tp_per
    f = int(n_fp_per.sum())
    fp_sample = np.repeat(np.arange(n_samples), n_fp_per)
    fp_label = rng.choice(len(DETECTION_CLASSES), size=f, p=p)
    fp_xyz = np.c_[rng.uniform(-55, 55, (f, 2)), rng.normal(0, 1, f)]
    fp_score = rng.uniform(0.0, 0.4, f)

    sample = np.r_[det_sample, fp_sample]
    order = np.argsort(sample, kind="stable")
    label = np.r_[det_label, fp_label][order]
    k = len(order)
    pred = DetectionBoxes.from_arrays(
        tokens, sample[order], np.r_[det_xyz, fp_xyz][order],
        sizes[label] * np.exp(rng.normal(0, 0.1, (k, 3))),
        np.r_[g_yaw[src] + rng.normal(0, 0.3, m), rng.uniform(-np.pi, np.pi, f)][order], label,
        velocity=np.r_[np.nan_to_num(g_vel[src]) + rng.normal(0, 1, (m, 2)), rng.normal(0, 2, (f, 2))][order],
        score=np.round(np.r_[det_score, fp_score][order], 3),  # rounded: many equal scores
        attribute=_attributes(rng, label))
    return gt, pred


def to_devkit(boxes: DetectionBoxes, is_gt: bool):
    """The same boxes as devkit `EvalBoxes` (translations in the ego frame, as ours)."""
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.detection.data_classes import DetectionBox

    eb = EvalBoxes()
    quats = yaw_to_quaternion(boxes.yaw)
    per_sample: dict[str, list] = {t: [] for t in boxes.sample_tokens}
    tr, sz, vel, ego = boxes.translation.tolist(), boxes.size.tolist(), boxes.velocity.tolist(), boxes.ego_translation.tolist()
    q, sc, lab, att, pts = quats.tolist(), boxes.score.tolist(), boxes.label.tolist(), boxes.attribute.tolist(), boxes.num_pts.tolist()
    for i, s in enumerate(boxes.sample.tolist()):
        token = boxes.sample_tokens[s]
        per_sample[token].append(DetectionBox(
            sample_token=token, translation=tuple(tr[i]), size=tuple(sz[i]), rotation=tuple(q[i]),
            velocity=tuple(vel[i]), ego_translation=tuple(ego[i]), num_pts=int(pts[i]),
            detection_name=DETECTION_CLASSES[lab[i]], detection_score=-1.0 if is_gt else float(sc[i]),
            attribute_name="" if att[i] < 0 else ATTRIBUTES[att[i]]))
    for token, bs in per_sample.items():
        eb.add_boxes(token, bs)
    return eb


class _NoDatabase:
    def get(self, table: str, token: str) -> dict:
        return {"anns": []}


def devkit_evaluate(gt_eb, pred_eb):
    """DetectionEval.evaluate's steps on already-filtered boxes; returns (metrics, seconds)."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = config_factory("detection_cvpr_2019"), gt_eb, pred_eb, False
    t0 = time.perf_counter()
    metrics, _ = ev.evaluate()
    return metrics, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description="evaluate_detection vs the nuScenes devkit")
    parser.add_argument("--samples", type=int, default=6019)
    parser.add_argument("--gt", type=int, default=40, help="GT boxes per sample")
    parser.add_argument("--pred", type=int, default=300, help="predictions per sample")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of ours (median reported)")
    args = parser.parse_args()

    gt, pred = make_boxes(args.samples, args.gt, args.pred, args.seed)
    print(f"input: {args.samples} samples, {len(gt)} GT, {len(pred)} predictions (numpy {np.__version__})")
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ours = evaluate_detection(gt, pred)
        times.append(time.perf_counter() - t0)
    t_ours = float(np.median(times))
    print(f"mjpbench evaluate_detection: {t_ours:.2f} s (median of {args.repeats}), mAP {ours.mAP:.4f}, NDS {ours.NDS:.4f}")

    try:
        from nuscenes.eval.common.loaders import filter_eval_boxes
    except ImportError:
        print("nuscenes-devkit not importable here: devkit timing skipped")
        return
    t0 = time.perf_counter()
    from nuscenes.eval.common.config import config_factory

    cfg = config_factory("detection_cvpr_2019")
    gt_eb = filter_eval_boxes(_NoDatabase(), to_devkit(gt, True), cfg.class_range)
    pred_eb = filter_eval_boxes(_NoDatabase(), to_devkit(pred, False), cfg.class_range)
    print(f"(devkit boxes built and filtered in {time.perf_counter() - t0:.1f} s, not timed)")
    theirs, t_dev = devkit_evaluate(gt_eb, pred_eb)
    print(f"nuscenes-devkit accumulate/calc_ap/calc_tp: {t_dev:.2f} s, mAP {theirs.mean_ap:.4f}, NDS {theirs.nd_score:.4f}")
    print(f"speed-up: {t_dev / t_ours:.1f}x")

    diffs = [abs(ours.mAP - theirs.mean_ap), abs(ours.NDS - theirs.nd_score)]
    for name in cfg.class_names:
        for th in cfg.dist_ths:
            diffs.append(abs(ours.label_aps[name][th] - theirs.get_label_ap(name, th)))
        for metric, value in ours.label_tp_errors[name].items():
            other = theirs.get_label_tp(name, metric)
            if math.isnan(value) != math.isnan(other):
                diffs.append(math.inf)
            elif not math.isnan(value):
                diffs.append(abs(value - other))
    print(f"max abs difference of the metrics: {max(diffs):.3g}")


if __name__ == "__main__":
    main()
