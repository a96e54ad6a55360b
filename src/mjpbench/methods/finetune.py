"""What every baseline shares: the trained stage-1 anchor and a finetuning loop with MJP's budget.

Fairness (issue 6): each baseline starts from the same shared anchor MJP's stages 2–4 start from
(`checkpoints.anchor_path`, trained once by `train_mjp(stop_after=1)`) and gets as many
finetuning iterations as MJP's stages 2–4 together (`finetune_budget`), with the paper's
AdamW + warm-up/decay schedule, batch size and gradient clipping. A method that needs a
sparsity-training phase (slimming, group sparsity) spends part of that same budget on it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from mjpbench.config_hash import config_hash
from mjpbench.errors import InputError
from mjpbench.methods.registry import RunContext
from mjpbench.model.batch import Batch, collate
from mjpbench.model.mjp_model import MJPModel, MJPOutput
from mjpbench.presets import Preset
from mjpbench.train import checkpoints
from mjpbench.train.data_stream import TrainingStream
from mjpbench.train.schedule import make_optimizer, set_lr, stage_lr
from mjpbench.train.trainer import CHECKPOINT_EVERY_S, GRAD_CLIP, StageEvent, TrainSpec, train_mjp

ExtraLoss = Callable[[MJPModel, MJPOutput], Tensor]
AfterBackward = Callable[[MJPModel], None]


def finetune_budget(preset: Preset) -> int:
    """MJP's stages 2 + 3 + 4 iterations: what every baseline may spend after the anchor."""
    return int(sum(preset.train.stage_iters[1:4]))


def trained_anchor(ctx: RunContext) -> MJPModel:
    """The shared stage-1 anchor of (task, preset, seed), trained first if no run has yet."""
    spec = TrainSpec(ctx.preset, ctx.task, 0.0, ctx.views, ctx.seed, "topk")
    result = train_mjp(spec, ctx.run_dir, ctx.anchors, ctx.train_data, ctx.val_data, on_event=ctx.on_event,
                       dist=ctx.dist, device=ctx.device, stop_after=1)
    assert result.model is not None
    return result.model


@dataclass
class FinetuneLog:
    """Mean losses per logged step (`history`) and how long the loop took."""

    history: list[dict[str, float]]
    seconds: float


def finetune(
    model: MJPModel,
    ctx: RunContext,
    iters: int,
    mode: str = "off",
    ratio: float = 0.0,
    extra_loss: ExtraLoss | None = None,
    after_backward: AfterBackward | None = None,
    stage_label: int = 4,
    seed_offset: int = 0,
    log_every: int = 10,
    checkpoint_every_s: float = CHECKPOINT_EVERY_S,
) -> FinetuneLog:
    """Train every parameter but the predictor's for `iters` steps on the task loss.

    `mode`/`ratio` pick the forward (input references: "hard" with their `keep_policy`; model
    methods: "off" on the pruned weights). `extra_loss` adds a term (SPViT's keep-ratio loss);
    `after_backward` runs between backward and the optimizer step (Torch-Pruning's
    `regularize`, which adds sparsity gradients in place). The optimizer is built here, after any
    structural pruning, because pruning replaces parameter tensors.

    Resumable like a training stage (`trainer.train_stage`), for a sweep's run (`ctx.run_id` set):
    every `checkpoint_every_s` seconds the loop's whole state (`checkpoints.loop_state`) goes
    atomically to `finetune_checkpoint(ctx, stage_label, seed_offset)`, and at the end the final
    weights and log; a rerun of the same run resumes from it, or, once the loop is done, takes its
    weights without training (a method with two loops, the sparsity phase and the
    finetune, keeps the first one's result when killed in the second). The ending weights equal an
    uninterrupted run's. A checkpoint of another loop (other run, iterations or parameter shapes) is
    refused.
    """
    started = time.perf_counter()
    history: list[dict[str, float]] = []
    if iters <= 0:
        return FinetuneLog(history, 0.0)
    cfg = ctx.preset.train
    on_event = ctx.on_event or (lambda _e: None)
    model.to(ctx.device).train()
    model.predictor.eval()
    params = []
    for name, p in model.named_parameters():
        p.requires_grad_(not name.startswith("predictor."))
        if p.requires_grad:
            params.append(p)
    optimizer = make_optimizer(params, cfg)
    rng = np.random.default_rng([ctx.seed, 1000 + seed_offset])
    torch.manual_seed(ctx.seed * 10 + 1000 + seed_offset)
    order: list[int] = []
    running: dict[str, float] = {}
    path = finetune_checkpoint(ctx, stage_label, seed_offset)
    owner = _loop_owner(model, ctx, iters, mode, ratio, stage_label, seed_offset)
    first, seconds_before = 0, 0.0
    if path is not None and path.exists():
        state = torch.load(path, map_location="cpu", weights_only=False)
        if state.get("owner") != owner:
            raise InputError(f"{path}: a finetuning checkpoint of another run or loop; remove it to train the loop over")
        seconds_before = state["seconds"]
        if state["step"] == iters:  # the loop finished: its weights, no training
            model.load_state_dict(state["model"])
            model.eval()
            return FinetuneLog(state["history"], seconds_before)
        first, order, running, history = checkpoints.restore_loop_state(state, model, optimizer, rng)
    stream = TrainingStream(ctx.train_data, cfg, ctx.task)
    on_event(StageEvent("start", stage_label, first, iters))
    started = last_save = time.perf_counter()
    for step in range(first, iters):
        if len(order) < cfg.batch_size:
            order.extend(stream.epoch(rng))
        chosen, order = order[: cfg.batch_size], order[cfg.batch_size :]
        batch: Batch = collate(stream.samples(chosen, rng), ctx.preset).to(ctx.device)
        lr = stage_lr(cfg, step, iters, finetuning=True)
        set_lr(optimizer, lr)
        out = model(batch, ratio=ratio, mode=mode)  # type: ignore[arg-type]
        task = model.loss(out, batch)["loss"]
        losses = {"task": task}
        if extra_loss is not None:
            losses["extra"] = extra_loss(model, out)
        total = torch.stack(list(losses.values())).sum()
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        if after_backward is not None:
            after_backward(model)
        nn.utils.clip_grad_norm_(params, GRAD_CLIP)
        optimizer.step()
        for key, value in {"total": total, **losses}.items():
            running[key] = running.get(key, 0.0) + float(value.detach())
        if (step + 1) % log_every == 0 or step + 1 == iters:
            count = (step % log_every) + 1
            mean = {k: v / count for k, v in running.items()}
            running = {}
            history.append({"step": step + 1, "lr": lr, **mean})
            # Iterations of this process only: a resumed loop did the first `first` earlier.
            rate = (step + 1 - first) / max(time.perf_counter() - started, 1e-9)
            on_event(StageEvent("step", stage_label, step + 1, iters, mean, lr, rate))
        if path is not None and step + 1 < iters and time.perf_counter() - last_save >= checkpoint_every_s:
            checkpoints.atomic_save(checkpoints.loop_state(
                model, optimizer, step + 1, order, rng, running, history,
                owner=owner, seconds=seconds_before + time.perf_counter() - started), path)
            last_save = time.perf_counter()
    model.eval()
    seconds = seconds_before + time.perf_counter() - started
    if path is not None:
        checkpoints.atomic_save({"owner": owner, "step": iters, "model": model.state_dict(), "history": history,
                                 "seconds": seconds}, path)
    on_event(StageEvent("done", stage_label))
    return FinetuneLog(history, seconds)


def finetune_checkpoint(ctx: RunContext, stage_label: int, seed_offset: int) -> Path | None:
    """Where `finetune`'s loop (`stage_label`, `seed_offset`) of a sweep's run keeps its state; None
    for a run outside a sweep (no `ctx.run_id`: its folder may be shared by other builds)."""
    if ctx.run_id is None:
        return None
    return ctx.run_dir / f"finetune{stage_label}-{seed_offset}.pt"


def _loop_owner(model: nn.Module, ctx: RunContext, iters: int, mode: str, ratio: float, stage_label: int,
                seed_offset: int) -> str:
    """What a finetuning loop's checkpoint belongs to: the run's settings, the loop and the shapes
    of the weights it trains (structural pruning changes them)."""
    shapes = {name: list(p.shape) for name, p in model.state_dict().items()}
    return config_hash({"run": ctx.run_id, "preset": ctx.preset, "task": ctx.task, "seed": ctx.seed,
                        "views": ctx.views, "knob": ctx.knob, "iters": iters, "mode": mode, "ratio": ratio,
                        "loop": [stage_label, seed_offset], "shapes": shapes})


def first_batch(ctx: RunContext, with_targets: bool = False) -> Batch:
    """One validation sample as a batch: the example input for graph tracing and knob search."""
    data = ctx.val_data if len(ctx.val_data) else ctx.train_data
    return collate([data[0]], ctx.preset, with_targets=with_targets).to(ctx.device)


class FinetunedAnchor:
    """Control: the anchor finetuned for the same budget with nothing pruned. The anchor is
    trained for a fixed, short budget, so every method's finetuning also continues its training;
    this row separates that gain from what pruning costs."""

    name = "anchor_ft"
    summary = "control: the anchor finetuned for MJP's stage 2-4 budget, nothing pruned"
    kind = "control"

    def build(self, ctx: RunContext):  # noqa: ANN201 - a PrunedModel
        from mjpbench.methods.registry import PrunedModel

        model = trained_anchor(ctx)
        iters = finetune_budget(ctx.preset)
        log = finetune(model, ctx, iters, mode="off", ratio=0.0)
        return PrunedModel(model.eval(), 0.0, "off", "topk",
                           info={"finetune_iters": iters, "finetune_seconds": log.seconds})
