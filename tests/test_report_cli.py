"""`mjpbench report` through typer's CliRunner: files written, format flags, summary, exit 2 on
bad input with nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.store import write_row
from test_report import make_row, methods_rows, ratio_store_rows

runner = CliRunner()
ALL_FILES = {"tables.md", "headline.md", "tables.tex", "main.tex", "ratio.png", "pareto.png"}


@pytest.fixture
def store(tmp_path: Path) -> Path:
    folder = tmp_path / "store"
    for row in ratio_store_rows() + methods_rows():
        write_row(folder, row)
    return folder


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_writes_every_format_by_default_and_prints_a_summary(store, tmp_path):
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert set(_files(out)) == ALL_FILES  # views.png omitted: no views ablation rows
    assert "preset small, 13 successful runs, 1 failed" in result.stdout
    assert "Table I: 3D detection" in result.stdout and "Table III: pruning methods" in result.stdout
    assert "Failed runs" in result.stdout
    assert "note: Views figure omitted" in result.stdout
    md = (out / "tables.md").read_text()
    assert "| MJP (Anchor) | 0.00 | 10.00 ± 0.00 |" in md and "paper (nuScenes val" not in md
    assert r"\toprule" in (out / "tables.tex").read_text()
    assert r"\input{tables}" in (out / "main.tex").read_text()


def test_format_flags_pick_files_and_reruns_are_byte_identical(store, tmp_path):
    out = tmp_path / "md"
    assert runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--markdown"]).exit_code == 0
    assert set(_files(out)) == {"tables.md", "headline.md"}
    figs = tmp_path / "figs"
    args = ["report", "--store", str(store), "--out", str(figs), "--figures", "--latex", "--with-paper"]
    assert runner.invoke(app, args).exit_code == 0
    first = _files(figs)
    assert set(first) == ALL_FILES - {"tables.md", "headline.md"}
    assert "paper (nuScenes val, reported)" in first["tables.tex"].decode()
    assert runner.invoke(app, args).exit_code == 0
    assert _files(figs) == first


def test_sweep_and_preset_filters(store, tmp_path):
    out = tmp_path / "methods"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--sweep", "methods", "--markdown"])
    assert result.exit_code == 0, result.output
    md = (out / "tables.md").read_text()
    assert "| Filter | 0.50 | 13.9 |" in md and "Failed runs\n\nNone." in md  # the failed run is in sweep ratio
    write_row(store, make_row("det", preset="tiny"))
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out)])
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        f"error: --preset: {store} holds rows of several presets (small, tiny); choose one"]
    assert runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--preset", "tiny"]).exit_code == 0


@pytest.mark.parametrize("case", ["missing", "empty"])
def test_bad_store_is_one_line_exit_2_nothing_written(tmp_path, case):
    store = tmp_path / "nothing"
    if case == "empty":
        (store / "rows").mkdir(parents=True)
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out)])
    assert result.exit_code == 2
    assert result.stderr == f"error: {store}: no result rows\n"
    assert not out.exists()


def test_unknown_sweep_and_unwritable_out_exit_2(store, tmp_path):
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(tmp_path / "r"), "--sweep", "nope"])
    assert result.exit_code == 2 and result.stderr.startswith("error: --sweep: no rows of sweep 'nope'")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(blocker / "sub")])
    assert result.exit_code == 2 and result.stderr.startswith("error: --out: cannot create")
    assert blocker.read_text() == "x"


def test_bad_row_file_names_the_file(store, tmp_path):
    bad = store / "rows" / "broken.json"
    bad.write_text("{not json")
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and str(bad) in result.stderr and len(result.stderr.splitlines()) == 1
