"""`mjpbench scenes ...`: make, inspect and picture scenes (synthetic or nuScenes)."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from mjpbench.cli import app
from mjpbench.cli.progress import Reporter, output_console, print_table
from mjpbench.errors import InputError

scenes_app = typer.Typer(help="Make, inspect and picture scenes (synthetic or nuScenes dataroots).", no_args_is_help=True)
app.add_typer(scenes_app, name="scenes")


def _console() -> Console:
    # Created per call so CliRunner's redirected stdout is the one written to; wide when not a
    # terminal, so tables keep their headers whole in logs.
    return output_console(soft_wrap=True)


def _counts_table(title: str, counts: dict[str, int], key: str = "class") -> Table:
    table = Table(title=title, title_justify="left")
    table.add_column(key)
    table.add_column("boxes", justify="right")
    for name, n in counts.items():
        table.add_row(name, str(n))
    table.add_row("total", str(sum(counts.values())), style="bold")
    return table


@scenes_app.command("make")
def make(
    out: Path = typer.Argument(..., help="Folder to create: a nuScenes v1.0 dataroot (must not exist unless --overwrite)."),
    count: int = typer.Option(..., "--count", "-n", help="Number of samples to generate."),
    seed: int = typer.Option(0, "--seed", "-s", help="World seed; sample i is generate_sample(preset, seed, i)."),
    preset: str = typer.Option("small", "--preset", "-p", help="Preset name (small, small-v1, paper)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace OUT once the new dataroot is complete."),
) -> None:
    """Generate synthetic samples and write them as a nuScenes v1.0 dataroot."""
    from mjpbench.data.nuscenes_writer import write_dataroot
    from mjpbench.presets import get_preset

    chosen = get_preset(preset)
    if count < 1:
        raise InputError(f"--count: must be at least 1, got {count}")
    # Imported here: the synthetic world is the heavy part and `scenes info/show` do not need it.
    from mjpbench.synth import generate_sample

    classes: Counter[str] = Counter()
    points: list[int] = []
    # A bar on a terminal; plain lines in a log (`mjpbench.cli.progress`).
    reporter = Reporter(Console(stderr=True), TextColumn("generating"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), transient=True)

    def produce() -> Iterator:
        advance = reporter.count("generating", count)  # here: once the writer has checked OUT
        for index in range(count):
            sample = generate_sample(chosen, seed, index)
            classes.update(sample.boxes.names)
            points.append(len(sample.points))
            yield sample
            advance()  # after the writer has stored the sample

    with reporter:
        written = write_dataroot(produce(), out, overwrite=overwrite)
    console = _console()
    console.print(f"wrote {written} samples to {out}  (preset {chosen.name}, seed {seed}, version v1.0-synthetic)")
    console.print(f"points per sample: mean {np.mean(points):,.0f}, min {min(points):,}, max {max(points):,}")
    print_table(console, _counts_table("boxes per class", dict(sorted(classes.items()))))


@scenes_app.command("show")
def show(
    dataroot: Path = typer.Argument(..., help="A nuScenes v1.0 dataroot (real or synthetic)."),
    index: int = typer.Option(0, "--index", "-k", help="Sample index (sample.json order)."),
    out: Path = typer.Option(..., "--out", "-o", help="PNG file to write."),
    version: str | None = typer.Option(None, "--version", help="Table folder, e.g. v1.0-mini (default: the only one)."),
    dpi: int = typer.Option(100, "--dpi", help="Resolution of the PNG."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="A trained run (folder or stage2-4 .pt): draw what its predictor prunes."),
    ratio: float = typer.Option(0.5, "--ratio", "-r", help="Drop ratio for --checkpoint (top-k per modality)."),
    threshold: bool = typer.Option(False, "--threshold", help="With --checkpoint: keep cells scoring >= 0.5 instead of top-k."),
) -> None:
    """Contact sheet of one sample: six cameras with boxes, LiDAR BEV with boxes, map layers.

    With --checkpoint: dropped tokens dimmed in each image, dropped LiDAR points grey, and the
    predictor's BEV score map as a fourth panel."""
    from mjpbench.data.nuscenes import load_sample, read_dataroot
    from mjpbench.viz.contact_sheet import contact_sheet

    if out.suffix.lower() != ".png":
        raise InputError(f"--out {out}: must end in .png")
    if not out.parent.is_dir():
        raise InputError(f"--out {out}: folder {out.parent} not found")
    if not 10 <= dpi <= 600:
        raise InputError(f"--dpi: must be within 10..600, got {dpi}")
    if checkpoint is not None:
        from mjpbench.model.keep import check_ratio

        check_ratio(ratio)
    sample = load_sample(read_dataroot(dataroot, version), index)
    title = f"{dataroot.name} #{index}: {sample.source} sample {sample.token} {sample.scene}"
    overlay: dict = {}
    if checkpoint is not None:
        from mjpbench.pruning_view import load_checkpoint_model, pruning_view

        view = pruning_view(load_checkpoint_model(checkpoint), sample, ratio, "threshold" if threshold else "topk")
        overlay = dict(token_keep=view.token_keep, token_extent=view.token_extent, point_keep=view.point_keep,
                       score_map=view.score_map, score_extent=view.score_extent)
        d = view.drop
        title += f"\n{checkpoint}: r={ratio} dropped voxels {d['voxels']:.2f}, points {d['points']:.2f}, tokens {d['tokens']:.2f}"
    figure = contact_sheet(sample, title=title, **overlay)
    # Atomic: a half-written PNG never appears under the requested name.
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}.png"
    try:
        figure.savefig(tmp, format="png", dpi=dpi)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    _console().print(f"wrote {out}  ({len(sample.boxes)} boxes, {len(sample.points):,} points)")


@scenes_app.command("info")
def info(
    dataroot: Path = typer.Argument(..., help="A nuScenes v1.0 dataroot (real or synthetic)."),
    version: str | None = typer.Option(None, "--version", help="Table folder, e.g. v1.0-mini (default: the only one)."),
    limit: int = typer.Option(20, "--limit", help="List at most this many samples (0: all)."),
) -> None:
    """Sample count, sample tokens and boxes per class of a dataroot (reads the tables only)."""
    from mjpbench.data.nuscenes import category_counts, class_counts, read_dataroot

    db = read_dataroot(dataroot, version)
    console = _console()
    console.print(f"dataroot {dataroot}  version {db.version}")
    console.print(f"samples: {len(db)}  scenes: {len(db.tables['scene'])}  annotations: {len(db.tables['sample_annotation'])}")
    samples = Table(title="samples", title_justify="left")
    samples.add_column("index", justify="right")
    samples.add_column("token", no_wrap=True, min_width=32)  # whole, so it can be copied
    samples.add_column("scene")
    samples.add_column("boxes", justify="right")
    tokens = list(db) if limit <= 0 else list(db)[:limit]
    for i, token in enumerate(tokens):
        record = db.tables["sample"][token]
        scene = db.tables["scene"].get(record.get("scene_token", ""), {}).get("name", "")
        samples.add_row(str(i), token, scene, str(len(db.annotations.get(token, []))))
    print_table(console, samples)
    if len(tokens) < len(db):
        console.print(f"... {len(db) - len(tokens)} more (use --limit 0 to list all)")
    print_table(console, _counts_table("boxes per detection class", class_counts(db)))
    print_table(console, _counts_table("boxes per category", category_counts(db), key="category"))
