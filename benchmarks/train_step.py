"""Benchmark: one small-preset training step, profiled, and timed against an older revision.

The step is the trainer's own (`_stage_losses`, backward, gradient clipping, AdamW): stage 1
(the anchor: the whole model but the predictor, nothing pruned) and stage 3 (a pruned point:
an unpruned no-grad forward for the consistency target, then the soft-pruned forward and the
backward through predictor and backbones), det, batch 2 (the small preset's), one thread (`--threads` for the profile), on
synthetic scenes rendered once up front.

Printed for the current tree, per stage, medians over the timed steps:
* data (collate), forward + losses, backward, optimizer (clip + step), and the whole step;
* forward per top-level module (hooks), voxelization and kernel-map construction inside them;
* backward per module: the time from the moment the gradient reaches a module's output until
  it reaches the next module's (the engine walks the graph backwards, so this attributes each
  stretch of the backward pass to the module it is in; camera and LiDAR branches may interleave).

With `--against REV` the same steps are timed on REV's tree (a git worktree, see `against.py`)
and the current one in alternating processes, and the speedups are printed (target >= 1.8x
against 9360381 for the det training step).

    .venv/bin/python benchmarks/train_step.py [--steps 6] [--stages 1,3] [--against 9360381 --rounds 3 [--curve 50]]

With `--curve N` the loss of N training steps from the same seed and scenes is also compared
between the two trees (the float32 path must give the same curve within float tolerance).
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sparse_speed import apply_runtime_settings  # noqa: E402

WARMUP = 2


def _setup(stage: int, samples: int = 4):
    """Model, optimizer and scenes for one stage (APIs that exist at every compared revision)."""
    from mjpbench.model.batch import collate
    from mjpbench.presets import SMALL
    from mjpbench.synth import generate_sample
    from mjpbench.train.schedule import make_optimizer
    from mjpbench.train.trainer import TrainSpec, _set_trainable, build_model

    spec = TrainSpec(SMALL, "det", ratio=0.5)
    model = build_model(spec)
    _set_trainable(model, stage)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = make_optimizer(params, SMALL.train)
    scenes = [generate_sample(SMALL, seed=0, index=i) for i in range(samples)]
    batches = [scenes[i : i + 2] for i in range(0, samples, 2)]
    return spec, model, params, optimizer, batches, (lambda group: collate(group, SMALL))


def loss_curve(stage: int, steps: int, grads_to: str | None = None) -> list[float]:
    """The total loss of each of `steps` training steps from the seeded initialisation (the same
    scenes in the same order on every tree), for comparing implementations' numerics; the first
    step's gradients are saved to `grads_to` (by parameter name)."""
    from mjpbench.train.trainer import GRAD_CLIP, _stage_losses

    torch.manual_seed(0)
    spec, model, params, optimizer, batches, collate = _setup(stage, samples=8)
    torch.manual_seed(1)  # the soft-pruning noise of stages 2-3 draws from here
    curve = []
    for i in range(steps):
        losses = _stage_losses(model, model, stage, collate(batches[i % len(batches)]), spec)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        if i == 0 and grads_to:
            torch.save({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}, grads_to)
        torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP)
        optimizer.step()
        curve.append(float(losses["total"].detach()))
    return curve


PHASES = ("data (collate)", "forward + losses", "backward", "optimizer (clip + step)", "step")


def _timed_step(stage, spec, model, params, optimizer, batch_group, collate) -> tuple[dict[str, float], tuple[float, float]]:
    """One trainer step (collate, `_stage_losses`, backward, clip, AdamW): ms per phase, and the
    clock at the start and end of the backward pass."""
    from mjpbench.train.trainer import GRAD_CLIP, _stage_losses

    t0 = time.perf_counter()
    batch = collate(batch_group)
    t1 = time.perf_counter()
    losses = _stage_losses(model, model, stage, batch, spec)
    t2 = time.perf_counter()
    optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    t3 = time.perf_counter()
    torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP)
    optimizer.step()
    t4 = time.perf_counter()
    phases = dict(zip(PHASES, (1e3 * (t1 - t0), 1e3 * (t2 - t1), 1e3 * (t3 - t2), 1e3 * (t4 - t3), 1e3 * (t4 - t0))))
    return phases, (t2, t3)


def time_steps(stage: int, steps: int) -> dict[str, float]:
    """Median ms of the step's phases over `steps` timed steps (after WARMUP)."""
    spec, model, params, optimizer, batches, collate = _setup(stage)
    phases: dict[str, list[float]] = collections.defaultdict(list)
    for i in range(WARMUP + steps):
        timed, _ = _timed_step(stage, spec, model, params, optimizer, batches[i % len(batches)], collate)
        if i >= WARMUP:
            for name, ms in timed.items():
                phases[name].append(ms)
    return {name: statistics.median(v) for name, v in phases.items()}


class _BackwardMark(torch.autograd.Function):
    """Identity whose backward notes when the gradient reached a module's output."""

    @staticmethod
    def forward(ctx, tensor, name, log):  # noqa: ANN001
        ctx.name, ctx.log = name, log
        return tensor.view_as(tensor)

    @staticmethod
    def backward(ctx, grad):  # noqa: ANN001
        ctx.log.append((time.perf_counter(), ctx.name))
        return grad, None, None


def _mark_outputs(value, name: str, log: list):
    if isinstance(value, torch.Tensor):
        return _BackwardMark.apply(value, name, log) if value.requires_grad else value
    if isinstance(value, (tuple, list)):
        return type(value)(_mark_outputs(v, name, log) for v in value)
    if isinstance(value, dict):
        return {k: _mark_outputs(v, name, log) for k, v in value.items()}
    return value  # other outputs (SparseFeatures of the parameter-free VFE) are not marked


def profile_steps(stage: int, steps: int) -> dict[str, dict[str, float]]:
    """Per-module forward and backward medians (ms) plus the step's phases."""
    import mjpbench.model.lidar.sparse_conv as sparse_conv
    from mjpbench.model.mjp_model import MJPModel

    spec, model, params, optimizer, batches, collate = _setup(stage)
    forward: dict[str, float] = collections.defaultdict(float)
    marks: list[tuple[float, str]] = []
    starts: dict[str, float] = {}

    def before(name):
        def hook(_module, _args):
            starts[name] = time.perf_counter()
        return hook

    def after(name):
        def hook(_module, _args, output):
            forward[name] += time.perf_counter() - starts[name]
            return _mark_outputs(output, name, marks)
        return hook

    for name, module in model.named_children():
        module.register_forward_pre_hook(before(name))
        module.register_forward_hook(after(name))
    timed_calls: dict[str, float] = collections.defaultdict(float)
    originals = {}

    def timed(owner, attr, label):
        original = getattr(owner, attr)
        originals[(owner, attr)] = original

        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                timed_calls[label] += time.perf_counter() - t
        setattr(owner, attr, wrapper)

    timed(sparse_conv, "build_submanifold_map", "kernel maps (in sparse_encoder)")
    timed(sparse_conv, "build_strided_map", "kernel maps (in sparse_encoder)")
    timed(MJPModel, "voxelize", "voxelization")
    timed(MJPModel, "loss", "losses")
    per_step: dict[str, list[float]] = collections.defaultdict(list)
    try:
        for i in range(WARMUP + steps):
            forward.clear()
            timed_calls.clear()
            marks.clear()
            timed, (t2, t3) = _timed_step(stage, spec, model, params, optimizer, batches[i % len(batches)], collate)
            if i < WARMUP:
                continue
            for name, ms in timed.items():
                per_step["phase: " + name].append(ms)
            for name, dt in forward.items():
                per_step["forward: " + name].append(dt * 1e3)
            for name, dt in timed_calls.items():
                per_step["inside: " + name].append(dt * 1e3)
            backward: dict[str, float] = collections.defaultdict(float)
            first: dict[str, float] = {}
            for when, name in marks:
                first.setdefault(name, when)
            order = sorted(first.items(), key=lambda item: item[1])
            for (name, when), nxt in zip(order, [*order[1:], (None, t3)]):
                backward[name] += nxt[1] - when
            backward["(before the first module: losses)"] = (order[0][1] if order else t3) - t2
            for name, dt in backward.items():
                per_step["backward: " + name].append(dt * 1e3)
    finally:
        for (owner, attr), original in originals.items():
            setattr(owner, attr, original)
    return {"stage": {"value": stage}, **{k: {"median": statistics.median(v)} for k, v in per_step.items()}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--stages", default="1,3", help="comma-separated training stages to time (1-4)")
    parser.add_argument("--against", default=None, help="git revision to time side by side (e.g. 9360381)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating old/new processes with --against")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for the profile (the comparison uses 1)")
    parser.add_argument("--default-allocator", action="store_true",
                        help="skip the CLI's allocator setting (mjpbench.runtime) for the profile")
    parser.add_argument("--curve", type=int, default=0, metavar="N",
                        help="with --against: also compare the loss of N training steps (float32) per stage")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--worker-curve", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--grads-to", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    try:
        stages = [int(s) for s in args.stages.split(",")]
        if not stages or any(s not in (1, 2, 3, 4) for s in stages):
            raise ValueError
    except ValueError:
        print(f"error: --stages: expected numbers from 1 to 4 separated by commas, got {args.stages!r}", file=sys.stderr)
        return 2
    torch.set_num_threads(1 if args.worker or args.worker_curve else max(1, args.threads))
    if not args.default_allocator:
        apply_runtime_settings()
    if args.worker:
        print(json.dumps({str(s): time_steps(s, args.steps) for s in stages}))
        return 0
    if args.worker_curve:
        print(json.dumps({str(s): loss_curve(s, args.curve, f"{args.grads_to}-stage{s}.pt") for s in stages}))
        return 0
    from against import check_against

    if not check_against(args.against):
        return 2
    for stage in stages:
        prof = profile_steps(stage, args.steps)
        print(f"== training step profile: small preset, det, batch 2, stage {stage}, {torch.get_num_threads()} thread(s), "
              f"median of {args.steps} steps (ms) ==")
        for key, value in prof.items():
            if key != "stage":
                print(f"   {key:<52} {value['median']:8.1f}")
    if args.against is not None:
        from against import compare_revisions

        runs = compare_revisions(args.against, __file__,
                                 ["--worker", "--steps", str(args.steps), "--stages", args.stages], args.rounds)
        print(f"== against {args.against}: {args.rounds} alternating rounds of {args.steps} steps, "
              "median of round medians (ms) ==")
        for stage in stages:
            for phase in ("forward + losses", "backward", "step"):
                old = statistics.median(r[str(stage)][phase] for r in runs[args.against])
                new = statistics.median(r[str(stage)][phase] for r in runs["current"])
                print(f"stage {stage} {phase:<17} {args.against}: {old:8.1f}  current: {new:8.1f}  speedup {old / new:.2f}x")
        if args.curve > 0:
            from against import REPO, run_worker, worktree

            with tempfile.TemporaryDirectory() as tmp, worktree(args.against) as old_tree:
                curves = {}
                for tree, src, prefix in ((args.against, old_tree / "src", "old"), ("current", REPO / "src", "new")):
                    worker = ["--worker-curve", "--curve", str(args.curve), "--stages", args.stages,
                              "--grads-to", str(Path(tmp) / prefix)]
                    curves[tree] = [run_worker(src, __file__, worker)]
                grad_error = {}
                for stage in stages:
                    old_g = torch.load(Path(tmp) / f"old-stage{stage}.pt")
                    new_g = torch.load(Path(tmp) / f"new-stage{stage}.pt")
                    # (a bias followed by BatchNorm has a zero gradient up to rounding: left out)
                    grad_error[stage] = max(
                        float((new_g[n] - g).norm() / g.norm()) for n, g in old_g.items() if float(g.norm()) > 1e-3
                    )
            for stage in stages:
                print(f"stage {stage} first-step gradients: largest relative L2 difference of a parameter's gradient "
                      f"{grad_error[stage]:.1e} (float32 rounding through batch-statistics BN; see sparse_speed.py)")
                old_curve, new_curve = curves[args.against][0][str(stage)], curves["current"][0][str(stage)]
                rel = [abs(a - b) / max(abs(a), 1e-12) for a, b in zip(old_curve, new_curve)]
                print(f"stage {stage} loss over {args.curve} steps: {args.against} {old_curve[0]:.6g} -> {old_curve[-1]:.6g}, "
                      f"current {new_curve[0]:.6g} -> {new_curve[-1]:.6g}")
                print(f"   relative difference: first step (no update yet) {rel[0]:.1e}, largest {max(rel):.1e}, "
                      f"last {rel[-1]:.1e}; per step: " + " ".join(f"{r:.0e}" for r in rel))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
