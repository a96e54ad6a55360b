"""`mjpbench measure` through typer's CliRunner: tables, JSON, bad input (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mjpbench.cli import app

runner = CliRunner()
NUSCENES = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"


def test_table_output_has_header_modules_drops_and_latency():
    result = runner.invoke(app, ["measure", "--preset", "tiny", "--ratio", "0.5", "--samples", "1", "--repeats", "2", "--warmup", "0"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "GFLOPs (MACs, fvcore convention)" in out
    for name in ("predictor", "index_multiplier", "camera_backbone", "view_transform", "voxel_encoder", "sparse_encoder", "fuser", "bev_encoder", "head", "total"):
        assert name in out
    assert "uncounted ops: none" in out
    drop_line = next(line for line in out.splitlines() if line.startswith("realized drop:"))
    values = dict(zip(drop_line.split()[2::2], map(float, drop_line.split()[3::2])))
    assert set(values) == {"voxels", "points", "tokens"}
    assert abs(values["voxels"] - 0.5) < 0.01 and abs(values["tokens"] - 0.5) < 0.01
    assert "predictor included: yes" in out and "voxelization included: yes" in out


def test_json_output_is_one_object_with_the_figures():
    result = runner.invoke(app, ["measure", "--preset", "tiny", "--ratio", "0.3", "--samples", "1", "--repeats", "0", "--json", "--counter", "torch"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["counter"] == "torch" and data["ratio"] == 0.3 and data["mode"] == "hard"
    assert data["latency"] is None
    assert abs(data["drop"]["voxels"] - 0.3) < 0.01
    assert data["gflops"] == pytest.approx(data["flops"]["total"] / 1e9)
    assert set(data["flops"]["by_module"]) >= {"camera_backbone", "sparse_encoder", "head", "other"}
    assert data["params"]["total"] > 0


@pytest.mark.skipif(not NUSCENES.exists(), reason="shared/nuscenes-sample (real data) is not beside the repo")
def test_real_dataroot_with_data():
    result = runner.invoke(app, ["measure", "--preset", "tiny", "--data", str(NUSCENES), "--samples", "1", "--repeats", "0", "--json"])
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
        (["--device", "gpu0"], "device:"),
        (["--samples", "0"], "samples:"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, message):
    result = runner.invoke(app, ["measure", *args])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert "Traceback" not in result.output
