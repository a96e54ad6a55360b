"""`scenes show --checkpoint`: what a trained predictor prunes, drawn on a sample."""

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.data.classes import CAMERAS
from mjpbench.data.nuscenes_writer import write_dataroot
from mjpbench.presets import TINY
from mjpbench.pruning_view import load_checkpoint, load_checkpoint_model, pruning_view
from mjpbench.synth import generate_sample
from mjpbench.train.checkpoints import atomic_save
from mjpbench.train.trainer import TrainSpec, build_model

runner = CliRunner()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A stage-4-format checkpoint of an untrained tiny model (the drawing does not need training)."""
    folder = tmp_path_factory.mktemp("run")
    spec = TrainSpec(TINY, "det", 0.5)
    model = build_model(spec)
    atomic_save({"model": model.state_dict(), "stage": 4, "spec": spec.to_dict(), "spec_key": spec.key}, folder / "stage4.pt")
    return folder


@pytest.fixture(scope="module")
def sample():
    return generate_sample(TINY, 0, 0)


def test_load_checkpoint_gives_the_model_with_the_spec_it_was_trained_under(checkpoint):
    model, spec = load_checkpoint(checkpoint)
    assert spec == TrainSpec(TINY, "det", 0.5).to_dict() and spec["ratio"] == 0.5
    reference = load_checkpoint_model(checkpoint / "stage4.pt").state_dict()
    assert all(torch.equal(v, reference[k]) for k, v in model.state_dict().items())


def test_view_realizes_the_ratio_and_maps_keeps_onto_inputs(checkpoint, sample):
    model = load_checkpoint_model(checkpoint)
    view = pruning_view(model, sample, 0.5)
    rows, cols = model.camera_backbone.token_grid
    kept = np.stack([view.token_keep[c] for c in CAMERAS])
    assert kept.shape == (6, rows, cols)
    assert kept.mean() == pytest.approx(0.5, abs=0.01)
    assert view.drop["voxels"] == pytest.approx(0.5, abs=0.01)
    assert view.point_keep.shape == (len(sample.lidar_input()),)
    # Every kept point lies in the range; the kept share matches the realized point drop.
    assert 1.0 - view.point_keep.mean() >= view.drop["points"] - 1e-9
    w, h = sample.cameras[0].size
    x0, x1, y0, y1 = view.token_extent["CAM_FRONT"]
    assert (x0, x1, y1) == pytest.approx((0.0, w, h)) and 0 < y0 < h  # the crop keeps the bottom
    assert view.score_map.shape == model.cfg.predictor_grid[1::-1]
    assert np.isfinite(view.score_map).all()


def test_ratio_zero_keeps_everything_in_range(checkpoint, sample):
    view = pruning_view(load_checkpoint_model(checkpoint), sample, 0.0)
    assert all(k.all() for k in view.token_keep.values())
    assert view.drop == {"voxels": 0.0, "points": 0.0, "tokens": 0.0}


def test_show_with_checkpoint_writes_the_picture(tmp_path, checkpoint, sample):
    write_dataroot([sample], tmp_path / "dr")
    out = tmp_path / "sheet.png"
    result = runner.invoke(app, ["scenes", "show", str(tmp_path / "dr"), "--checkpoint", str(checkpoint),
                                 "--ratio", "0.5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("kind", ["missing", "anchor", "garbage"])
def test_bad_checkpoints_exit_2(tmp_path, checkpoint, sample, kind):
    write_dataroot([sample], tmp_path / "dr")
    bad = tmp_path / "bad.pt"
    if kind == "anchor":
        torch.save({"model": {}, "stage": 1}, bad)
    elif kind == "garbage":
        bad.write_bytes(b"not a checkpoint")
    result = runner.invoke(app, ["scenes", "show", str(tmp_path / "dr"), "--checkpoint", str(bad), "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 2
    assert str(bad) in result.output and "Traceback" not in result.output
    assert not (tmp_path / "x.png").exists()


def test_bad_ratio_exits_2(tmp_path, checkpoint, sample):
    write_dataroot([sample], tmp_path / "dr")
    result = runner.invoke(app, ["scenes", "show", str(tmp_path / "dr"), "--checkpoint", str(checkpoint),
                                 "--ratio", "1.5", "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 2 and "ratio" in result.output


def test_measure_takes_a_checkpoint(checkpoint):
    import json

    result = runner.invoke(app, ["measure", "--checkpoint", str(checkpoint), "--ratio", "0.5", "--samples", "1",
                                 "--repeats", "0", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert (out["preset"], out["task"], out["views"]) == ("tiny", "det", 1)
    assert out["drop"]["voxels"] == pytest.approx(0.5, abs=0.01)
