"""The paper's four-stage training of MJP, resumable stage by stage.

1. the perception model alone, task loss (the *anchor*; shared by every ratio, view count and
   baseline of the same task, preset and seed, see `checkpoints.anchor_path`);
2. backbones and head frozen, the predictor trained with L_cons (+ β·L_sparse, see `losses`);
3. everything end to end with L_task + α·L_cons + β·L_sparse + γ·L_penalty;
4. the ratio fixed and the raw input pruned hard (the inference path), predictor frozen, the rest
   finetuned with L_task + γ·L_penalty.

`TrainSpec.design` (`mjpbench.model.design.MJPDesign`) swaps ingredients of stages 2-4: the
predictor's input (camera, LiDAR BEV density, both), its supervision (L_cons, foreground-weighted
L_cons, a Gaussian heatmap target from the boxes) and the cells top-k ranks (all, occupied);
stage 1 trains no predictor, so every design shares the anchor.

Soft keep weights (stages 2–3) act where the hard skip acts at inference (voxels, tokens), with a
straight-through/Gumbel estimator, so what is trained is what runs. The Gumbel (logistic)
exploration noise perturbs the predictor's *cell* logits (`MJPModel.noise_at`), so a training
mask drops whole cells as the inference mask does. Noise on each voxel and token score instead
made early training masks voxel-random, a far milder pruning than the region-wise masks that run
at inference: over stage 2, L_cons then rose from 0.065 to 0.14 as the masks turned region-wise,
and MJP at det r = 0.5 (small preset) reached mAP 0.074, against 0.091 with cell noise. Library code: progress is
reported through the `on_event` callback, never printed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mjpbench import synth
from mjpbench.config_hash import canonical, config_hash
from mjpbench.data.sample import Sample
from mjpbench.errors import InputError
from mjpbench.evaluation import EvalReport, evaluate_model
from mjpbench.model.batch import collate
from mjpbench.model.design import MJPDesign
from mjpbench.model.keep import check_ratio
from mjpbench.model.mjp_model import KeepMasks, MJPModel, check_task
from mjpbench.model.predictor import check_views
from mjpbench.presets import Preset
from mjpbench.train import checkpoints
from mjpbench.train.distributed import DistInfo, all_reduce_mean, barrier, broadcast_buffers, shard_indices
from mjpbench.train.foreground import foreground_map
from mjpbench.train.losses import (LossWeights, consistency_loss, distillation_loss, heatmap_loss, penalty_loss,
                                   sparsity_loss, weighted_consistency_loss)
from mjpbench.train.data_stream import TrainingStream
from mjpbench.train.schedule import make_optimizer, set_lr, stage_lr
from mjpbench.work_lock import exclusive

SOFT_SCORES: tuple[str, ...] = ("raw", "standardized")
GRAD_CLIP = 35.0  # BEVFusion's grad_clip max_norm
LOG_EVERY = 10
# A stage in progress is checkpointed this often (seconds of training), so a killed hour-long
# anchor resumes where it was rather than from its start.
CHECKPOINT_EVERY_S = 300.0


@dataclass(frozen=True)
class TrainSpec:
    """What one MJP training run is: everything its checkpoints depend on."""

    preset: Preset
    task: str = "det"
    ratio: float = 0.5
    views: int = 1
    seed: int = 0
    selection: str = "topk"
    weights: LossWeights = field(default_factory=LossWeights)
    # "standardized": the soft top-k path standardises each sample's cell logits before the
    # noise and the relaxation (`MJPModel.standardize_soft_scores`); "raw" uses them as they are.
    soft_scores: str = "raw"
    # The MJP design options (predictor input, its supervision, which cells the selection ranks);
    # the default is the paper's. Stages 2-4 depend on it, the shared stage-1 anchor does not.
    design: MJPDesign = field(default_factory=MJPDesign)

    def __post_init__(self) -> None:
        check_task(self.task)
        check_ratio(self.ratio)
        check_views(self.views)
        if self.selection not in ("topk", "threshold"):
            raise InputError(f"selection: must be 'topk' or 'threshold', got {self.selection!r}")
        if self.soft_scores not in SOFT_SCORES:
            raise InputError(f"soft_scores: must be one of {', '.join(SOFT_SCORES)}, got {self.soft_scores!r}")
        if not isinstance(self.design, MJPDesign):
            raise InputError(f"design: expected an MJPDesign, got {self.design!r}")

    def to_dict(self) -> dict[str, Any]:
        d = canonical(self)
        if self.soft_scores == "raw":
            # Runs made before this field existed keep their key (and so their checkpoints).
            d.pop("soft_scores")
        if self.design.is_paper:
            d.pop("design")  # likewise: the paper's design keeps the keys of runs made before it
        else:
            d["design"] = canonical(self.design.to_dict())  # options added later only when set
        d["world"] = synth.WORLD_VERSION  # runs on an older synthetic world never resume on a newer one
        return d

    @property
    def key(self) -> str:
        return config_hash(self.to_dict())


@dataclass
class StageEvent:
    """Progress: kind is "start", "step", "eval", "done", "skip" (stage already finished) or "wait"
    (stage 1's anchor is in training by another process, `note`: this one loads it when done).

    `run`: which run the event belongs to, where one caller watches several at once (the sweep
    runner's worker processes set it to the run id); empty otherwise."""

    kind: str
    stage: int
    step: int = 0
    total: int = 0
    losses: dict[str, float] = field(default_factory=dict)
    lr: float = 0.0
    its_per_s: float = 0.0
    metrics: dict[str, Any] | None = None
    run: str = ""
    note: str = ""  # "wait": who holds what the stage waits for


@dataclass
class TrainResult:
    run_dir: Path
    anchor: Path
    stages_run: list[int]
    stages_skipped: list[int]
    anchor_eval: dict[str, Any] | None
    final_eval: dict[str, Any] | None
    learning_curve: list[dict[str, Any]]
    seconds: float
    model: MJPModel | None = None  # the trained model after the last stage run or loaded
    # Training seconds of each stage, summed over every process that trained part of it (a stage
    # resumed from its partial adds the killed processes' time): stage 1 the shared anchor's,
    # stages 2-4 this run's. A stage whose checkpoint predates the record is None; a stage out of
    # the run's schedule is absent.
    stage_seconds: dict[int, float | None] = field(default_factory=dict)

    @property
    def finetune_seconds(self) -> float | None:
        """Stages 2-4's training seconds together (what the run spent after the anchor), or None
        when any of them is unknown or the run stopped before stage 4."""
        own = [self.stage_seconds[k] for k in (2, 3, 4) if k in self.stage_seconds]
        if 4 not in self.stage_seconds or any(v is None for v in own):
            return None
        return float(sum(own))  # type: ignore[arg-type]


EventFn = Callable[[StageEvent], None]


def _report_dict(report: EvalReport) -> dict[str, Any]:
    return {"task": report.task, "metrics": report.metrics, "drop": report.drop, "samples": report.samples}


def build_model(spec: TrainSpec) -> MJPModel:
    """A freshly initialised model; the same seed gives the same weights."""
    torch.manual_seed(spec.seed)
    model = MJPModel(spec.preset, spec.task, spec.views, design=spec.design)
    model.standardize_soft_scores = spec.soft_scores == "standardized"
    return model


def _anchor_state(model: MJPModel) -> dict[str, torch.Tensor]:
    # The predictor is not trained in stage 1 and its shape depends on the view count, so the
    # shared anchor leaves it out.
    return {k: v for k, v in model.state_dict().items() if not k.startswith("predictor.")}


def load_anchor(model: MJPModel, path: Path) -> dict[str, Any]:
    blob = torch.load(path, map_location="cpu", weights_only=False)
    missing, unexpected = model.load_state_dict(blob["model"], strict=False)
    bad = [k for k in missing if not k.startswith("predictor.")] + list(unexpected)
    if bad:
        raise InputError(f"{path}: checkpoint does not match the model ({', '.join(bad[:3])} ...)")
    return blob


def stage_iterations(spec: TrainSpec, stage: int) -> int:
    """Iterations of `stage` (1-4) under the design's schedule. The paper's: the preset's
    `stage_iters`. Ada3D's (`MJPDesign.schedule` "ada3d"): stage 3 does not run and stage 4, the
    backbones under the predictor's hard masks, is as long as stages 2-4 together, the budget of
    the control's and every input reference's finetuning loop. `MJPDesign.predictor_scale`
    multiplies stage 2's budget alone."""
    iters = spec.preset.train.stage_iters
    if not in_schedule(spec, stage):
        return 0
    if spec.design.schedule == "ada3d" and stage == 4:
        return int(sum(iters[1:4]))
    if stage == 2:
        return int(iters[1]) * spec.design.predictor_scale
    return int(iters[stage - 1])


def in_schedule(spec: TrainSpec, stage: int) -> bool:
    """Whether the design's schedule runs `stage` at all (Ada3D's skips stage 3; a stage the
    preset gives 0 iterations still runs, and saves its checkpoint, as before)."""
    return not (spec.design.schedule == "ada3d" and stage == 3)


def _set_trainable(model: MJPModel, stage: int) -> None:
    """Which parameters each stage trains, and which modules run in eval mode (frozen BN)."""
    model.train()
    for name, module in model.named_children():
        if stage == 1:
            trainable = name != "predictor"
        elif stage == 2:
            trainable = name == "predictor"
        elif stage == 3:
            trainable = True
        else:
            trainable = name != "predictor"
        for p in module.parameters():
            p.requires_grad_(trainable)
        if not trainable:
            module.eval()


def _stage_losses(
    model: nn.Module, core: MJPModel, stage: int, batch, spec: TrainSpec
) -> dict[str, torch.Tensor]:
    w = spec.weights
    if stage == 1:
        out = model(batch, mode="off")
        terms = core.loss(out, batch)
        return {"total": terms["loss"], "task": terms["loss"]}
    if stage == 2 and spec.design.supervision == "heatmap":
        # The heatmap target needs only the predictor and the keep masks: neither full forward
        # (the backbones are frozen and nothing of theirs enters the loss).
        chosen = model(batch, ratio=spec.ratio, mode="soft", selection=spec.selection, selection_only=True)
        heat = _heatmap_term(core, spec, chosen.cell_scores, batch)
        sparse = sparsity_loss(chosen.keep, spec.ratio)
        return {"total": heat + w.beta * sparse, "heat": heat, "sparse": sparse}
    if stage == 4 and spec.design.schedule == "ada3d":
        # Ada3D's finetuning under hard drop: the task loss alone, as the control's loop, so no
        # unpruned forward for the paper's penalty.
        pruned = model(batch, ratio=spec.ratio, mode="hard", selection=spec.selection)
        task = core.loss(pruned, batch)["loss"]
        return {"total": task, "task": task}
    with torch.no_grad():
        original = model(batch, mode="off")
        task_original = core.loss(original, batch)["loss"] if stage in (3, 4) else None
    if stage == 2:
        pruned = model(batch, ratio=spec.ratio, mode="soft", selection=spec.selection)
        terms = _predictor_terms(core, spec, pruned, original, batch)
        sparse = sparsity_loss(pruned.keep, spec.ratio)
        # The predictor's own term: L_cons (the paper), its foreground-weighted form, or L_cons with
        # the head's distillation (the heatmap designs took the branch above).
        lead = terms["cons"] + terms.get("distill", 0.0)
        return {"total": lead + w.beta * sparse, **terms, "sparse": sparse}
    if stage == 3:
        if spec.design.predictor_grad == "target":
            # The predictor learns from its heatmap alone; the other terms train the backbones
            # under its (detached) masks, with the same exploration noise as the end-to-end path.
            chosen = model(batch, ratio=spec.ratio, mode="soft", selection=spec.selection, selection_only=True)
            keep = chosen.keep
            masks = KeepMasks(voxels=keep.voxels.detach(), tokens=keep.tokens.detach())
            pruned = model(batch, ratio=spec.ratio, keep=masks, mode="soft", selection=spec.selection)
            terms = {"cons": consistency_loss(pruned.bev, original.bev),
                     "heat": _heatmap_term(core, spec, chosen.cell_scores, batch)}
        else:
            pruned = model(batch, ratio=spec.ratio, mode="soft", selection=spec.selection)
            keep = pruned.keep
            terms = _predictor_terms(core, spec, pruned, original, batch)
        task = core.loss(pruned, batch)["loss"]
        sparse = sparsity_loss(keep, spec.ratio)
        pen = penalty_loss(task, task_original, w.lam)
        total = task + w.alpha * terms["cons"] + w.beta * sparse + w.gamma * pen
        if "heat" in terms:
            total = total + terms["heat"]
        if "distill" in terms:
            total = total + terms["distill"]
        return {"total": total, "task": task, **terms, "sparse": sparse, "penalty": pen}
    pruned = model(batch, ratio=spec.ratio, mode="hard", selection=spec.selection)
    task = core.loss(pruned, batch)["loss"]
    pen = penalty_loss(task, task_original, w.lam)
    return {"total": task + w.gamma * pen, "task": task, "penalty": pen}


def _predictor_terms(core: MJPModel, spec: TrainSpec, pruned, original, batch) -> dict[str, torch.Tensor]:
    """Stages 2-3, by `spec.design.supervision`: "cons" -> L_cons (the paper); "cons_fg" -> L_cons
    weighted by 1 + fg_weight x the foreground map (as "cons"); "heatmap" -> L_cons and the
    predictor's heatmap MSE ("heat", which replaces L_cons as stage 2's objective and is added to
    stage 3's); "distill" -> L_cons and distill_weight x the KL between the pruned and unpruned
    class outputs ("distill", added to L_cons in stage 2 and to stage 3's L). The foreground comes
    from the batch's ground truth: supervision only."""
    design = spec.design
    if design.supervision == "cons":
        return {"cons": consistency_loss(pruned.bev, original.bev)}
    if design.supervision == "distill":
        return {"cons": consistency_loss(pruned.bev, original.bev),
                "distill": design.distill_weight * distillation_loss(pruned.preds, original.preds)}
    if design.supervision == "cons_fg":
        height, width = pruned.bev.shape[-2:]
        fg = foreground_map(batch, spec.task, core.cfg, (width, height), design.radius_scale)
        return {"cons": weighted_consistency_loss(pruned.bev, original.bev, 1.0 + design.fg_weight * fg)}
    return {"cons": consistency_loss(pruned.bev, original.bev), "heat": _heatmap_term(core, spec, pruned.cell_scores, batch)}


def _heatmap_term(core: MJPModel, spec: TrainSpec, cell_scores, batch) -> torch.Tensor:
    """The predictor's heatmap MSE against the batch's ground-truth foreground (supervision only)."""
    height, width = cell_scores.shape[-2:]
    target = foreground_map(batch, spec.task, core.cfg, (width, height), spec.design.radius_scale)
    return heatmap_loss(cell_scores, target)


def _run_stage(
    core: MJPModel,
    stage: int,
    spec: TrainSpec,
    data: Sequence[Sample],
    dist: DistInfo,
    device: torch.device,
    on_event: EventFn,
    curve_eval: Callable[[int], None] | None = None,
    curve_points: Sequence[int] = (),
    partial: Path | None = None,
    checkpoint_every_s: float = CHECKPOINT_EVERY_S,
    curve: list[dict[str, Any]] | None = None,
    owner: str = "",
) -> tuple[list[dict[str, float]], float]:
    """Train one stage and return its log history and training seconds (with `partial`, the
    seconds of the processes that trained it before this one included); with `partial`, resume
    from it if it exists and save it (atomically)
    every `checkpoint_every_s` seconds of training, so a killed stage loses at most that much.
    `owner` names what the stage trains (the anchor's key for stage 1, which every run of the same
    task, preset and seed shares; the run's spec key otherwise): a partial of another is refused.

    The partial checkpoint holds everything the next step depends on: weights and BN statistics,
    optimizer moments, the step, the data order and its generator, torch's RNG (the soft top-k
    noise), the logging accumulators and history, and the stage-1 learning curve so far; so a
    resumed stage ends with exactly the weights of an uninterrupted one."""
    cfg = spec.preset.train
    iters = stage_iterations(spec, stage)
    if cfg.batch_size % dist.world_size:
        raise InputError(f"batch_size: {cfg.batch_size} is not divisible by the {dist.world_size} processes")
    _set_trainable(core, stage)
    params = [p for p in core.parameters() if p.requires_grad]
    model: nn.Module = core
    if dist.enabled:
        model = nn.parallel.DistributedDataParallel(core, find_unused_parameters=True)
    optimizer = make_optimizer(params, cfg)
    rng = np.random.default_rng([spec.seed, stage])
    order: list[int] = []
    history: list[dict[str, float]] = []
    torch.manual_seed(spec.seed * 10 + stage)
    running: dict[str, float] = {}
    first, seconds_before = 0, 0.0
    if partial is not None and partial.exists():
        state = torch.load(partial, map_location="cpu", weights_only=False)
        if state.get("owner") != owner or state.get("stage") != stage:
            raise InputError(f"{partial}: a partial checkpoint of another run or stage; remove it to start the stage over")
        first, order, running, history = checkpoints.restore_loop_state(state, core, optimizer, rng)
        seconds_before = float(state.get("seconds", 0.0))  # partials before the record: time unknown, counted 0
        if curve is not None:
            curve[:] = state["curve"]
    on_event(StageEvent("start", stage, first, iters))
    t0 = time.perf_counter()
    last_save = t0
    stream = TrainingStream(data, cfg, spec.task)
    for step in range(first, iters):
        if len(order) < cfg.batch_size:
            order.extend(stream.epoch(rng))
        global_batch, order = order[: cfg.batch_size], order[cfg.batch_size :]
        samples = stream.samples(global_batch, rng, positions=shard_indices(list(range(len(global_batch))), dist))
        batch = collate(samples, spec.preset).to(device)
        lr = stage_lr(cfg, step, iters, finetuning=stage > 1)
        set_lr(optimizer, lr)
        losses = _stage_losses(model, core, stage, batch, spec)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP)
        optimizer.step()
        for k, v in losses.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        if (step + 1) % LOG_EVERY == 0 or step + 1 == iters:
            count = LOG_EVERY if (step + 1) % LOG_EVERY == 0 else (step + 1) % LOG_EVERY
            mean = {k: all_reduce_mean(v / count, dist) for k, v in running.items()}
            running = {}
            history.append({"step": step + 1, "lr": lr, **mean})
            rate = (step + 1 - first) / max(time.perf_counter() - t0, 1e-9)
            on_event(StageEvent("step", stage, step + 1, iters, mean, lr, rate))
        if curve_eval is not None and (step + 1) in curve_points:
            curve_eval(step + 1)
        if partial is not None and step + 1 < iters and time.perf_counter() - last_save >= checkpoint_every_s:
            if dist.is_main:
                checkpoints.atomic_save(checkpoints.loop_state(
                    core, optimizer, step + 1, order, rng, running, history,
                    owner=owner, stage=stage, curve=list(curve) if curve is not None else [],
                    seconds=seconds_before + time.perf_counter() - t0), partial)
            barrier(dist)
            last_save = time.perf_counter()
    broadcast_buffers(core, dist)
    return history, seconds_before + time.perf_counter() - t0


def train_mjp(
    spec: TrainSpec,
    run_dir: Path,
    anchors_root: Path,
    train_data: Sequence[Sample],
    val_data: Sequence[Sample],
    on_event: EventFn | None = None,
    dist: DistInfo | None = None,
    device: torch.device | str = "cpu",
    curve_points: int = 4,
    stop_after: int = 4,
    checkpoint_every_s: float = CHECKPOINT_EVERY_S,
) -> TrainResult:
    """Train (or resume) all four stages; return where the checkpoints are and what they score.

    A finished stage is never trained again: its checkpoint is loaded and the next stage starts.
    A stage in progress is saved every `checkpoint_every_s` seconds and resumed from there.
    `stop_after` ends after that stage (1 trains only the shared anchor).
    """
    # Same seed, same machine → same weights: with several intra-op threads, CPU scatter/index
    # reductions (sparse conv, LSS pooling, grid_sample backward) otherwise sum in a varying order
    # (measured: 25 tensors differed between two 2-thread runs; none with this switch).
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        return _train_mjp(spec, run_dir, anchors_root, train_data, val_data, on_event, dist, device, curve_points,
                          stop_after, checkpoint_every_s)
    finally:
        torch.use_deterministic_algorithms(was_deterministic)


def _train_mjp(
    spec: TrainSpec,
    run_dir: Path,
    anchors_root: Path,
    train_data: Sequence[Sample],
    val_data: Sequence[Sample],
    on_event: EventFn | None,
    dist: DistInfo | None,
    device: torch.device | str,
    curve_points: int,
    stop_after: int,
    checkpoint_every_s: float,
) -> TrainResult:
    on_event = on_event or (lambda _e: None)
    dist = dist or DistInfo()
    device = torch.device(device)
    start = time.perf_counter()
    run_dir = Path(run_dir)
    anchor = checkpoints.anchor_path(Path(anchors_root), spec.preset, spec.task, spec.seed)
    model = build_model(spec).to(device)
    stages_run: list[int] = []
    skipped: list[int] = []
    curve: list[dict[str, Any]] = []
    anchor_eval: dict[str, Any] | None = None
    final_eval: dict[str, Any] | None = None
    stage_seconds: dict[int, float | None] = {}

    # ---- stage 1: the shared anchor, trained by one process at a time: another that needs it
    # meanwhile waits for it, then loads it (torchrun's ranks train it together instead)
    with ExitStack() as turn:
        if not anchor.exists() and not dist.enabled:
            turn.enter_context(exclusive(anchor.parent, on_wait=lambda holder: on_event(StageEvent("wait", 1, note=holder))))
        if anchor.exists():
            blob = load_anchor(model, anchor)
            anchor_eval, curve = blob.get("eval"), blob.get("learning_curve", [])
            stage_seconds[1] = blob.get("seconds")
            skipped.append(1)
            on_event(StageEvent("skip", 1))
        else:
            iters = spec.preset.train.stage_iters[0]
            points = sorted({max(1, round(iters * (k + 1) / curve_points)) for k in range(curve_points)})

            def curve_eval(step: int) -> None:
                report = evaluate_model(model, val_data, mode="off", device=device)
                curve.append({"step": step, "metrics": report.metrics})
                on_event(StageEvent("eval", 1, step, iters, metrics=report.metrics))
                model.train()
                _set_trainable(model, 1)

            partial = checkpoints.partial_path(anchor)
            history, stage_seconds[1] = _run_stage(model, 1, spec, train_data, dist, device, on_event, curve_eval, points,
                                                   partial=partial, checkpoint_every_s=checkpoint_every_s, curve=curve,
                                                   owner=checkpoints.anchor_key(spec.preset, spec.task, spec.seed))
            anchor_eval = curve[-1]["metrics"] if curve else evaluate_model(model, val_data, mode="off", device=device).metrics
            if dist.is_main:
                checkpoints.atomic_save(
                    {"model": _anchor_state(model), "stage": 1, "history": history, "eval": anchor_eval,
                     "learning_curve": curve, "seconds": stage_seconds[1],
                     "spec": {"task": spec.task, "seed": spec.seed, "preset": spec.preset.name}},
                    anchor,
                )
                partial.unlink(missing_ok=True)
            barrier(dist)
            stages_run.append(1)
            on_event(StageEvent("done", 1, metrics=anchor_eval))
    if stop_after <= 1:
        return TrainResult(run_dir, anchor, stages_run, skipped, anchor_eval, None, curve, time.perf_counter() - start, model,
                           stage_seconds)

    # ---- stages 2..4: per run folder
    done = max((k for k in (2, 3, 4) if checkpoints.stage_path(run_dir, k).exists()), default=1)
    if done > 1:
        blob = torch.load(checkpoints.stage_path(run_dir, done), map_location="cpu", weights_only=False)
        if blob.get("spec_key") != spec.key:
            raise InputError(f"{run_dir}: holds checkpoints of another run (spec {blob.get('spec_key')}, this is {spec.key})")
        model.load_state_dict(blob["model"])
        final_eval = blob.get("eval")
        # Each stage's checkpoint carries the seconds of the stages before it, so the last one has all.
        known = {int(k): v for k, v in blob.get("stage_seconds", {}).items()}
        stage_seconds.update({k: known.get(k) for k in range(2, done + 1) if in_schedule(spec, k)})
        skipped.extend(range(2, done + 1))
        for k in range(2, done + 1):
            on_event(StageEvent("skip", k))
    for stage in range(done + 1, min(stop_after, 4) + 1):
        if not in_schedule(spec, stage):
            continue  # Ada3D's schedule has no stage 3
        partial = checkpoints.partial_path(checkpoints.stage_path(run_dir, stage))
        history, stage_seconds[stage] = _run_stage(model, stage, spec, train_data, dist, device, on_event,
                                                   partial=partial, checkpoint_every_s=checkpoint_every_s, owner=spec.key)
        blob = {"model": model.state_dict(), "stage": stage, "history": history, "spec": spec.to_dict(), "spec_key": spec.key,
                "stage_seconds": {k: v for k, v in stage_seconds.items() if k > 1}}
        if stage == 4:
            report = evaluate_model(model, val_data, ratio=spec.ratio, mode="hard", selection=spec.selection, device=device)
            final_eval = _report_dict(report)
            blob["eval"] = final_eval
        if dist.is_main:
            checkpoints.atomic_save(blob, checkpoints.stage_path(run_dir, stage))
            partial.unlink(missing_ok=True)
        barrier(dist)
        stages_run.append(stage)
        on_event(StageEvent("done", stage, metrics=None if stage < 4 else final_eval))
    return TrainResult(run_dir, anchor, stages_run, skipped, anchor_eval, final_eval, curve, time.perf_counter() - start, model,
                       stage_seconds)
