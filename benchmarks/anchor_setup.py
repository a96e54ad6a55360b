"""Shared by the benchmarks that study one stage-1 anchor: the anchor of (preset, task, seed) under
`work`/anchors loaded into its model, and the synthetic train / held-out sets it was trained and is
evaluated on (scene cache `work`/cache); a missing anchor is a one-line error and exit 2 (`fail`,
which the benchmarks also use for their own bad input).

    from anchor_setup import open_anchor
    model, path, train_set, val_set = open_anchor("small", "det", 0, Path("runs"), "diagnostics")
"""

from __future__ import annotations

import sys
from pathlib import Path


def open_anchor(preset_name: str, task: str, seed: int, work: Path, purpose: str):
    from mjpbench.presets import get_preset
    from mjpbench.sweep.runner import datasets
    from mjpbench.sweep.spec import SweepSpec
    from mjpbench.train import checkpoints
    from mjpbench.train.trainer import TrainSpec, build_model, load_anchor

    preset = get_preset(preset_name)
    path = checkpoints.anchor_path(work / "anchors", preset, task, seed)
    if not path.exists():
        fail(f"no anchor at {path}: train it first (mjpbench train --stop-after 1)")
    train_set, val_set = datasets(SweepSpec(name=purpose, preset=preset_name, tasks=(task,), seeds=(seed,)), seed, work / "cache")
    model = build_model(TrainSpec(preset, task, 0.0, 1, seed, "topk"))
    load_anchor(model, path)
    return model, path, train_set, val_set


def fail(message: str) -> None:
    """A benchmark's bad input: one line on stderr, exit 2 (no traceback)."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)
