"""Experiment: MJP stages 2-4 with standardised cell logits on the soft top-k path
(`TrainSpec.soft_scores`, method `mjp_std`), against the default, from the shared stage-1 anchor.

Prints the stage losses at the start and end of each stage, the final mAP / mIoU, the realized
drops and the share of object voxels kept, as JSON. Same data, seed and budgets as
`mjpbench train` (and the sweeps), so the default arm reproduces the sweep's row.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/standardized_scores.py --task det --ratio 0.5 \\
        --out runs/std-scores-det-r0.5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from mjpbench.presets import get_preset
from mjpbench.train.trainer import TrainSpec, train_mjp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="det")
    parser.add_argument("--ratio", type=float, default=0.5)
    parser.add_argument("--views", type=int, default=1)
    parser.add_argument("--preset", default="small")
    parser.add_argument("--default", action="store_true", help="run the default arm (raw logits) instead")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--anchors", type=Path, default=Path("runs/anchors"))
    parser.add_argument("--cache", type=Path, default=Path("runs/cache"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    from mjpbench.cli.train import open_datasets

    preset = get_preset(args.preset)
    spec = TrainSpec(preset=preset, task=args.task, ratio=args.ratio, views=args.views,
                     soft_scores="raw" if args.default else "standardized")
    train_set, val_set = open_datasets(preset, spec.seed, None, None, args.cache)
    result = train_mjp(spec, args.out, args.anchors, train_set, val_set)
    histories = {}
    for stage in (2, 3, 4):
        blob = torch.load(args.out / f"stage{stage}.pt", map_location="cpu", weights_only=False)
        h = blob["history"]
        histories[stage] = {"first": h[0], "last": h[-1]}
    final = result.final_eval or {}
    headline = "mAP" if args.task == "det" else "mIoU"
    print(json.dumps({"arm": "default" if args.default else "standardized", "task": args.task, "ratio": args.ratio,
                      "views": args.views, headline: final.get("metrics", {}).get(headline),
                      "drop": final.get("drop"), "anchor": (result.anchor_eval or {}).get(headline),
                      "seconds": round(result.seconds, 1), "histories": histories}, indent=1))


if __name__ == "__main__":
    main()
