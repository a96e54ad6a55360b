"""The paper's learning-rate schedule (BEVFusion's): AdamW, lr rising linearly from `lr_start`
to `lr_peak` over the first `warmup_fraction` of the iterations, then linearly down to zero."""

from __future__ import annotations

import torch

from mjpbench.presets import TrainConfig


def lr_at(step: int, total: int, start: float, peak: float, warmup_fraction: float) -> float:
    """Learning rate for 0-based `step` of `total` iterations."""
    if total <= 0:
        raise ValueError("total iterations must be positive")
    warmup = max(1, round(warmup_fraction * total))
    if step < warmup:
        return start + (peak - start) * step / warmup
    remaining = total - warmup
    if remaining <= 0:
        return peak
    return peak * max(0.0, (total - step) / remaining)


def stage_lr(cfg: TrainConfig, step: int, total: int, finetuning: bool) -> float:
    """`lr_at` under `cfg`'s schedule; a finetuning stage (MJP's stages 2-4, every baseline's loop)
    has its start and peak scaled by `cfg.finetune_lr_scale`."""
    scale = cfg.finetune_lr_scale if finetuning else 1.0
    return lr_at(step, total, cfg.lr_start * scale, cfg.lr_peak * scale, cfg.warmup_fraction)


def make_optimizer(params, cfg: TrainConfig) -> torch.optim.AdamW:
    return torch.optim.AdamW(params, lr=cfg.lr_start, weight_decay=cfg.weight_decay)


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
