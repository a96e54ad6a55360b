"""Benchmark: object by object, what a finished run's keep masks leave of each ground-truth box.

`object_voxels_kept` (the store's column) pools every object voxel of the held-out set, so a rule
that keeps 96 % of them may still drop some objects whole: those the pruned model cannot find at
any finetuning budget. For each run's `final_model.pt` this evaluates only the input selection
(`MJPModel.select_inputs`: voxelization, predictor or keep rule, masks; no backbone) on the run's
held-out scenes and counts, per class and per range band:

* objects: boxes of the detection classes inside the BEV range;
* vox. kept: the share of the voxels inside those boxes that the mask keeps (pooled);
* no voxel left: of the objects that had at least one voxel, those with none kept;
* unseen: of all objects, those with no voxel and no camera token kept (a token counts for a box
  when its frustum meets the box, as for `object_tokens_kept`): invisible to both backbones.

A stage 2-4 checkpoint of an MJP run (`stage2.pt`: the predictor before any backbone finetuning)
may stand for a final model; it is read at its run's ratio with hard top-k masks. Synthetic
scenes only (the sweep's scene cache under `--work`); det runs only.

    .venv/bin/python benchmarks/object_coverage.py runs/runs/<run>/final_model.pt runs/probe/<run>/stage2.pt ...
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402
from mask_source import load_masks  # noqa: E402

BANDS = ((0.0, 20.0), (20.0, 35.0), (35.0, float("inf")))


def band_name(lo: float, hi: float) -> str:
    return f"{lo:.0f}+ m" if hi == float("inf") else f"{lo:.0f}-{hi:.0f} m"


def coverage(model, ratio: float, mode: str, selection: str, samples) -> list[dict]:
    """One dict per ground-truth object: class, range, voxels in it and kept, any token kept, under
    the masks `model` selects at (ratio, mode, selection)."""
    from mjpbench.data.classes import DETECTION_CLASSES
    from mjpbench.model.batch import box_targets, collate
    from mjpbench.object_tokens import tokens_of_each_box
    from mjpbench.object_voxels import points_in_each_box, voxel_centres

    cfg = model.cfg
    backbone = model.camera_backbone
    rows = []
    with torch.no_grad():
        for sample in samples:
            batch = collate([sample], model.preset, with_targets=False)
            chosen = model.select_inputs(batch, ratio, mode=mode, selection=selection)
            boxes, labels, _ = box_targets(sample, tuple(cfg.point_range))
            if len(boxes) == 0:
                continue
            inside = points_in_each_box(voxel_centres(cfg.point_range, cfg.voxel_size, chosen.voxels), boxes, 0.0)
            keep = chosen.keep
            voxel_keep = torch.ones(len(chosen.voxels), dtype=torch.bool) if keep is None or keep.voxels is None \
                else keep.voxels.bool()
            tokens = tokens_of_each_box(boxes, batch.intrinsics[0], batch.img_aug[0], batch.camera_to_lidar[0],
                                        backbone.token_grid, backbone.patch_size)  # (M, cameras, tokens)
            if keep is not None and keep.tokens is not None:
                tokens = tokens & keep.tokens[0].bool()
            any_token = tokens.flatten(1).any(1)
            for m in range(len(boxes)):
                rows.append({
                    "class": DETECTION_CLASSES[int(labels[m])],
                    "range": float(torch.hypot(boxes[m, 0], boxes[m, 1])),
                    "voxels": int(inside[:, m].sum()),
                    "kept": int((inside[:, m] & voxel_keep).sum()),
                    "token": bool(any_token[m]),
                })
    return rows


def summarise(rows: list[dict]) -> dict[str, float]:
    with_voxels = [r for r in rows if r["voxels"] > 0]
    voxels = sum(r["voxels"] for r in rows)
    return {
        "objects": len(rows),
        "vox. kept": 100 * sum(r["kept"] for r in rows) / voxels if voxels else float("nan"),
        "no voxel left": 100 * sum(r["kept"] == 0 for r in with_voxels) / len(with_voxels) if with_voxels else float("nan"),
        "unseen": 100 * sum(r["kept"] == 0 and not r["token"] for r in rows) / len(rows) if rows else float("nan"),
    }


def main() -> None:
    from mjpbench.data.classes import DETECTION_CLASSES
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="final_model.pt files of det runs on synthetic scenes, or stage 2-4 checkpoints")
    parser.add_argument("--work", type=Path, default=Path("runs"))
    parser.add_argument("--scenes", type=int, default=0, help="the first N held-out scenes only (0: all)")
    args = parser.parse_args()
    finals = [load_masks(path) for path in args.runs]  # every file read before the first is evaluated
    for path, m in zip(args.runs, finals):
        if m.task != "det":
            fail(f"{path}: a {m.task} run; object coverage counts boxes (det runs only)")
    torch.set_num_threads(1)
    held_out = {}
    for m in finals:
        key = (m.preset, m.seed)
        if key not in held_out:
            spec = SweepSpec(name="object-coverage", preset=m.preset, tasks=("det",), seeds=(m.seed,))
            _, val_set = datasets(spec, m.seed, args.work / "cache")
            held_out[key] = val_set if args.scenes <= 0 else [val_set[i] for i in range(min(args.scenes, len(val_set)))]
        samples = held_out[key]
        rows = coverage(m.model, m.ratio, m.mode, m.selection, samples)
        print(f"\n{m.name}: r = {m.ratio}, mode {m.mode}; {len(samples)} held-out scenes (world seed {m.seed})")
        print(f"{'':<22} {'objects':>8} {'vox. kept':>10} {'no voxel left':>14} {'unseen':>8}")
        groups: dict[str, list[dict]] = defaultdict(list)
        for r in rows:
            groups[r["class"]].append(r)
        lines = [(c, groups[c]) for c in DETECTION_CLASSES if groups[c]]
        lines += [(band_name(lo, hi), [r for r in rows if lo <= r["range"] < hi]) for lo, hi in BANDS]
        lines.append(("all", rows))
        for label, group in lines:
            s = summarise(group)
            print(f"{label:<22} {s['objects']:>8d} {s['vox. kept']:>9.1f}% {s['no voxel left']:>13.1f}% {s['unseen']:>7.1f}%",
                  flush=True)


if __name__ == "__main__":
    main()
