"""Benchmark: the zero-cost keep rules on a trained anchor, before any finetuning.

Loads the stage-1 anchor of (preset, task, seed) from the anchors folder (trained by `mjpbench
train --stop-after 1` or a sweep), installs each input reference's keep rule at drop ratio r with
its `apply_knob` (exactly what the rule's run starts finetuning from), and evaluates it on the
held-out scenes: the task metric without finetuning, and the share of object voxels and object
tokens kept. Content-blind pruning keeps 1 - r of them; the oracle keeps all object voxels.

`--runs DIR ...` adds learned predictors: each MJP run folder's last stage checkpoint (for example
`mjpbench train --method mjp_heatmap --stop-after 2`, the predictor trained on the frozen anchor)
evaluated the same way at the run's own ratio, so a design's content-awareness is seen before
its costly stages 3-4. `--rules` picks the rules (`none` for runs only).

    .venv/bin/python benchmarks/keep_rules_zero_shot.py [--preset small --task det --seed 0 --ratio 0.5]
    .venv/bin/python benchmarks/keep_rules_zero_shot.py --rules none --runs runs/probe/*
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402

RULES = ("random", "random_cells", "geometric", "lidar_density", "feature_magnitude", "oracle")


def main() -> None:
    from mjpbench.methods import METHODS
    from mjpbench.methods.registry import RunContext
    from mjpbench.presets import get_preset
    from mjpbench.evaluation import evaluate_model
    from mjpbench.errors import InputError
    from mjpbench.pruning_view import load_checkpoint
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec
    from mjpbench.train import checkpoints
    from mjpbench.train.trainer import TrainSpec, build_model, load_anchor

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--task", default="det")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ratio", type=float, default=0.5)
    parser.add_argument("--work", type=Path, default=Path("runs"))
    parser.add_argument("--rules", default=",".join(RULES), help=f"comma-separated, from {', '.join(RULES)}; or none")
    parser.add_argument("--runs", type=Path, nargs="*", default=[],
                        help="MJP run folders (their last stage) or stage 2-4 checkpoint files")
    args = parser.parse_args()
    rules = () if args.rules == "none" else tuple(args.rules.split(","))
    unknown = sorted(set(rules) - set(RULES))
    if unknown:
        fail(f"--rules: unknown {', '.join(unknown)} (choose from {', '.join(RULES)}, or none)")
    # Every run is read before anything is evaluated, so a bad path fails before the table starts.
    learned = {}
    for run in args.runs:
        try:
            learned[str(run)] = load_checkpoint(run)
        except InputError as err:
            fail(str(err))
    torch.set_num_threads(1)
    preset = get_preset(args.preset)
    spec = SweepSpec(name="zero-shot", preset=args.preset, tasks=(args.task,), seeds=(args.seed,))
    train_set, val_set = datasets(spec, args.seed, args.work / "cache")
    path = checkpoints.anchor_path(args.work / "anchors", preset, args.task, args.seed)
    if not path.exists():
        fail(f"no anchor at {path}: train it first (mjpbench train --stop-after 1)")
    anchor = build_model(TrainSpec(preset, args.task, 0.0, 1, args.seed, "topk"))
    load_anchor(anchor, path)
    metric = "mAP" if args.task == "det" else "mIoU"
    print(f"anchor {path}; {len(val_set)} held-out scenes; r = {args.ratio}; no finetuning")
    print(f"{'rule':>18} {metric:>6} {'obj. voxels kept':>17} {'obj. tokens kept':>17} {'seconds':>8}")
    for name in ("anchor", *rules, *learned):
        t0 = time.perf_counter()
        if name in learned:
            model, run_spec = learned[name]
            report = evaluate_model(model, val_set, ratio=float(run_spec["ratio"]), mode="hard")
            name = Path(name).name if Path(name).is_dir() else f"{Path(name).parent.name}/{Path(name).name}"
        elif name == "anchor":
            model = copy.deepcopy(anchor)
            report = evaluate_model(model, val_set, mode="off")
        else:
            model = copy.deepcopy(anchor)
            ctx = RunContext(preset=preset, task=args.task, ratio=args.ratio, views=1, seed=args.seed, selection="topk",
                             run_dir=args.work / "zero-shot", anchors=args.work / "anchors", train_data=train_set,
                             val_data=val_set)
            pruned = METHODS[name].apply_knob(model, args.ratio, ctx)
            report = evaluate_model(pruned.model, val_set, ratio=pruned.ratio, mode=pruned.mode, selection=pruned.selection)
        print(f"{name:>18} {100 * report.headline:>6.1f} {100 * report.drop['object_voxels_kept']:>16.1f}% "
              f"{100 * report.drop['object_tokens_kept']:>16.1f}% {time.perf_counter() - t0:>8.0f}", flush=True)


if __name__ == "__main__":
    main()
