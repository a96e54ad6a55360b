"""Benchmark: how a finished MJP run scores its camera tokens, along the ray or at the road.

Loads each run's final model (`<work>/runs/<run_id>/final_model.pt`, saved by the sweep) and
evaluates it on its held-out scenes at its own ratio, with no finetuning: with the token scoring it
trained with, with the other `MJPDesign.token_cells` (the max over the frustum's cells, "ray", or
the cell where the centre ray meets the road, "ground"), and with the voxels the run keeps and no
camera token, or every one, which shows how much the pruned model still reads its camera at all
(`--anchors`: the same for the stage-1 anchor the run finetuned from, every voxel kept). It prints
the task metric, the share of object tokens kept (seg: tokens that show a map element), and the
share of all tokens that are object tokens, which bounds what any rule keeping 1 - r of the tokens
can keep: min(1, (1 - r) / share).

    .venv/bin/python benchmarks/token_cells.py runs/runs/seg-small-mjp_ada3d_long-r0.50-v1-s0-70e43de9 --anchors
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402


def main() -> None:
    from mjpbench.errors import InputError
    from mjpbench.evaluation import evaluate_model
    from mjpbench.final_model import FILE_NAME, load_final_model
    from mjpbench.model.design import TOKEN_CELLS
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec
    from mjpbench.train import checkpoints
    from mjpbench.train.trainer import TrainSpec, build_model, load_anchor

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished run folders (holding final_model.pt)")
    parser.add_argument("--work", type=Path, default=Path("runs"), help="holds the scene cache (cache/)")
    parser.add_argument("--limit", type=int, default=0, help="evaluate only the first N held-out scenes (0: all)")
    parser.add_argument("--anchors", action="store_true",
                        help="also each run's stage-1 anchor, unpruned and with no camera token")
    args = parser.parse_args()
    finals = []
    for run in args.runs:
        try:
            finals.append(load_final_model(run / FILE_NAME))
        except (InputError, FileNotFoundError) as err:
            fail(f"{run}: {err}")
    torch.set_num_threads(1)
    print(f"{'run':>48} {'tokens':>7} {'metric':>7} {'obj. tokens kept':>17} {'obj. token share':>17} {'seconds':>8}")
    print("(* the scoring the run trained with)")
    for final in finals:
        spec = SweepSpec(name="token-cells", preset=final.preset, tasks=(final.task,), seeds=(final.seed,))
        _, val_set = datasets(spec, final.seed, args.work / "cache")
        if args.limit:
            val_set = [val_set[i] for i in range(min(args.limit, len(val_set)))]
        trained = final.model.design.token_cells
        for tokens in (trained, *(t for t in TOKEN_CELLS if t != trained), "none", "every"):
            t0 = time.perf_counter()
            model = final.model
            if tokens in TOKEN_CELLS:
                model.design = dataclasses.replace(model.design, token_cells=tokens)
            else:
                model.design = dataclasses.replace(model.design, token_cells=trained)
                model = _TokensOverridden(final.model, keep_every=tokens == "every")
            report = evaluate_model(model, val_set, ratio=final.ratio, mode=final.mode, selection=final.selection)
            label = f"{tokens}{'*' if tokens == trained else ''}"
            share = f"{100 * _object_token_share(final.model, val_set):>16.1f}%" if tokens == trained else ""
            print(f"{final.run_id:>48} {label:>7} {100 * report.headline:>7.1f} "
                  f"{100 * report.drop['object_tokens_kept']:>16.1f}% {share:>17} {time.perf_counter() - t0:>8.0f}",
                  flush=True)
        final.model.design = dataclasses.replace(final.model.design, token_cells=trained)
        if args.anchors:
            path = checkpoints.anchor_path(args.work / "anchors", final.model.preset, final.task, final.seed)
            if not path.exists():
                fail(f"no anchor at {path}")
            anchor = build_model(TrainSpec(final.model.preset, final.task, 0.0, 1, final.seed, "topk"))
            load_anchor(anchor, path)
            for tokens in ("none", "every"):
                t0 = time.perf_counter()
                if tokens == "every":
                    report = evaluate_model(anchor, val_set, mode="off")
                else:  # r = 0 keeps every voxel; the override drops every token
                    report = evaluate_model(_TokensOverridden(anchor, keep_every=False), val_set, ratio=0.0, mode="hard")
                print(f"{'anchor ' + path.parent.name:>48} {tokens:>7} {100 * report.headline:>7.1f} "
                      f"{100 * report.drop['object_tokens_kept']:>16.1f}% {'':>17} {time.perf_counter() - t0:>8.0f}",
                      flush=True)


class _TokensOverridden:
    """`model` with its voxel keep mask as chosen and every camera token dropped (or kept)."""

    def __init__(self, model, keep_every: bool) -> None:
        self._model, self._keep_every = model, keep_every

    def __getattr__(self, name):
        return getattr(self._model, name)

    def __call__(self, batch, ratio, mode, selection):
        chosen = self._model.select_inputs(batch, ratio, None, mode, selection)
        tokens = torch.full_like(chosen.keep.tokens, self._keep_every, dtype=torch.bool)
        return self._model(batch, ratio, keep=dataclasses.replace(chosen.keep, tokens=tokens), mode=mode,
                           selection=selection)


def _object_token_share(model, samples) -> float:
    """Object tokens / all tokens over `samples` (every camera the model reads)."""
    from mjpbench.model.batch import collate
    from mjpbench.object_tokens import object_token_mask
    from mjpbench.object_voxels import build_truth, cloud_key

    total = vital = 0
    backbone = model.camera_backbone
    for sample in samples:
        batch = collate([sample], model.preset, with_targets=model.task == "seg")
        truth = build_truth([sample], model.cfg.point_range)
        mask = object_token_mask(model.task, [truth[cloud_key(p)] for p in batch.points], batch.intrinsics,
                                 batch.img_aug, batch.camera_to_lidar, backbone.token_grid, backbone.patch_size,
                                 batch.lidar_to_ego)
        total += mask.numel()
        vital += int(mask.sum())
    return vital / max(total, 1)


if __name__ == "__main__":
    main()
