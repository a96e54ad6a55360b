"""Benchmark: can the det anchor's features tell a moving object from a parked one?

The world-3 det anchor predicts a velocity of about 0 for every object (its mAVE is above 1, so NDS
gets nothing from it). Two probes of where that comes from, on the stage-1 anchor of (preset, det,
seed), each printing the velocity error (m/s) at the objects' centre cells of held-out scenes,
split into moving objects (speed > 0.5 m/s) and static ones, beside the error of predicting 0:

* `frozen` (default): 5x5 patches of the head's shared features and of the head's input (the BEV
  encoder's output) at every object's centre cell of N training and M held-out scenes; the
  anchor's own velocity branch on them, ridge regression on the flattened patches, and a fresh
  conv-BN-ReLU-conv branch trained with the head's L1 loss on the frozen features (`--epochs`).
  Motion that is in the features is found by the fresh branch.
* `finetune`: the whole anchor trained on (`--iters` iterations, batch 2, AdamW at 5e-4 after a
  50-iteration warm-up) with every task group's velocity branch replaced by a fresh one whose
  hidden activation is `--activation` (relu, leaky: LeakyReLU 0.1, linear: none), the velocity code
  weight `--velocity-weight` (the head's: 0.2), evaluated every 100 iterations on 40 held-out
  scenes. Does end-to-end training teach the features motion within a few hundred iterations?
  `--lag-scale K` multiplies the voxels' mean time lag (their fifth feature) by K before the
  sparse encoder: the lag is 0-0.45 s beside coordinates of tens of metres, so its first-layer
  weights learn slowly; K asks whether that scale is what keeps motion out of the features.

    .venv/bin/python benchmarks/velocity_probe.py [--work runs --seed 0] frozen --train 400 --val 100 --epochs 30
    .venv/bin/python benchmarks/velocity_probe.py finetune --activation leaky --velocity-weight 1.0 --iters 300
    .venv/bin/python benchmarks/velocity_probe.py finetune --activation leaky --velocity-weight 1.0 --lag-scale 20
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

ACTIVATIONS = {"relu": nn.ReLU, "leaky": lambda: nn.LeakyReLU(0.1), "linear": nn.Identity}


def main() -> None:
    from anchor_setup import open_anchor
    from mjpbench.presets import get_preset

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("runs"))
    modes = parser.add_subparsers(dest="mode", required=True)
    frozen = modes.add_parser("frozen")
    frozen.add_argument("--train", type=int, default=400)
    frozen.add_argument("--val", type=int, default=100)
    frozen.add_argument("--epochs", type=int, default=30)
    finetune = modes.add_parser("finetune")
    finetune.add_argument("--activation", choices=sorted(ACTIVATIONS), default="leaky")
    finetune.add_argument("--velocity-weight", type=float, default=0.2)
    finetune.add_argument("--iters", type=int, default=300)
    finetune.add_argument("--lag-scale", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    preset = get_preset(args.preset)
    model, path, train_set, val_set = open_anchor(args.preset, "det", args.seed, args.work, "velocity-probe")
    print(f"anchor {path}", flush=True)
    if args.mode == "finetune":
        run_finetune(model, preset, train_set, val_set, args)
    else:
        run_frozen(model, preset, train_set, val_set, args)


def object_cells(batch, grid):
    """(box row, centre column, centre row) of every box of sample 0 with a known velocity on the grid."""
    out = []
    for box, valid in zip(batch.gt_boxes[0].tolist(), batch.gt_velocity_valid[0].tolist()):
        cx = int(math.floor((box[0] - grid.x_min) / grid.dx))
        cy = int(math.floor((box[1] - grid.y_min) / grid.dy))
        if valid and 0 <= cx < grid.width and 0 <= cy < grid.height:
            out.append((box, cx, cy))
    return out


def error_line(name: str, pred: Tensor, vel: Tensor) -> str:
    err = (pred - vel).norm(dim=1)
    speed = vel.norm(dim=1)
    moving = speed > 0.5
    return (f"{name:>34}: moving {err[moving].mean():.3f} (predicting 0: {speed[moving].mean():.3f}, n={int(moving.sum())})"
            f"  static {err[~moving].mean():.3f} (n={int((~moving).sum())})")


def group_index() -> dict[int, int]:
    from mjpbench.data.classes import DETECTION_CLASSES
    from mjpbench.model.heads.centerpoint import TASK_GROUPS

    return {DETECTION_CLASSES.index(c): g for g, group in enumerate(TASK_GROUPS) for c in group}


def run_frozen(model, preset, train_set, val_set, args) -> None:
    from mjpbench.model.batch import collate

    model.eval()
    head, captured = model.head, {}
    head.register_forward_pre_hook(lambda _m, a: captured.__setitem__("bev", a[0]))
    head.shared.register_forward_hook(lambda _m, _a, o: captured.__setitem__("shared", o))

    def patches(dataset, n):
        shared, bev, vel, labels = [], [], [], []
        started = time.time()
        for i in range(n):
            batch = collate([dataset[i]], preset)
            with torch.no_grad():
                model(batch, ratio=0.0, mode="off")
            s, b = F.pad(captured["shared"][0], (2, 2, 2, 2)), F.pad(captured["bev"][0], (2, 2, 2, 2))
            for (box, cx, cy), label in zip(object_cells(batch, head.grid), batch.gt_labels[0].tolist()):
                shared.append(s[:, cy:cy + 5, cx:cx + 5].clone())
                bev.append(b[:, cy:cy + 5, cx:cx + 5].clone())
                vel.append(box[7:9])
                labels.append(label)
        print(f"  {n} scenes, {len(vel)} objects, {time.time() - started:.0f} s", flush=True)
        return torch.stack(shared), torch.stack(bev), torch.tensor(vel), torch.tensor(labels)

    print("features:", flush=True)
    train, val = patches(train_set, args.train), patches(val_set, args.val)
    groups = group_index()
    with torch.no_grad():  # the anchor's branch, its two 3x3 convs valid on the 5x5 patch
        pred = torch.zeros(len(val[2]), 2)
        for k in range(len(val[2])):
            branch = head.tasks[groups[int(val[3][k])]].branches["vel"]
            hidden = F.relu(branch[1](F.conv2d(val[0][k:k + 1], branch[0].weight)))
            pred[k] = F.conv2d(hidden, branch[3].weight, branch[3].bias)[0, :, 0, 0]
    print(error_line("the anchor's velocity branch", pred, val[2]), flush=True)
    for name, i in (("shared", 0), ("bev", 1)):
        x_train, x_val = train[i].flatten(1).double(), val[i].flatten(1).double()
        mean, std = x_train.mean(0), x_train.std(0) + 1e-6
        x_train, x_val = (x_train - mean) / std, (x_val - mean) / std
        for lam in (1.0, 100.0, 1000.0):
            gram = x_train.T @ x_train + lam * torch.eye(x_train.shape[1], dtype=torch.float64)
            w = torch.linalg.solve(gram, x_train.T @ train[2].double())
            print(error_line(f"ridge on {name}, lambda {lam:g}", (x_val @ w).float(), val[2]), flush=True)
    for name, i in (("shared", 0), ("bev", 1)):
        hidden = train[i].shape[1]
        net = nn.Sequential(nn.Conv2d(hidden, 64, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(),
                            nn.Conv2d(64, 64, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(), nn.Conv2d(64, 2, 1))
        opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=0.01)
        x, y = train[i], train[2]
        for epoch in range(args.epochs):
            net.train()
            order = torch.randperm(len(y))
            for start in range(0, len(y), 64):
                j = order[start:start + 64]
                if len(j) < 2:  # batch norm needs two
                    continue
                loss = F.l1_loss(net(x[j])[:, :, 0, 0], y[j])
                opt.zero_grad()
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                print(error_line(f"fresh branch on {name}, epoch {epoch}", net(val[i])[:, :, 0, 0], val[2]), flush=True)


def run_finetune(model, preset, train_set, val_set, args) -> None:
    import mjpbench.model.heads.centerpoint as centerpoint
    from mjpbench.model.batch import collate

    # build_targets reads the module's code weights at each call
    centerpoint.CODE_WEIGHTS = centerpoint.CODE_WEIGHTS[:8] + (args.velocity_weight,) * 2
    head = model.head
    for task in head.tasks:
        old = task.branches["vel"][0]
        task.branches["vel"] = nn.Sequential(
            nn.Conv2d(old.in_channels, old.out_channels, 3, padding=1, bias=False), nn.BatchNorm2d(old.out_channels),
            ACTIVATIONS[args.activation](), nn.Conv2d(old.out_channels, 2, 3, padding=1))
    if args.lag_scale != 1.0:
        scale = torch.ones(model.voxel_encoder.out_channels)
        scale[4] = args.lag_scale

        def scale_lag(_module, _inputs, out):
            out.features = out.features * scale
            return out

        model.voxel_encoder.register_forward_hook(scale_lag)
    groups = group_index()
    val_batches = [collate([val_set[i]], preset) for i in range(40)]
    label = f"{args.activation}, velocity weight {args.velocity_weight:g}" + (
        f", lag x{args.lag_scale:g}" if args.lag_scale != 1.0 else "")

    def evaluate(step: int) -> None:
        model.eval()
        pred, vel = [], []
        with torch.no_grad():
            for batch in val_batches:
                out = model(batch, ratio=0.0, mode="off")
                for (box, cx, cy), lab in zip(object_cells(batch, head.grid), batch.gt_labels[0].tolist()):
                    pred.append(out.preds[groups[lab]]["vel"][0, :, cy, cx])
                    vel.append(box[7:9])
        print(error_line(f"{label}, iteration {step}", torch.stack(pred), torch.tensor(vel)), flush=True)
        model.train()

    opt = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-2)
    order = np.random.default_rng(0).permutation(len(train_set))
    evaluate(0)
    started = time.time()
    model.train()
    for it in range(args.iters):
        for group in opt.param_groups:
            group["lr"] = 5e-4 * min(1.0, (it + 1) / 50)
        picks = [int(order[(2 * it + j) % len(order)]) for j in (0, 1)]
        batch = collate([train_set[i] for i in picks], preset)
        terms = model.loss(model(batch, ratio=0.0, mode="off"), batch)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        if (it + 1) % 25 == 0:
            print(f"  iteration {it + 1}: loss {float(terms['loss'].detach()):.3f} ({time.time() - started:.0f} s)", flush=True)
        if (it + 1) % 100 == 0:
            evaluate(it + 1)


if __name__ == "__main__":
    main()
