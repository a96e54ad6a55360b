"""`mjpbench report`: the paper's tables and figures from a results store (see `mjpbench.report`)."""

from __future__ import annotations

import os
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from mjpbench.cli import app
from mjpbench.cli.progress import output_console, print_table
from mjpbench.errors import InputError


def _console() -> Console:
    # Created per call so CliRunner's redirected stdout is the one written to (wide when not a terminal).
    return output_console(soft_wrap=True)


def _check_out(out: Path) -> None:
    """The output folder exists (created) and is writable, before any file is written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"--out: cannot create {out} ({err.strerror or err})") from None
    if not out.is_dir() or not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"--out: {out} is not a writable folder")


@app.command("report")
def report_cli(
    store: Path = typer.Option(Path("results/store"), "--store", help="Results store folder (holds rows/*.json)."),
    out: Path = typer.Option(Path("results/report"), "--out", help="Folder for tables.md, tables.tex, main.tex, *.png."),
    latex: bool = typer.Option(False, "--latex", help="Write tables.tex (booktabs) and main.tex."),
    markdown: bool = typer.Option(False, "--markdown", help="Write tables.md."),
    figures: bool = typer.Option(False, "--figures", help="Write ratio.png, views.png, pareto.png."),
    with_paper: bool = typer.Option(False, "--with-paper", help="Add the paper's reported rows (nuScenes val), labelled."),
    preset: str | None = typer.Option(None, "--preset", "-p", help="Preset to report (default: the store's only preset)."),
    sweep: str | None = typer.Option(None, "--sweep", help="Only rows of this sweep (e.g. ratio, views, methods)."),
    readme: Path | None = typer.Option(None, "--readme", help="Also paste headline.md (Table III's det columns) "
                                       "between the headline marker lines of this file (the README)."),
    paper_scale: Path | None = typer.Option(None, "--paper-scale", help="Add the paper preset's GFLOPs and CPU latency "
                                            "from this file (benchmarks/paper_gflops.py's paper_gflops.json)."),
) -> None:
    """Tables I-III, the views table, the ratio / views / Pareto figures; all three formats unless
    --latex, --markdown or --figures picks some."""
    from mjpbench.fileio import atomic_write_bytes, read_json
    from mjpbench.report import report_outputs
    from mjpbench.report.paper_scale import paper_scale_table, parse_paper_scale
    from mjpbench.report.headline import HEADLINE_FILE, paste_headline
    from mjpbench.store import load_bootstraps, load_rows

    if not (latex or markdown or figures):
        latex = markdown = figures = True
    scale = None
    if paper_scale is not None:  # read and checked before anything is written
        scale = paper_scale_table(parse_paper_scale(read_json(paper_scale), f"--paper-scale {paper_scale}"),
                                  paper_scale.as_posix())
    rows = load_rows(store)
    ok_ids = [str(r) for r, s in zip(rows.get("run_id", []), rows.get("status", [])) if s == "ok"]
    result = report_outputs(rows, str(store), preset=preset, sweep=sweep, with_paper=with_paper,
                            markdown=markdown, latex=latex, figures=figures, bootstraps=load_bootstraps(store, ok_ids),
                            paper_scale=scale)
    pasted = None
    if readme is not None:  # checked before anything is written
        if HEADLINE_FILE not in result.files:
            raise InputError("--readme: the report has no Table III with det runs to paste"
                             + ("" if markdown else " (it is written with the Markdown tables: add --markdown)"))
        try:
            text = readme.read_text(encoding="utf-8")
        except OSError as err:
            raise InputError(f"--readme: cannot read {readme} ({err.strerror or err})") from None
        pasted = paste_headline(text, result.files[HEADLINE_FILE].decode(), f"--readme {readme}")
    _check_out(out)
    for name, data in result.files.items():
        try:
            atomic_write_bytes(out / name, data)
        except OSError as err:
            raise InputError(f"--out: cannot write {out / name} ({err.strerror or err})") from None

    if pasted is not None:  # --readme given, its markers checked above
        try:
            atomic_write_bytes(readme, pasted.encode())
        except OSError as err:
            raise InputError(f"--readme: cannot write {readme} ({err.strerror or err})") from None
    report = result.report
    console = _console()
    console.print(f"report: preset {report.preset}, {report.rows_ok} successful runs, {report.rows_failed} failed"
                  + (", with the paper's reported rows" if with_paper else ""))
    summary = Table(title="tables", title_justify="left")
    summary.add_column("table")
    summary.add_column("rows", justify="right")
    for t in report.tables:
        summary.add_row(t.title, str(len(t.rows)))
    if report.failed is not None:
        summary.add_row("[red]Failed runs[/red]", str(len(report.failed.rows)))
    print_table(console, summary)
    for note in result.notes:
        console.print(f"[yellow]note[/yellow]: {note}")
    console.print(f"wrote {len(result.files)} files to {out}: {', '.join(result.files)}")
    if readme is not None:
        console.print(f"pasted {HEADLINE_FILE} into {readme}")
