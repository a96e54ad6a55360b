"""Benchmark: where the det anchor's orientation error comes from, class by class.

The devkit's mAOE is the mean yaw error of the true positives (2 m centre distance); a model that
finds a box's axis but not which end is its front errs by about pi on half of them, and its mean
error lands near pi/2 as if it guessed at random. This evaluates the stage-1 anchor of (preset, det,
seed) on the held-out scenes and splits every true positive's yaw error (period 2 pi; pi for the
barrier, as the devkit) into: within pi/4 of the truth, within pi/4 of the truth turned round
("flipped"), and the rest; beside the mean error and the mean axis error min(e, pi - e), which
ignores the front/back choice. The devkit averages over the TPs up to its recall cut-off, this over
all of them, so its mean differs slightly from the class's AOE.

    .venv/bin/python benchmarks/heading_errors.py [--preset small --seed 0 --work runs]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    from mjpbench.evaluation import evaluate_model
    from mjpbench.metrics.detection.algo import ERROR_KEYS
    from mjpbench.presets import get_preset
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec
    from mjpbench.train import checkpoints
    from mjpbench.train.trainer import TrainSpec, build_model, load_anchor

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("runs"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    preset = get_preset(args.preset)
    path = checkpoints.anchor_path(args.work / "anchors", preset, "det", args.seed)
    if not path.exists():
        print(f"error: no anchor at {path}: train it first (mjpbench train --stop-after 1)", file=sys.stderr)
        sys.exit(2)
    _, val_set = datasets(SweepSpec(name="heading", preset=args.preset, tasks=("det",), seeds=(args.seed,)),
                          args.seed, args.work / "cache")
    model = build_model(TrainSpec(preset, "det", 0.0, 1, args.seed, "topk"))
    load_anchor(model, path)
    report = evaluate_model(model, val_set, mode="off")
    orient = ERROR_KEYS.index("orient_err")
    print(f"anchor {path}; {len(val_set)} held-out scenes; yaw error of every true positive at 2 m")
    print(f"{'class':>22} {'TPs':>6} {'mean':>6} {'axis':>6} {'<pi/4':>7} {'flipped':>8} {'other':>6}   AOE (devkit)")
    for name, evidence in report.evidence.classes.items():
        errors = evidence.errors[orient]
        errors = errors[np.isfinite(errors)]
        devkit = report.metrics["per_class"][name]["AOE"]
        if name == "traffic_cone" or len(errors) == 0:  # cones carry no orientation
            print(f"{name:>22} {len(errors):>6}      -      -       -        -      -   {devkit}")
            continue
        close = float(np.mean(errors < math.pi / 4))
        flipped = float(np.mean(errors > 3 * math.pi / 4))
        axis = np.minimum(errors, math.pi - errors)
        print(f"{name:>22} {len(errors):>6} {errors.mean():>6.2f} {axis.mean():>6.2f} {100 * close:>6.1f}% "
              f"{100 * flipped:>7.1f}% {100 * (1 - close - flipped):>5.1f}%   {devkit:.3f}")


if __name__ == "__main__":
    main()
