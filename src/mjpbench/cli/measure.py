"""`mjpbench measure`: GFLOPs (MACs), parameters, realized drops and latency of the model."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from mjpbench.cli import app
from mjpbench.cli.progress import output_console, print_table
from mjpbench.measure.flops import MODULE_NAMES


def _console() -> Console:
    # Created per call so CliRunner's redirected stdout is the one written to (wide when not a terminal).
    return output_console(soft_wrap=True)


@app.command("measure")
def measure_cli(
    preset: str = typer.Option("small", "--preset", "-p", help="Preset name (small, small-v1, paper)."),
    task: str = typer.Option("det", "--task", "-t", help="det (CenterPoint) or seg (map segmentation)."),
    ratio: float = typer.Option(0.0, "--ratio", "-r", help="Input drop ratio r in [0, 1); 0 = the unpruned anchor."),
    samples: int = typer.Option(4, "--samples", "-n", help="Samples to average over."),
    data: Path | None = typer.Option(None, "--data", help="nuScenes dataroot (default: synthetic scenes)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
    counter: str = typer.Option("fvcore", "--counter", help="fvcore or torch (torch.utils.flop_counter, FLOPs / 2)."),
    repeats: int = typer.Option(10, "--repeats", help="Timed forward passes after warm-up (0 skips latency)."),
    warmup: int = typer.Option(2, "--warmup", help="Untimed forward passes first."),
    views: int = typer.Option(1, "--views", help="Camera views the predictor sees (1..6)."),
    threshold: bool = typer.Option(False, "--threshold", help="Keep units by the paper's 0.5 threshold instead of top-k to r."),
    seed: int = typer.Option(0, "--seed", help="Weight init and synthetic set seed."),
    device: str = typer.Option("cpu", "--device", help="torch device (cpu, cuda)."),
    method: str = typer.Option("mjp", "--method", help="MJP method whose model to build: mjp (the paper's predictor) "
                               "or an MJP design variant (mjp_lidar, mjp_heatmap, ...)."),
    checkpoint: Path | None = typer.Option(
        None, "--checkpoint", help="Measure a trained run (folder or stage2-4 .pt); its preset, task and views are used."
    ),
) -> None:
    """Measure GFLOPs (MACs, fvcore convention) per module, parameters, realized drops and latency."""
    from mjpbench.errors import InputError
    from mjpbench.measure.run import measure_model

    if repeats < 0:
        raise InputError(f"--repeats: must be >= 0, got {repeats}")
    from mjpbench.methods.registry import mjp_variant

    design = mjp_variant(method).design
    model = None
    if checkpoint is not None:
        from mjpbench.pruning_view import load_checkpoint_model

        # A trained predictor decides *which* units go; the architecture comes from the run.
        model = load_checkpoint_model(checkpoint)
        preset, task, views = model.preset.name, model.task, model.views
    result = measure_model(
        preset, task, ratio, samples, data, counter, max(repeats, 1), warmup, views, threshold, seed, repeats > 0, device,
        model=model, design=design,
    )
    if as_json:
        typer.echo(json.dumps({**result.to_dict(), "method": method}))
        return
    console = _console()
    console.print(
        f"preset {result.preset}  task {result.task}  ratio {result.ratio:g} ({result.selection}, mode {result.mode})  "
        f"views {result.views}  samples {result.num_samples} ({result.source})"
    )
    lat = result.latency
    table = Table(title=f"GFLOPs (MACs, {result.counter} convention{'' if result.counter == 'fvcore' else ', FLOPs / 2'})", title_justify="left")
    table.add_column("module")
    table.add_column("GFLOPs (MACs)", justify="right")
    table.add_column("params (M)", justify="right")
    if lat is not None:
        table.add_column("latency median (ms)", justify="right")
        table.add_column("p90 (ms)", justify="right")
    for name in (*MODULE_NAMES, "other"):
        row = [name, f"{result.flops.by_module.get(name, 0.0) / 1e9:.3f}", f"{result.params.get(name, 0) / 1e6:.3f}" if name != "other" else "-"]
        if lat is not None:
            row += [f"{lat.by_module_median_ms.get(name, 0.0):.1f}", f"{lat.by_module_p90_ms.get(name, 0.0):.1f}"]
        table.add_row(*row)
    total = ["total", f"{result.flops.total / 1e9:.3f}", f"{result.params['total'] / 1e6:.3f}"]
    if lat is not None:
        total += [f"{lat.median_ms:.1f}", f"{lat.p90_ms:.1f}"]
    table.add_row(*total, style="bold")
    print_table(console, table)
    unsupported = result.flops.unsupported_ops
    console.print("uncounted ops: " + (", ".join(f"{k} x{v}" for k, v in sorted(unsupported.items())) if unsupported else "none"))
    d = result.drop
    console.print(f"realized drop: voxels {d['voxels']:.4f}  points {d['points']:.4f}  tokens {d['tokens']:.4f}")
    if lat is not None:
        console.print(
            f"latency: median {lat.median_ms:.1f} ms, p90 {lat.p90_ms:.1f} ms over {lat.repeats} repeats "
            f"(warm-up {lat.warmup}), batch 1, device {lat.device}; voxelization included: "
            f"{'yes' if lat.includes_voxelization else 'no'}, predictor included: {'yes' if lat.includes_predictor else 'no'}"
        )
    for note in result.notes:
        console.print(f"note: {note}")
