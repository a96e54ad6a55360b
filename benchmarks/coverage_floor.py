"""Benchmark: a learned cell mask with a coverage floor, from whole cells to uniform thinning.

Loads an MJP run's stage checkpoint (for example its stage 2: the predictor trained on the frozen
anchor) and evaluates it at the run's ratio r, with no finetuning, for each floor phi: a share phi
of every modality's units (voxels, camera tokens), drawn uniformly at random, is kept first, and
the rest of the 1 - r budget goes to the highest-scoring units as before. phi = 0 is the run's own
cell mask (whole cells kept or dropped); phi = 1 - r keeps units uniformly at random (random
thinning); in between, every region keeps at least a share phi of its points. The draw is fixed
(one generator seed per modality, units in their order within the sample), so every phi and every
pass sees the same units. An exploration, not a registered design.

    .venv/bin/python benchmarks/coverage_floor.py runs/runs/seg-small-mjp_ada3d_long-r0.50-v1-s0-70e43de9/stage2.pt
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402


def with_floor(select, floor_share: float):
    """`MJPModel._select` that keeps a uniform draw of `floor_share` of the units before ranking."""

    def select_with_floor(scores, ratio, mode, selection, groups):
        draw = torch.rand(scores.numel(), generator=torch.Generator().manual_seed(scores.dim()), dtype=torch.float64)
        floor = (draw < floor_share).reshape(scores.shape).to(scores.device)
        lift = (scores.max() - scores.min()).detach() + 1.0  # every floor unit outranks every other
        return select(torch.where(floor, scores + lift, scores), ratio, mode, selection, groups)

    return select_with_floor


def main() -> None:
    from mjpbench.errors import InputError
    from mjpbench.evaluation import evaluate_model
    from mjpbench.pruning_view import load_checkpoint
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path, help="an MJP run's stage 2-4 checkpoint, or its run folder")
    parser.add_argument("--floors", default="0,0.25,0.5", help="comma-separated floor shares phi in [0, 1 - r]")
    parser.add_argument("--work", type=Path, default=Path("runs"), help="holds the scene cache (cache/)")
    args = parser.parse_args()
    try:
        model, spec = load_checkpoint(args.checkpoint)
        floors = [float(x) for x in args.floors.split(",")]
    except (InputError, ValueError) as err:
        fail(f"{args.checkpoint if isinstance(err, InputError) else '--floors'}: {err}")
    ratio = float(spec["ratio"])
    if any(not 0.0 <= phi <= 1.0 - ratio for phi in floors):
        fail(f"--floors: each must be in [0, {1.0 - ratio:g}] (1 - the run's ratio), got {args.floors}")
    torch.set_num_threads(1)
    seed = int(spec.get("seed", 0))
    _, val_set = datasets(SweepSpec(name="coverage-floor", preset=model.preset.name, tasks=(model.task,), seeds=(seed,)),
                          seed, args.work / "cache")
    own = model._select
    metric = "mAP" if model.task == "det" else "mIoU"
    print(f"{args.checkpoint}; {len(val_set)} held-out scenes; r = {ratio}; no finetuning")
    print(f"{'floor':>6} {metric:>6} {'obj. voxels kept':>17} {'obj. tokens kept':>17} {'seconds':>8}")
    for phi in floors:
        t0 = time.perf_counter()
        model._select = with_floor(own, phi)
        report = evaluate_model(model, val_set, ratio=ratio, mode="hard")
        print(f"{phi:>6.2f} {100 * report.headline:>6.1f} {100 * report.drop['object_voxels_kept']:>16.1f}% "
              f"{100 * report.drop['object_tokens_kept']:>16.1f}% {time.perf_counter() - t0:>8.0f}", flush=True)


if __name__ == "__main__":
    main()
