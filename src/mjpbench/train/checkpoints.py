"""Stage checkpoints: one file per finished stage, written atomically.

A run folder holds `stage{2,3,4}.pt` and `run.json`. The stage-1 anchor depends only on the task,
the preset's data/model/stage-1 settings and the seed, never on the ratio, views or method, so it
lives once in a content-addressed store (`<anchors>/<task>-<preset>-<hash>/stage1.pt`) shared by
every run that trains the same anchor.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mjpbench.config_hash import config_hash
from mjpbench import synth
from mjpbench.fileio import atomic_write_bytes
from mjpbench.presets import Preset


def loop_state(model: torch.nn.Module, optimizer: torch.optim.Optimizer, step: int, order: list[int],
               data_rng: np.random.Generator, running: dict[str, float], history: list[dict[str, float]],
               **extra: Any) -> dict[str, Any]:
    """What a training loop killed after `step` needs to go on exactly as if it had not been:
    weights and BN statistics, optimizer moments, the data order and its generator, torch's RNG
    (and CUDA's), the logging accumulators and history; `extra` adds the loop's own entries."""
    return {
        "step": step, "model": model.state_dict(), "optimizer": optimizer.state_dict(), "order": list(order),
        "data_rng": data_rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "running": running, "history": history, **extra,
    }


def restore_loop_state(state: dict[str, Any], model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                       data_rng: np.random.Generator) -> tuple[int, list[int], dict[str, float], list[dict[str, float]]]:
    """Put a `loop_state` back into the model, optimizer, data generator and torch's RNG; return
    (step, order, running, history)."""
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    data_rng.bit_generator.state = state["data_rng"]
    torch.set_rng_state(state["torch_rng"])
    if torch.cuda.is_available() and state.get("cuda_rng") is not None:
        torch.cuda.set_rng_state_all(state["cuda_rng"])
    return state["step"], state["order"], state["running"], state["history"]


def atomic_save(obj: Any, path: Path) -> None:
    """torch.save, written atomically: a reader (or a resumed run) never sees half a file."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def anchor_key(preset: Preset, task: str, seed: int) -> str:
    """What the stage-1 anchor depends on, hashed."""
    stage1 = {
        "batch_size": preset.train.batch_size,
        "iters": preset.train.stage_iters[0],
        "lr": (preset.train.lr_start, preset.train.lr_peak, preset.train.warmup_fraction),
        "weight_decay": preset.train.weight_decay,
        "train_samples": preset.train.train_samples,
    }
    # The training aids came later: named only when on, so the keys of anchors trained without them
    # (small-v1, tiny) are the ones their folders already have.
    stage1.update({aid: True for aid in ("augment", "class_balanced") if getattr(preset.train, aid)})
    # The synthetic world's revision: an anchor trained on an older world is not served to a newer one.
    return config_hash({"task": task, "seed": seed, "sensors": preset.sensors, "model": preset.model, "stage1": stage1,
                        "world": synth.WORLD_VERSION})


def anchor_path(anchors_root: Path, preset: Preset, task: str, seed: int) -> Path:
    return anchors_root / f"{task}-{preset.name}-{anchor_key(preset, task, seed)}" / "stage1.pt"


def stage_path(run_dir: Path, stage: int) -> Path:
    return run_dir / f"stage{stage}.pt"


def partial_path(final: Path) -> Path:
    """Where the stage that will write `final` keeps its in-progress checkpoint."""
    return final.with_name(final.stem + ".partial.pt")
