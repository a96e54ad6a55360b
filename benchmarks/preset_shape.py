"""Exploration (issue #13 item 4): variants of the small preset shaped like the paper's model.

At paper scale the camera backbone (DeiT) is ~85 % of the anchor's MACs, so pruning half of the
camera tokens and LiDAR voxels saves ~46 % at r = 0.5. The small preset is dense-side heavy
(camera backbone 6 %), so the same r saves far less. This script defines candidate variants of
SMALL with `dataclasses.replace` (nothing is registered in `mjpbench.presets`) and prints, for
each:

* GMACs (fvcore, the `mjpbench measure` counter) of the anchor (r = 0, mode "off", no predictor)
  and of r = 0.5 (inference path, predictor included), det and seg, and the saving;
* per-module shares of the det and seg anchors' MACs, the camera tokens per view and parameters;
* the det training-step time, batch 2, one thread, stages 1 (the anchor) and 3 (soft-pruned,
  predictor trained), with the trainer's own step (`train_step._setup` / `_timed_step`). The
  candidates are built once and timed in alternating turns, round by round, so machine noise hits
  all alike; times are reported as ratios to the current SMALL measured in the same run (median
  over rounds of each round's median), beside the absolute medians, in process CPU time (the
  primary figure: with one thread it is the step's compute, little moved by other jobs sharing the
  cores) and in wall time.

    .venv/bin/python benchmarks/preset_shape.py [--rounds 4] [--steps 3] [--samples 2]
        [--only NAME,NAME] [--skip-timing] [--out results/speed/preset_shape.txt]

The model is untrained: MACs depend only on shapes and on how many units are kept (top-k keeps
exactly r of the voxels and tokens), so these counts are exact for any weights; accuracy (the
anchor targets) is *not* measured here and needs a training run per candidate.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import train_step  # noqa: E402  (benchmarks/train_step.py: the trainer's step, timed)
from sparse_speed import apply_runtime_settings  # noqa: E402

from mjpbench.fileio import atomic_write_text  # noqa: E402
from mjpbench.measure.flops import MODULE_NAMES  # noqa: E402
from mjpbench.measure.run import load_samples, measure_model  # noqa: E402
from mjpbench.presets import SMALL, Preset  # noqa: E402

RATIO = 0.5


def variant(name: str, sensors: dict | None = None, **model) -> Preset:
    """SMALL with some model (and sensor) fields replaced; the name only labels the output."""
    return replace(SMALL, name=name, sensors=replace(SMALL.sensors, **(sensors or {})),
                   model=replace(SMALL.model, **model))


# A cheaper dense side: fuser, SECOND and FPN at half width (a quarter of their MACs), the
# CenterPoint head's 36 branch convs at width 8. Grid, voxel and BEV sizes stay as SMALL's.
DENSE_LITE = dict(fused_channels=32, second_channels=(32, 64), fpn_channels=64, head_channels=8)
# A milder cut: 3/4 width, one 3x3 layer fewer in SECOND's stride-1 stage (the costlier one), head 12,
# seg head 24.
DENSE_MID = dict(fused_channels=48, second_channels=(48, 96), second_layers=(1, 2), fpn_channels=96,
                 head_channels=12, seg_head_channels=24)
# Finer camera tokens: patch 8 on the same 256x96 input, 12x32 = 384 tokens per view instead of
# 6x16 = 96 (the paper's 1408x512 / 16 gives 32x88 = 2816), rendering cost unchanged.
P8 = dict(patch_size=8, deit_depth=4, deit_heads=2)

CANDIDATES: dict[str, Preset] = {
    "small": SMALL,
    "lite": variant("lite", **DENSE_LITE),
    "d192x8+lite": variant("d192x8+lite", deit_dim=192, deit_depth=8, deit_heads=3, **DENSE_LITE),
    "d256x4+lite": variant("d256x4+lite", deit_dim=256, deit_depth=4, deit_heads=4, **DENSE_LITE),
    "d256x4+mid": variant("d256x4+mid", deit_dim=256, deit_depth=4, deit_heads=4, **DENSE_MID),
    "p8d96+lite": variant("p8d96+lite", deit_dim=96, **P8, **DENSE_LITE),
    "p8d96+mid": variant("p8d96+mid", deit_dim=96, **P8, **DENSE_MID),
}

DESCRIPTION = {
    "small": "current SMALL: patch 16 (6x16 tokens), DeiT 64 x 4, fused 64, SECOND (64,128)x(2,2), FPN 128, head 16",
    "lite": "SMALL's camera, dense side lite: fused 32, SECOND (32,64)x(2,2), FPN 64, head 8 (seg head 32)",
    "d192x8+lite": "patch 16, DeiT 192 x 8 (3 heads), dense lite",
    "d256x4+lite": "patch 16, DeiT 256 x 4 (4 heads of 64), dense lite",
    "d256x4+mid": "patch 16, DeiT 256 x 4 (4 heads of 64), dense mid",
    "p8d96+lite": "patch 8 (12x32 tokens), DeiT 96 x 4 (2 heads), dense lite",
    "p8d96+mid": "patch 8, DeiT 96 x 4, dense mid: fused 48, SECOND (48,96)x(1,2), FPN 96, head 12, seg head 24",
}

SHARE_MODULES = ("camera_backbone", "view_transform", "sparse_encoder", "fuser", "bev_encoder", "head")
SHORT = {"camera_backbone": "cam", "view_transform": "vt", "sparse_encoder": "sparse",
         "fuser": "fuser", "bev_encoder": "bev", "head": "head"}


def count(preset: Preset, samples: int) -> dict:
    """Anchor and r = 0.5 MACs per task, per-module anchor MACs, parameters."""
    loaded = load_samples(preset, samples)
    out = {}
    for task in ("det", "seg"):
        anchor = measure_model(preset, task, 0.0, loaded=loaded, latency=False)
        pruned = measure_model(preset, task, RATIO, loaded=loaded, latency=False)
        out[task] = {"anchor": anchor.flops.total / 1e9, "pruned": pruned.flops.total / 1e9,
                     "by_module": {m: anchor.flops.by_module.get(m, 0.0) / 1e9 for m in (*MODULE_NAMES, "other")},
                     "predictor": pruned.flops.by_module.get("predictor", 0.0) / 1e9,
                     "params": anchor.params["total"], "drop": pruned.drop}
    return out


@contextmanager
def as_small(preset: Preset) -> Iterator[None]:
    """`train_step._setup` builds the step for `mjpbench.presets.SMALL` (read when it runs):
    point that name at `preset` meanwhile, so the timed step is the trainer's own, unchanged."""
    import mjpbench.presets as presets

    saved = presets.SMALL
    presets.SMALL = preset
    try:
        yield
    finally:
        presets.SMALL = saved


def time_candidates(names: list[str], stages: list[int], rounds: int, steps: int) -> dict:
    """{clock: {stage: {name: [round medians of the step ms]}}} for the process CPU time ("cpu",
    what one thread computes, robust when other jobs share the cores) and wall time; every candidate's model, optimizer and
    scenes are built once, then each round times `steps` steps of each candidate in turn (after
    one untimed step), the order rotating from round to round."""
    setups = {}
    for stage in stages:
        for name in names:
            with as_small(CANDIDATES[name]):
                setup = train_step._setup(stage)
            for i in range(train_step.WARMUP):
                train_step._timed_step(stage, *setup[:4], setup[4][i % len(setup[4])], setup[5])
            setups[stage, name] = setup
    medians = {clock: {s: collections.defaultdict(list) for s in stages} for clock in ("cpu", "wall")}
    counter = collections.Counter()
    for r in range(rounds):
        order = names[r % len(names):] + names[: r % len(names)]
        for stage in stages:
            for name in order:
                spec, model, params, optimizer, batches, collate = setups[stage, name]
                wall, cpu = [], []
                for i in range(1 + steps):
                    k = counter[stage, name]
                    counter[stage, name] += 1
                    c0 = time.process_time()
                    phases, _ = train_step._timed_step(stage, spec, model, params, optimizer, batches[k % len(batches)], collate)
                    if i > 0:
                        wall.append(phases["step"])
                        cpu.append(1e3 * (time.process_time() - c0))
                medians["wall"][stage][name].append(statistics.median(wall))
                medians["cpu"][stage][name].append(statistics.median(cpu))
        print(f"   (timing round {r + 1}/{rounds} done)", file=sys.stderr, flush=True)
    return medians


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=3, help="timed steps per candidate per round")
    parser.add_argument("--stages", default="1,3")
    parser.add_argument("--samples", type=int, default=2, help="synthetic samples the MACs average over")
    parser.add_argument("--only", default="", help="comma-separated candidate names (small is always kept)")
    parser.add_argument("--skip-timing", action="store_true")
    parser.add_argument("--out", type=Path, default=None, help="also write the printed text here")
    args = parser.parse_args()
    names = list(CANDIDATES)
    if args.only:
        wanted = {n.strip() for n in args.only.split(",")} | {"small"}
        unknown = wanted - set(CANDIDATES)
        if unknown:
            print(f"error: --only: unknown candidates {sorted(unknown)} (choose from {', '.join(CANDIDATES)})", file=sys.stderr)
            return 2
        names = [n for n in names if n in wanted]
    stages = [int(s) for s in args.stages.split(",")]
    torch.set_num_threads(1)
    apply_runtime_settings()
    lines: list[str] = []

    def emit(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    emit("command: .venv/bin/python benchmarks/preset_shape.py " + " ".join(sys.argv[1:]))
    emit(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); GMACs = fvcore MACs, mean of "
         f"{args.samples} synthetic samples; r = {RATIO} on the inference path (top-k, predictor on 1 view, "
         f"untrained); anchor = mode off (no predictor)")
    emit()
    emit("== candidates ==")
    for name in names:
        emit(f"   {name:<13} {DESCRIPTION[name]}")
    emit()
    t0 = time.perf_counter()
    counts = {name: count(CANDIDATES[name], args.samples) for name in names}
    emit(f"== GMACs (counting took {time.perf_counter() - t0:.0f} s) ==")
    head = (f"   {'candidate':<13} {'tok/view':>8} {'params':>7} | {'det r=0':>7} {'r=0.5':>6} {'saving':>6} | "
            f"{'seg r=0':>7} {'r=0.5':>6} {'saving':>6} | {'predictor':>9}")
    emit(head)
    for name in names:
        c, p = counts[name], CANDIDATES[name]
        tokens = (p.sensors.input_size[0] // p.model.patch_size) * (p.sensors.input_size[1] // p.model.patch_size)
        cells = []
        for task in ("det", "seg"):
            a, b = c[task]["anchor"], c[task]["pruned"]
            cells.append(f"{a:7.2f} {b:6.2f} {1 - b / a:6.1%}")
        emit(f"   {name:<13} {tokens:>8} {c['det']['params'] / 1e6:6.2f}M | {cells[0]} | {cells[1]} | {c['det']['predictor']:9.3f}")
    emit("   (realized drop at r = 0.5, det: " + ", ".join(
        f"{n} vox {counts[n]['det']['drop']['voxels']:.3f} tok {counts[n]['det']['drop']['tokens']:.3f}" for n in names) + ")")
    emit()
    for task in ("det", "seg"):
        emit(f"== {task} anchor: per-module share of the MACs (GMACs in brackets); largest module marked * ==")
        emit("   " + f"{'candidate':<13} " + " ".join(f"{SHORT[m]:>13}" for m in SHARE_MODULES))
        for name in names:
            by = counts[name][task]["by_module"]
            total = counts[name][task]["anchor"]
            largest = max(SHARE_MODULES, key=lambda m: by[m])
            emit("   " + f"{name:<13} " + " ".join(
                f"{('*' if m == largest else '') + f'{by[m] / total:.1%}':>6} ({by[m]:5.2f})" for m in SHARE_MODULES))
        emit()
    if args.skip_timing:
        return _write(args.out, lines)
    t0 = time.perf_counter()
    medians = time_candidates(names, stages, args.rounds, args.steps)
    took = time.perf_counter() - t0
    for clock, label in (("cpu", "process CPU time (primary: one thread, robust to other jobs on the cores)"),
                         ("wall", "wall time (as train_step.py reports; inflated by other jobs)")):
        timed = medians[clock]
        emit(f"== det training step, batch 2, 1 thread, {label}: {args.rounds} alternating rounds x {args.steps} "
             f"timed steps (after 1 untimed) per candidate, median over rounds of round medians (timing took {took:.0f} s) ==")
        emit("   ratio = the candidate's round median / current SMALL's in the same round, median over rounds; "
             "4-stage proxy = (600 x stage 1 + 450 x stage 3) / the same for SMALL (stage_iters 600/150/150/150, "
             "stages 2 and 4 costed as stage 3)")
        emit("   " + f"{'candidate':<13} " + " ".join(f"{f'stage {s} ms':>11} {'ratio':>6}" for s in stages)
             + (f" {'4-stage proxy':>13}" if stages == [1, 3] else ""))
        for name in names:
            cells = []
            for s in stages:
                ms = statistics.median(timed[s][name])
                ratio = statistics.median(a / b for a, b in zip(timed[s][name], timed[s]["small"]))
                cells.append(f"{ms:11.0f} {ratio:6.2f}")
            line = "   " + f"{name:<13} " + " ".join(cells)
            if stages == [1, 3]:
                def proxy(n: str, timed=timed) -> float:
                    return 600 * statistics.median(timed[1][n]) + 450 * statistics.median(timed[3][n])
                line += f" {proxy(name) / proxy('small'):13.2f}"
            emit(line)
        emit("   round medians (ms): " + "; ".join(
            f"stage {s} {n} " + "/".join(f"{v:.0f}" for v in timed[s][n]) for s in stages for n in names))
        emit()
    return _write(args.out, lines)


def _write(out: Path | None, lines: list[str]) -> int:
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
