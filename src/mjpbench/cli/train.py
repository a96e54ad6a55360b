"""`mjpbench train`: the four-stage MJP training of one (task, preset, ratio, views, seed) point.

Runs in one process, or data-parallel under torchrun:
`torchrun --nproc-per-node N -m mjpbench train ...` (gloo on CPU, nccl on GPU).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from mjpbench.cli import app
from mjpbench.cli.progress import Reporter, hms, output_console
from mjpbench.errors import InputError

DEFAULT_ANCHORS = Path("runs/anchors")
DEFAULT_CACHE = Path("runs/cache")


def parse_iters(text: str | None) -> tuple[int, int, int, int] | None:
    """`--iters 600,150,150,150` → a 4-tuple of non-negative ints."""
    if text is None:
        return None
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--iters: expected four comma-separated integers, got {text!r}") from None
    if len(values) != 4 or any(v < 1 for v in values):
        raise InputError(f"--iters: expected four positive integers (stages 1..4), got {text!r}")
    return values  # type: ignore[return-value]


def open_datasets(preset, seed: int, data: Path | None, val_data: Path | None, cache: Path | None):
    """(train, val) datasets: the synthetic world's splits, or dataroots."""
    from mjpbench.data.dataset import SceneDataset

    if data is not None:
        train = SceneDataset.from_dataroot(data, preset, split="train")
        val = SceneDataset.from_dataroot(val_data or data, preset, split="val")
        return train, val
    if val_data is not None:
        raise InputError("--val-data: needs --data as well")
    train = SceneDataset.synthetic(preset, seed, "train", preset.train.train_samples, cache_dir=cache)
    val = SceneDataset.synthetic(preset, seed, "val", preset.train.val_samples, cache_dir=cache)
    return train, val


def warm(datasets, console: Console, show: bool, since: float | None = None) -> None:
    """Render (and cache) every sample once up front, so training steps time the model only; in
    as many processes as torch has threads (the cores the training will use would idle otherwise)."""
    import torch

    from mjpbench.data.dataset import render_into_cache

    total = sum(len(d) for d in datasets)
    with Reporter(console, TextColumn("scenes"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  show=show, transient=True, since=since) as reporter:
        advance = reporter.count("scenes", total)
        render_into_cache(list(datasets), torch.get_num_threads(), advance)


@app.command("train")
def train(
    task: str = typer.Option("det", "--task", help="det or seg."),
    preset: str = typer.Option("small", "--preset", "-p", help="Preset name (small, small-v1, paper, tiny)."),
    ratio: float = typer.Option(0.5, "--ratio", "-r", help="Input drop ratio r in [0, 1)."),
    views: int = typer.Option(1, "--views", help="Camera views the predictor sees (1..6)."),
    out: Path = typer.Option(..., "--out", "-o", help="Run folder for the stage 2-4 checkpoints and run.json."),
    seed: int = typer.Option(0, "--seed", "-s", help="Seed for weights, data order and the synthetic world."),
    selection: str = typer.Option("topk", "--selection", help="topk (exact ratio) or threshold (0.5, as the paper)."),
    soft_scores: str = typer.Option("raw", "--soft-scores",
                                    help="raw or standardized: cell logits in the soft top-k relaxation (stages 2-3)."),
    method: str = typer.Option("mjp", "--method", help="MJP method: mjp (the paper), mjp_std or an MJP design variant "
                               "(mjp_lidar, mjp_heatmap, ...; `mjpbench methods`)."),
    anchors: Path = typer.Option(DEFAULT_ANCHORS, "--anchors", help="Content-addressed store of stage-1 anchors."),
    cache: Path = typer.Option(DEFAULT_CACHE, "--cache", help="Cache of rendered synthetic samples."),
    data: Path = typer.Option(None, "--data", help="Train on a nuScenes-format dataroot instead of synthetic scenes."),
    val_data: Path = typer.Option(None, "--val-data", help="Dataroot to validate on (default: --data)."),
    iters: str = typer.Option(None, "--iters", help="Override the preset's iterations per stage: a,b,c,d."),
    stop_after: int = typer.Option(4, "--stop-after", help="Stop after this stage (1 = the shared anchor only)."),
    curve_points: int = typer.Option(4, "--curve-points",
                                     help="Evaluations along stage 1 (its learning curve), evenly spaced."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as one JSON object."),
) -> None:
    """Train MJP in the paper's four stages, resuming from the last finished stage."""
    from dataclasses import replace

    import torch

    from mjpbench.methods.registry import mjp_variant
    from mjpbench.presets import get_preset
    from mjpbench.train.distributed import device_for, init_distributed
    from mjpbench.train.trainer import TrainSpec, train_mjp

    chosen = get_preset(preset)
    stage_iters = parse_iters(iters)
    if stage_iters is not None:
        chosen = replace(chosen, train=replace(chosen.train, stage_iters=stage_iters))
    if not 1 <= stop_after <= 4:
        raise InputError(f"--stop-after: must be 1..4, got {stop_after}")
    if curve_points < 1:
        raise InputError(f"--curve-points: must be at least 1, got {curve_points}")
    variant = mjp_variant(method)
    spec = TrainSpec(preset=chosen, task=task, ratio=ratio, views=views, seed=seed, selection=selection,
                     soft_scores=soft_scores if soft_scores != "raw" else variant.soft_scores, design=variant.design)
    started = time.monotonic()
    dist = init_distributed()
    device = device_for(dist)
    console = Console(stderr=True)
    show = dist.is_main and not json_out
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    # On a terminal, a bar per stage; in a log (file, pipe, CI), plain lines (`mjpbench.cli.progress`).
    reporter = Reporter(console, *columns, show=show, since=started)
    reporter.log(f"train {task} preset {chosen.name} r={ratio} views={views} seed={seed}: stages 1..{stop_after}, "
                 f"iterations {','.join(map(str, chosen.train.stage_iters))}, run folder {out}")
    train_set, val_set = open_datasets(chosen, seed, data, val_data, cache)
    if dist.is_main:
        warm((train_set, val_set), console, show, since=started)
    torch.manual_seed(seed)

    with reporter:
        result = train_mjp(spec, out, anchors, train_set, val_set, on_event=reporter.stage_event, dist=dist,
                           device=device, stop_after=stop_after, curve_points=curve_points)
        reporter.log(f"train finished in {hms(result.seconds)}: stages run {result.stages_run}, "
                     f"skipped {result.stages_skipped}")

    summary = {
        "run_dir": str(result.run_dir),
        "anchor": str(result.anchor),
        "stages_run": result.stages_run,
        "stages_skipped": result.stages_skipped,
        "anchor_eval": result.anchor_eval,
        "final_eval": result.final_eval,
        "learning_curve": result.learning_curve,
        "seconds": round(result.seconds, 1),
        # per stage, over every process that trained part of it (a stage resumed from its partial)
        "stage_seconds": {str(k): None if v is None else round(v, 1) for k, v in sorted(result.stage_seconds.items())},
        "spec": spec.to_dict(),
    }
    if not dist.is_main:
        return
    from mjpbench.fileio import atomic_write_text, json_ready

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "run.json", json.dumps(json_ready(summary), indent=1))
    if json_out:
        typer.echo(json.dumps(json_ready(summary)))
        return
    stdout = output_console()
    key = "mAP" if task == "det" else "mIoU"
    if result.anchor_eval is not None:
        stdout.print(f"anchor (stage 1, r=0): val {key} = {result.anchor_eval[key]:.4f}")
    if result.final_eval is not None:
        drop = result.final_eval["drop"]
        stdout.print(
            f"MJP (stage 4, r={ratio}): val {key} = {result.final_eval['metrics'][key]:.4f}; realized drop "
            f"voxels {drop['voxels']:.3f}, points {drop['points']:.3f}, tokens {drop['tokens']:.3f}"
        )
    stdout.print(f"stages run {result.stages_run}, skipped {result.stages_skipped}, {result.seconds:.0f} s; checkpoints in {out}")
