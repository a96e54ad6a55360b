"""Benchmark: which modality's pruning costs a finished MJP run its accuracy, and how much of the
cost its finetuning recovered.

One MJP run (`--masks`, its `final_model.pt`, or a stage 2-4 checkpoint: `mask_source`) chooses
the keep masks of every held-out scene at its own ratio. Those masks are then applied, one
modality at a time, to each model of `--weights` (final models of other runs, for example the
same-budget control `anchor_ft`, and with `--anchor` the stage-1 anchor of the run's seed) and to
the mask run itself:

* both: the run's voxel and token masks (for the mask run itself, exactly its evaluated forward);
* lidar only: its voxel mask, every camera token kept;
* camera only: its token mask, every voxel kept;
* none: nothing pruned (mode "off").

So "control + the run's masks" against "the run" separates what pruning costs a model never
trained under it from what the run's stages 3-4 won back, and "lidar only" / "camera only" say
which modality the loss comes from. Evaluated on the run's held-out scenes (synthetic, the
sweep's scene cache under `--work`).

    .venv/bin/python benchmarks/pruned_modality.py --masks runs/runs/<mjp run>/final_model.pt \
        --weights runs/runs/<control run>/final_model.pt --anchor [--work runs]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402
from mask_source import load_masks  # noqa: E402

VARIANTS = ("both", "lidar only", "camera only", "none")


class BorrowedMasks:
    """A keep policy that asks another model's predictor for the masks and keeps what it drops of
    one modality: the masks of `source` (an MJP model in eval mode) at the evaluated ratio."""

    def __init__(self, source, keep_voxels: bool, keep_tokens: bool) -> None:
        self.source = source
        self.keep_voxels = keep_voxels
        self.keep_tokens = keep_tokens

    def __call__(self, batch, voxels, ratio):
        from mjpbench.model.mjp_model import KeepMasks

        # The source may be the evaluated model itself: its predictor, not this policy, chooses.
        own_policy, self.source.keep_policy = self.source.keep_policy, None
        try:
            chosen = self.source.select_inputs(batch, ratio, mode="hard").keep
        finally:
            self.source.keep_policy = own_policy
        if chosen is None:
            raise ValueError("the mask run's predictor chose no masks")
        if len(chosen.voxels) != len(voxels):
            raise ValueError("the two models voxelize the batch differently")
        return KeepMasks(voxels=None if self.keep_voxels else chosen.voxels,
                         tokens=None if self.keep_tokens else chosen.tokens)


def main() -> None:
    from mjpbench.errors import InputError
    from mjpbench.evaluation import evaluate_model
    from mjpbench.final_model import load_final_model

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--masks", type=Path, required=True, help="the MJP run's final_model.pt, or a stage 2-4 checkpoint")
    parser.add_argument("--weights", type=Path, nargs="*", default=[], help="other runs' final_model.pt files")
    parser.add_argument("--anchor", action="store_true", help="also the stage-1 anchor of the mask run's seed")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, from {', '.join(VARIANTS)}")
    parser.add_argument("--work", type=Path, default=Path("runs"))
    parser.add_argument("--scenes", type=int, default=0, help="the first N held-out scenes only (0: all)")
    parser.add_argument("--classes", default="", help="det: comma-separated classes whose AP gets a column each")
    args = parser.parse_args()
    variants = tuple(v.strip() for v in args.variants.split(","))
    classes = tuple(c.strip() for c in args.classes.split(",") if c.strip())
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        fail(f"--variants: unknown {', '.join(unknown)} (choose from {', '.join(VARIANTS)})")
    source = load_masks(args.masks)
    try:
        others = [(path.parent.name, load_final_model(path)) for path in args.weights]
    except InputError as err:
        fail(str(err))
    for name, other in others:
        if (other.preset, other.task, other.seed) != (source.preset, source.task, source.seed):
            fail(f"{name}: preset/task/seed {other.preset}/{other.task}/{other.seed} differ from the mask run's")
    torch.set_num_threads(1)
    models = [(source.name, source.model), *((name, other.model) for name, other in others)]
    if args.anchor:
        from anchor_setup import open_anchor

        anchor, anchor_path, _, val_set = open_anchor(source.preset, source.task, source.seed, args.work, "pruned-modality")
        models.append((f"anchor {anchor_path.parent.name}", anchor))
    else:
        from mjpbench.sweep.runner import datasets
        from mjpbench.sweep.spec import SweepSpec

        spec = SweepSpec(name="pruned-modality", preset=source.preset, tasks=(source.task,), seeds=(source.seed,))
        _, val_set = datasets(spec, source.seed, args.work / "cache")
    if args.scenes > 0:
        val_set = [val_set[i] for i in range(min(args.scenes, len(val_set)))]
    metric = "mAP" if source.task == "det" else "mIoU"
    if classes:
        from mjpbench.data.classes import DETECTION_CLASSES

        wrong = sorted(set(classes) - set(DETECTION_CLASSES)) if source.task == "det" else list(classes)
        if wrong:
            fail(f"--classes: {', '.join(wrong)} is not a detection class of a det run "
                 f"(choose from {', '.join(DETECTION_CLASSES)})")
    print(f"masks of {source.name} at r = {source.ratio}; {len(val_set)} held-out scenes; one thread")
    print(f"{'weights':<48} {'pruned':<12} {metric:>6} {'NDS':>6} {'obj. vox.':>9} {'obj. tok.':>9} {'seconds':>8}"
          + "".join(f" {c[:12]:>12}" for c in classes))
    for name, model in models:
        for variant in variants:
            t0 = time.perf_counter()
            model.keep_policy = None
            if variant == "none":
                report = evaluate_model(model, val_set, mode="off")
            else:
                if not (name == source.name and variant == "both"):
                    model.keep_policy = BorrowedMasks(source.model, keep_voxels=variant == "camera only",
                                                      keep_tokens=variant == "lidar only")
                report = evaluate_model(model, val_set, ratio=source.ratio, mode="hard", selection=source.selection)
            model.keep_policy = None
            nds = float(report.metrics.get("NDS", float("nan")))
            print(f"{name[:48]:<48} {variant:<12} {100 * report.headline:>6.1f} {100 * nds:>6.1f} "
                  f"{100 * report.drop['object_voxels_kept']:>8.1f}% {100 * report.drop['object_tokens_kept']:>8.1f}% "
                  f"{time.perf_counter() - t0:>8.0f}"
                  + "".join(f" {100 * float(report.metrics['per_class'][c]['AP']):>12.1f}" for c in classes), flush=True)


if __name__ == "__main__":
    main()
