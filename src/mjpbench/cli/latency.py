"""`mjpbench latency`: every finished run's model timed again, interleaved, in one process on one
thread, and the results written into the rows (see `mjpbench.measure.interleaved`)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from mjpbench.cli import app
from mjpbench.cli.progress import output_console, print_table
from mjpbench.cli.sweep import DEFAULT_STORE, DEFAULT_WORK


@app.command("latency")
def latency_cli(
    store: Path = typer.Option(DEFAULT_STORE, "--store", help="Results store whose finished runs to time."),
    work: Path = typer.Option(DEFAULT_WORK, "--work", help="The sweep's work folder (holds runs/<run_id>/final_model.pt and anchors/)."),
    repeats: int = typer.Option(20, "--repeats", help="Timed rounds; each runs one forward of every model."),
    warmup: int = typer.Option(2, "--warmup", help="Untimed rounds first."),
    samples: int = typer.Option(2, "--samples", help="Held-out samples the rounds cycle through (the same for every model of a preset and seed)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the per-round shuffled order."),
) -> None:
    """Time every finished run's model interleaved on one thread; the report's latency comes from it."""
    from mjpbench.measure.interleaved import interleaved_pass, record_pass

    output_console(stderr=True).print(f"latency: timing the finished runs of {store} ({warmup} + {repeats} rounds, one thread)")
    result = interleaved_pass(store, work, repeats=repeats, warmup=warmup, samples=samples, seed=seed)
    written = record_pass(store, result)

    console = output_console(soft_wrap=True)
    table = Table(title=f"latency pass {result.pass_id}: {len(result.runs)} runs interleaved, {result.repeats} rounds "
                        f"(+{result.warmup} warm-up), {result.samples} samples, {result.device}", title_justify="left")
    for col in ("run", "median ms", "p90 ms", "x anchor", "anchor"):
        table.add_column(col, justify="left" if col in ("run", "anchor") else "right")
    for run in result.runs:
        table.add_row(run.run_id, f"{run.median_ms:.1f}", f"{run.p90_ms:.1f}",
                      "-" if run.ratio is None else f"{run.ratio:.3f}", run.anchor or "no anchor checkpoint")
    for anchor in result.anchors:
        table.add_row(f"(stage-1 anchor {anchor.name})", f"{anchor.median_ms:.1f}", f"{anchor.p90_ms:.1f}", "1.000",
                      anchor.name)
    print_table(console, table)
    if result.missing:
        console.print(f"no saved model (not timed, rows left alone): {', '.join(result.missing)}")
    console.print(f"{written} rows updated in {store}")
