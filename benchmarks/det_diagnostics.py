"""Benchmark: where the det anchor's errors come from, class by class: orientation, velocity, classes confused.

Orientation. The devkit's mAOE is the mean yaw error of the true positives (2 m centre distance); a model that
finds a box's axis but not which end is its front errs by about pi on half of them, and its mean
error lands near pi/2 as if it guessed at random. This evaluates the stage-1 anchor of (preset, det,
seed) on the held-out scenes and splits every true positive's yaw error (period 2 pi; pi for the
barrier, as the devkit) into: within pi/4 of the truth, within pi/4 of the truth turned round
("flipped"), and the rest; beside the mean error and the mean axis error min(e, pi - e), which
ignores the front/back choice. The devkit averages over the TPs up to its recall cut-off, this over
all of them, so its mean differs slightly from the class's AOE.

Velocity. The same true positives' velocity errors (m/s), mean, median and the share under 0.5 m/s,
beside the devkit's AVE and AAE (attributes follow the predicted speed): with one LiDAR sweep
velocity is unobservable; with earlier sweeps it should not be.

Confusion. For every ground-truth box, the class of the highest-scoring prediction (score at least
`--min-score`) whose centre lies within 2 m of it, whatever its class, or none: a class at AP 0 is
either never found there or found under another name.

    .venv/bin/python benchmarks/det_diagnostics.py [--preset small --seed 0 --work runs --min-score 0.1]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    from mjpbench.data.classes import DETECTION_CLASSES
    from mjpbench.evaluation import evaluate_model
    from mjpbench.metrics.detection.algo import ERROR_KEYS
    from anchor_setup import open_anchor

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("runs"))
    parser.add_argument("--min-score", type=float, default=0.1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, path, _, val_set = open_anchor(args.preset, "det", args.seed, args.work, "diagnostics")
    report = evaluate_model(model, val_set, mode="off")
    orient = ERROR_KEYS.index("orient_err")
    print(f"anchor {path}; {len(val_set)} held-out scenes; yaw error of every true positive at 2 m")
    print(f"{'class':>22} {'TPs':>6} {'mean':>6} {'axis':>6} {'<pi/4':>7} {'flipped':>8} {'other':>6}   AOE (devkit)")
    for name, evidence in report.evidence.classes.items():
        errors = finite_errors(evidence, orient)
        devkit = report.metrics["per_class"][name]["AOE"]
        if name == "traffic_cone" or len(errors) == 0:  # cones carry no orientation
            print(f"{name:>22} {len(errors):>6}      -      -       -        -      -   {devkit}")
            continue
        close = float(np.mean(errors < math.pi / 4))
        flipped = float(np.mean(errors > 3 * math.pi / 4))
        axis = np.minimum(errors, math.pi - errors)
        print(f"{name:>22} {len(errors):>6} {errors.mean():>6.2f} {axis.mean():>6.2f} {100 * close:>6.1f}% "
              f"{100 * flipped:>7.1f}% {100 * (1 - close - flipped):>5.1f}%   {devkit:.3f}")

    velocity = ERROR_KEYS.index("vel_err")
    print("\nvelocity error (m/s) of every true positive at 2 m (classes with velocity)")
    print(f"{'class':>22} {'TPs':>6} {'mean':>6} {'median':>7} {'<0.5':>7}   AVE, AAE (devkit)")
    for name, evidence in report.evidence.classes.items():
        errors = finite_errors(evidence, velocity)
        per_class = report.metrics["per_class"][name]
        if len(errors) == 0:
            continue
        print(f"{name:>22} {len(errors):>6} {errors.mean():>6.2f} {np.median(errors):>7.2f} "
              f"{100 * np.mean(errors < 0.5):>6.1f}%   {per_class['AVE']:.3f}, {per_class['AAE']:.3f}")

    assert report.boxes is not None
    gt, pred = report.boxes
    names = list(DETECTION_CLASSES) + ["none"]
    found = nearest_prediction_class(gt, pred, args.min_score)
    print(f"\nclass of the best prediction (score >= {args.min_score}) within 2 m of each ground-truth box")
    print(f"{'ground truth':>22} {'boxes':>6}   found as (share of the boxes)")
    for label, name in enumerate(DETECTION_CLASSES):
        got = found[gt.label == label]
        if len(got) == 0:
            continue
        counts = np.bincount(got, minlength=len(names))
        top = [f"{names[k]} {100 * counts[k] / len(got):.0f}%" for k in np.argsort(-counts)[:3] if counts[k]]
        print(f"{name:>22} {len(got):>6}   {', '.join(top)}")


def finite_errors(evidence, key: int) -> np.ndarray:
    """One TP error (index into ERROR_KEYS) of a class's true positives, undefined ones dropped."""
    errors = evidence.errors[key]
    return errors[np.isfinite(errors)]


def nearest_prediction_class(gt, pred, min_score: float, radius: float = 2.0) -> np.ndarray:
    """Per ground-truth box: the label of the highest-scoring prediction of the same sample within
    `radius` metres (centre distance in the ground plane) with score >= `min_score`, or
    len(DETECTION_CLASSES) ("none")."""
    from mjpbench.data.classes import DETECTION_CLASSES

    out = np.full(len(gt.label), len(DETECTION_CLASSES), np.int64)
    pred_index = {token: i for i, token in enumerate(pred.sample_tokens)}
    confident = pred.score >= min_score
    for g in range(len(gt.label)):
        rows = np.nonzero(confident & (pred.sample == pred_index.get(gt.sample_tokens[gt.sample[g]], -1)))[0]
        if len(rows) == 0:
            continue
        near = rows[np.linalg.norm(pred.translation[rows, :2] - gt.translation[g, :2], axis=1) < radius]
        if len(near):
            out[g] = pred.label[near[np.argmax(pred.score[near])]]
    return out


if __name__ == "__main__":
    main()
