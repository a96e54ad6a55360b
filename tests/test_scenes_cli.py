"""`mjpbench scenes make/show/info` through CliRunner, and the contact-sheet drawing functions."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

import mjpbench.synth
from mjpbench.cli import app
from mjpbench.data.classes import CAMERAS
from mjpbench.data.geometry import make_transform
from mjpbench.data.nuscenes import TABLES, load_sample, read_dataroot
from mjpbench.data.sample import Boxes, CameraView
from mjpbench.viz.contact_sheet import BOX_EDGES, NEAR_PLANE, camera_box_segments, contact_sheet
from test_nuscenes_writer import make_sample

SAMPLE_ROOT = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"
needs_sample = pytest.mark.skipif(not SAMPLE_ROOT.is_dir(), reason=f"real nuScenes sample not found at {SAMPLE_ROOT}")
HAS_SYNTH = hasattr(mjpbench.synth, "generate_sample")  # the synthetic world is written in parallel

runner = CliRunner()


@pytest.fixture
def fake_world(monkeypatch):
    calls = []

    def generate(preset, seed, index):
        calls.append((preset.name, seed, index))
        return make_sample(100 * seed + index, token=f"syn-{seed}-{index}")

    monkeypatch.setattr(mjpbench.synth, "generate_sample", generate, raising=False)
    return calls


def assert_one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0]


# ---------------------------------------------------------------- make


def test_make_writes_a_readable_dataroot(fake_world, tmp_path):
    out = tmp_path / "synth"
    result = runner.invoke(app, ["scenes", "make", str(out), "--count", "3", "--seed", "4", "--preset", "small"])
    assert result.exit_code == 0, result.output
    assert fake_world == [("small", 4, 0), ("small", 4, 1), ("small", 4, 2)]
    assert f"wrote 3 samples to {out}" in result.stdout
    assert "boxes per class" in result.stdout and "total" in result.stdout
    assert sorted(p.stem for p in (out / "v1.0-synthetic").iterdir()) == sorted(TABLES)
    db = read_dataroot(out)
    assert list(db) == ["syn-4-0", "syn-4-1", "syn-4-2"]
    assert load_sample(db, 2).bev_map is not None


def test_make_bad_inputs(fake_world, tmp_path):
    assert_one_line_error(runner.invoke(app, ["scenes", "make", str(tmp_path / "a"), "-n", "1", "-p", "huge"]), "unknown preset 'huge'")
    assert_one_line_error(runner.invoke(app, ["scenes", "make", str(tmp_path / "a"), "-n", "0"]), "--count")
    (tmp_path / "taken").mkdir()
    assert_one_line_error(runner.invoke(app, ["scenes", "make", str(tmp_path / "taken"), "-n", "1"]), str(tmp_path / "taken"), "already exists")
    assert fake_world == []  # nothing generated for bad input
    ok = runner.invoke(app, ["scenes", "make", str(tmp_path / "taken"), "-n", "1", "--overwrite"])
    assert ok.exit_code == 0 and len(read_dataroot(tmp_path / "taken")) == 1


@pytest.mark.skipif(not HAS_SYNTH, reason="mjpbench.synth.generate_sample not available yet")
def test_make_with_the_real_synthetic_world(tmp_path):
    out = tmp_path / "synth"
    result = runner.invoke(app, ["scenes", "make", str(out), "--count", "1", "--seed", "0", "--preset", "small"])
    assert result.exit_code == 0, result.output
    sample = load_sample(read_dataroot(out), 0)
    assert sample.source == "synthetic" and len(sample.points) > 0
    png = tmp_path / "sheet.png"
    assert runner.invoke(app, ["scenes", "show", str(out), "--out", str(png), "--dpi", "40"]).exit_code == 0
    assert png.is_file()


# ---------------------------------------------------------------- show


@needs_sample
def test_show_real_sample_writes_png(tmp_path):
    png = tmp_path / "real.png"
    result = runner.invoke(app, ["scenes", "show", str(SAMPLE_ROOT), "--index", "0", "--out", str(png), "--dpi", "40"])
    assert result.exit_code == 0, result.output
    assert f"wrote {png}" in result.stdout and "69 boxes" in result.stdout
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size == (18 * 40, 15.5 * 40)
    assert [p.name for p in tmp_path.iterdir()] == ["real.png"]  # no temp file left


def test_show_synthetic_dataroot_with_map(fake_world, tmp_path):
    out = tmp_path / "synth"
    assert runner.invoke(app, ["scenes", "make", str(out), "-n", "2"]).exit_code == 0
    png = tmp_path / "s.png"
    result = runner.invoke(app, ["scenes", "show", str(out), "-k", "1", "-o", str(png), "--dpi", "30"])
    assert result.exit_code == 0, result.output
    assert png.stat().st_size > 0


@needs_sample
def test_show_bad_inputs_name_the_file(tmp_path):
    png = str(tmp_path / "x.png")
    assert_one_line_error(runner.invoke(app, ["scenes", "show", str(tmp_path / "none"), "-o", png]), str(tmp_path / "none"), "dataroot not found")
    assert_one_line_error(runner.invoke(app, ["scenes", "show", str(SAMPLE_ROOT), "-k", "5", "-o", png]), "index 5: out of range")
    assert_one_line_error(runner.invoke(app, ["scenes", "show", str(SAMPLE_ROOT), "-o", str(tmp_path / "x.jpg")]), "must end in .png")
    assert_one_line_error(runner.invoke(app, ["scenes", "show", str(SAMPLE_ROOT), "-o", str(tmp_path / "no" / "x.png")]), "not found")

    root = tmp_path / "root"
    (root / "v1.0-mini").mkdir(parents=True)
    for table in TABLES:
        shutil.copyfile(SAMPLE_ROOT / "v1.0-mini" / f"{table}.json", root / "v1.0-mini" / f"{table}.json")
    shutil.copytree(SAMPLE_ROOT / "samples", root / "samples", copy_function=os.symlink)
    (pcd,) = (root / "samples" / "LIDAR_TOP").iterdir()
    pcd.unlink()
    pcd.write_bytes(b"\0" * 30)
    assert_one_line_error(runner.invoke(app, ["scenes", "show", str(root), "-o", png]), pcd.name, "not a multiple of 20")
    (root / "v1.0-mini" / "scene.json").write_text("[{")
    assert_one_line_error(runner.invoke(app, ["scenes", "show", str(root), "-o", png]), "v1.0-mini/scene.json: malformed JSON")
    assert_one_line_error(runner.invoke(app, ["scenes", "info", str(root)]), "v1.0-mini/scene.json: malformed JSON")
    (root / "v1.0-mini" / "scene.json").unlink()
    assert_one_line_error(runner.invoke(app, ["scenes", "info", str(root)]), "scene.json: missing table 'scene'")
    assert not Path(png).exists()


# ---------------------------------------------------------------- info


@needs_sample
def test_info_real_sample():
    result = runner.invoke(app, ["scenes", "info", str(SAMPLE_ROOT)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "version v1.0-mini" in out and "samples: 1" in out and "annotations: 69" in out
    assert "ca9a282c9e77460f8360f564131a8af5" in out and "scene-0061" in out
    expected = json.loads((SAMPLE_ROOT / "expected.json").read_text())["annotations_per_detection_class"]
    rows = {line.split("│")[1].strip(): line.split("│")[2].strip() for line in out.splitlines() if line.count("│") == 3}
    for name, n in expected.items():
        assert rows[name] == str(n)
    assert rows["movable_object.pushable_pullable"] == "1"


def test_info_limits_the_listing(fake_world, tmp_path):
    out = tmp_path / "synth"
    assert runner.invoke(app, ["scenes", "make", str(out), "-n", "3"]).exit_code == 0
    result = runner.invoke(app, ["scenes", "info", str(out), "--limit", "2"])
    assert result.exit_code == 0
    assert "syn-0-1" in result.stdout and "syn-0-2" not in result.stdout and "1 more" in result.stdout


# ---------------------------------------------------------------- contact sheet drawing


def _forward_camera(width: int = 200, height: int = 100) -> CameraView:
    # Camera looking along LiDAR +x: camera z = lidar x, camera x = -lidar y, camera y = -lidar z.
    rot = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    return CameraView(
        name="CAM_FRONT",
        image=np.zeros((height, width, 3), dtype=np.uint8),
        intrinsic=np.array([[100.0, 0.0, width / 2], [0.0, 100.0, height / 2], [0.0, 0.0, 1.0]]),
        lidar_to_camera=make_transform(rot, [0.0, 0.0, 0.0]),
        camera_to_ego=np.eye(4),
        ego_to_global=np.eye(4),
    )


def _boxes(centers, sizes) -> Boxes:
    m = len(centers)
    return Boxes(
        center=np.array(centers, dtype=float), size=np.array(sizes, dtype=float), yaw=np.zeros(m),
        velocity=np.zeros((m, 2)), names=["car"] * m, attributes=[""] * m, num_pts=np.zeros(m, dtype=int),
    )  # fmt: skip


def test_camera_box_segments_exact_projection():
    # A 2 x 4 x 2 m box 10 m ahead: its near bottom-left corner (lidar x=8, y=+1, z=-1) lands at
    # u = 100 - 100 * 1/8, v = 50 + 100 * 1/8.
    segs, names = camera_box_segments(_forward_camera(), _boxes([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]], [[2, 4, 2]] * 2))
    assert segs.shape == (len(BOX_EDGES), 2, 2) and names == ["car"] * len(BOX_EDGES)  # the box behind is skipped
    points = segs.reshape(-1, 2)
    assert np.isclose(points, [87.5, 62.5]).all(axis=1).any()
    assert np.isclose(points, [100 + 100 / 12, 50 - 100 / 12]).all(axis=1).any()  # far top-right: x=12, y=-1, z=+1


def test_camera_box_segments_clip_at_near_plane():
    # A box around the camera: edges crossing the camera plane are cut at NEAR_PLANE depth,
    # which for a 100 px focal length puts their end points at |u - cx| = 100 * |y| / 0.1.
    segs, _ = camera_box_segments(_forward_camera(), _boxes([[3.0, 0.0, 0.0]], [[2, 10, 2]]))
    assert len(segs) and np.isfinite(segs).all()
    u = segs[..., 0].ravel()
    assert np.isclose(np.abs(u - 100.0), 100.0 * 1.0 / NEAR_PLANE).any()


def test_contact_sheet_panels_and_keep_overlays():
    sample = make_sample(1)
    keep = {name: np.ones((2, 4), dtype=bool) for name in CAMERAS}
    keep["CAM_FRONT"][0, :2] = False
    point_keep = np.arange(len(sample.points)) % 2 == 0
    fig = contact_sheet(sample, token_keep=keep, point_keep=point_keep, title="t")
    axes = {ax.get_title().split("  ")[0]: ax for ax in fig.axes}
    assert set(CAMERAS) <= set(axes) and "map layers" in axes
    front = axes["CAM_FRONT"]
    assert len(front.images) == 2  # the image and the token shade
    alpha = front.images[1].get_array()[..., 3]
    assert alpha.tolist() == [[0.65, 0.65, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    bev = next(ax for ax in fig.axes if ax.get_title().startswith("LiDAR BEV"))
    assert f"{int(point_keep.sum()):,} kept" in bev.get_title()
    assert len(bev.collections) == 4  # dropped points, kept points, outlines, headings
    plain = contact_sheet(sample)
    assert all(len(ax.images) == 1 for ax in plain.axes if ax.get_title().split("  ")[0] in CAMERAS)
    from dataclasses import replace as _replace

    from mjpbench.data.sample import Sweep

    earlier = Sweep(points=np.float32([[5, 5, 0, 10, 1], [6, 6, 0, 10, 1]]), sensor_to_lidar=np.eye(4), time_lag=0.45)
    swept = _replace(sample, sweeps=(earlier,))  # the model's cloud is drawn, earlier sweeps included
    bev = next(ax for ax in contact_sheet(swept).axes if ax.get_title().startswith("LiDAR BEV"))
    assert f"{len(sample.points) + 2:,} points" in bev.get_title()
