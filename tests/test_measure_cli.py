"""`mjpbench measure` through typer's CliRunner: tables, JSON, bad input (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from _model_fixtures import TINY
from mjpbench.cli import app
from mjpbench.measure import run as measure_run

runner = CliRunner()
NUSCENES = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"


@pytest.fixture
def tiny_small(monkeypatch):
    """Run the real measurement pipeline with the tiny preset's widths in place of `small`."""
    real = measure_run.measure_model

    def patched(preset, *args, **kwargs):
        assert preset == "small"
        return real(TINY, *args, **kwargs)

    monkeypatch.setattr(measure_run, "measure_model", patched)


def test_table_output_has_header_modules_drops_and_latency(tiny_small):
    result = runner.invoke(app, ["measure", "--ratio", "0.5", "--samples", "1", "--repeats", "2", "--warmup", "0"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "GFLOPs (MACs, fvcore convention)" in out
    for name in ("predictor", "index_multiplier", "camera_backbone", "view_transform", "voxel_encoder", "sparse_encoder", "fuser", "bev_encoder", "head", "total"):
        assert name in out
    assert "uncounted ops: none" in out
    assert "realized drop: voxels 0.50" in out and "tokens 0.50" in out
    assert "predictor included: yes" in out and "voxelization included: yes" in out


def test_json_output_is_one_object_with_the_figures(tiny_small):
    result = runner.invoke(app, ["measure", "--ratio", "0.3", "--samples", "1", "--repeats", "0", "--json", "--counter", "torch"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["counter"] == "torch" and data["ratio"] == 0.3 and data["mode"] == "hard"
    assert data["latency"] is None
    assert abs(data["drop"]["voxels"] - 0.3) < 0.01
    assert data["gflops"] == pytest.approx(data["flops"]["total"] / 1e9)
    assert set(data["flops"]["by_module"]) >= {"camera_backbone", "sparse_encoder", "head", "other"}
    assert data["params"]["total"] > 0


@pytest.mark.skipif(not NUSCENES.exists(), reason="shared/nuscenes-sample (real data) is not beside the repo")
def test_real_dataroot_with_data(tiny_small):
    result = runner.invoke(app, ["measure", "--data", str(NUSCENES), "--samples", "1", "--repeats", "0", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["source"] == str(NUSCENES) and data["mode"] == "off" and data["drop"]["voxels"] == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ratio", "1.0"], "ratio:"),
        (["--ratio", "-0.2"], "ratio:"),
        (["--preset", "huge"], "unknown preset 'huge'"),
        (["--task", "track"], "task:"),
        (["--views", "7"], "views:"),
        (["--views", "0"], "views:"),
        (["--counter", "thop"], "counter:"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, message):
    result = runner.invoke(app, ["measure", *args])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert "Traceback" not in result.output
