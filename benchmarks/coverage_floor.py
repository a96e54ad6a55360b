"""Benchmark: a learned cell mask with a coverage floor or sampled, from whole cells to uniform thinning.

Loads an MJP run's stage checkpoint (for example its stage 2: the predictor trained on the frozen
anchor) and evaluates it at the run's ratio r, with no finetuning, for each coverage floor f
(`MJPDesign.coverage_floor`, the design option the model runs): a share f of every modality's kept
units (voxels, camera tokens), drawn uniformly at random, is kept first, and the rest of the 1 - r
budget goes to the highest-scoring units as before. f = 0 is the run's own cell mask (whole cells
kept or dropped); as f nears 1 the mask nears random thinning; in between, every region keeps at
least a share f (1 - r) of its units. With `--temperatures`, each f is also evaluated under
Gumbel-top-k at each temperature T (`MJPDesign.sampling_temperature`: a cell keeps a share of its
units that grows with its standardised logit / T). The draws are the design's (fixed per sample,
`mjpbench.model.unit_draw`), so every setting and every pass sees the same noise.

    .venv/bin/python benchmarks/coverage_floor.py runs/runs/seg-small-mjp_ada3d_long-r0.50-v1-s0-70e43de9/stage2.pt
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402


def main() -> None:
    from mjpbench.errors import InputError
    from mjpbench.evaluation import evaluate_model
    from mjpbench.pruning_view import load_checkpoint
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path, help="an MJP run's stage 2-4 checkpoint, or its run folder")
    parser.add_argument("--floors", default="0,0.5,0.8", help="comma-separated floors f in [0, 1): shares of the kept units")
    parser.add_argument("--temperatures", default="0", help="comma-separated Gumbel-top-k temperatures T >= 0 (0: top-k)")
    parser.add_argument("--work", type=Path, default=Path("runs"), help="holds the scene cache (cache/)")
    args = parser.parse_args()
    try:
        model, spec = load_checkpoint(args.checkpoint)
        floors = [float(x) for x in args.floors.split(",")]
        temperatures = [float(x) for x in args.temperatures.split(",")]
    except (InputError, ValueError) as err:
        fail(f"{args.checkpoint if isinstance(err, InputError) else '--floors/--temperatures'}: {err}")
    ratio = float(spec["ratio"])
    if any(not 0.0 <= f < 1.0 for f in floors):
        fail(f"--floors: each must be a share of the kept units in [0, 1), got {args.floors}")
    if any(not t >= 0.0 for t in temperatures):
        fail(f"--temperatures: each must be >= 0, got {args.temperatures}")
    torch.set_num_threads(1)
    seed = int(spec.get("seed", 0))
    _, val_set = datasets(SweepSpec(name="coverage-floor", preset=model.preset.name, tasks=(model.task,), seeds=(seed,)),
                          seed, args.work / "cache")
    design = model.design
    metric = "mAP" if model.task == "det" else "mIoU"
    print(f"{args.checkpoint}; {len(val_set)} held-out scenes; r = {ratio}; no finetuning")
    print(f"{'floor':>6} {'T':>5} {metric:>6} {'obj. voxels kept':>17} {'obj. tokens kept':>17} {'seconds':>8}")
    for floor, temperature in ((f, t) for f in floors for t in temperatures):
        t0 = time.perf_counter()
        model.design = replace(design, coverage_floor=floor, sampling_temperature=temperature)
        report = evaluate_model(model, val_set, ratio=ratio, mode="hard")
        print(f"{floor:>6.2f} {temperature:>5.2f} {100 * report.headline:>6.1f} {100 * report.drop['object_voxels_kept']:>16.1f}% "
              f"{100 * report.drop['object_tokens_kept']:>16.1f}% {time.perf_counter() - t0:>8.0f}", flush=True)


if __name__ == "__main__":
    main()
