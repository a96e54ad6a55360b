"""`mjpbench scenes realism`: the synthetic world's sweep statistics beside the real sample's.

A thin layer over `mjpbench.synth.realism`: it generates N synthetic samples, computes the same
statistics on the real nuScenes keyframe, and prints one Rich table (metric, synthetic mean,
real, ratio, within tolerance) plus the generation speed.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from mjpbench.cli.progress import output_console, print_table
from mjpbench.cli.scenes import scenes_app
from mjpbench.errors import InputError

# shared/ sits beside the repository clone (CI and this machine lay it out the same way).
DEFAULT_REAL = Path(__file__).resolve().parents[3].parent / "shared" / "nuscenes-sample"

_INTEGER_METRICS = {"points", "nonempty_voxels", "points_beyond_1m"}
_SHARE_METRICS = {"ground_share", "in_box_share", "near_share", "ground_share_beyond_1m", "in_box_share_beyond_1m"}


def _format(metric: str, value: float) -> str:
    if value != value:  # NaN
        return "-"
    if metric in _SHARE_METRICS:
        return f"{100 * value:.1f} %"
    if metric in _INTEGER_METRICS:
        return f"{value:,.0f}"
    return f"{value:.2f}"


@scenes_app.command("realism")
def realism(
    count: int = typer.Option(20, "--count", "-n", help="Synthetic samples to average over."),
    seed: int = typer.Option(0, "--seed", "-s", help="Synthetic set seed (samples 0..count-1)."),
    preset: str = typer.Option("small", "--preset", "-p", help="Preset name (small, small-v1, paper)."),
    real: Path | None = typer.Option(
        None, "--real", help="Real nuScenes dataroot (default: ../shared/nuscenes-sample beside the repository, if present)."
    ),
    tolerance: float = typer.Option(0.3, "--tolerance", help="Relative tolerance for the 'within' column."),
) -> None:
    """Compare synthetic sweep statistics with the real nuScenes sample (the realism yardstick)."""
    from mjpbench.presets import get_preset
    from mjpbench.synth.realism import compare, real_stats, synthetic_stats

    chosen = get_preset(preset)
    if count < 1:
        raise InputError(f"--count: must be at least 1, got {count}")
    if tolerance < 0:
        raise InputError(f"--tolerance: must be >= 0, got {tolerance}")
    if real is None:
        if not DEFAULT_REAL.is_dir():
            raise InputError(f"--real: no dataroot given and the default {DEFAULT_REAL} does not exist")
        real = DEFAULT_REAL
    real_figures = real_stats(real)
    synthetic, speed = synthetic_stats(chosen, seed, count)
    table = Table(
        title=f"Realism: mean of {count} synthetic samples (preset {chosen.name}, seed {seed}) vs the real sample",
        title_justify="left",
    )
    table.add_column("metric", no_wrap=True)
    for name in ("synthetic", "real", "ratio"):
        table.add_column(name, justify="right", no_wrap=True)
    table.add_column(f"±{100 * tolerance:.0f} %?", justify="center", no_wrap=True)
    for row in compare(synthetic, real_figures, tolerance):
        within = "-" if row["within"] is None else ("yes" if row["within"] else "no")
        ratio = "-" if row["ratio"] != row["ratio"] else f"{row['ratio']:.2f}"
        table.add_row(row["metric"], _format(row["metric"], row["synthetic"]), _format(row["metric"], row["real"]), ratio, within)
    console = output_console(soft_wrap=True)
    print_table(console, table)
    console.print(f"real sample: {real}")
    console.print(
        f"generation speed: {speed['samples_per_s']:.2f} samples/s (wall clock), "
        f"{speed['samples_per_cpu_s']:.2f} samples/s per CPU-second (one uncontended core)"
    )
