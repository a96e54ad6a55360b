"""Writer round trips: hand-built Samples (and the real sample) -> dataroot -> reader -> same content."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mjpbench.data.classes import ATTRIBUTES, CAMERAS, CLASS_ATTRIBUTES, DETECTION_CLASSES, IGNORED_CLASS, MAP_LAYERS
from mjpbench.data.geometry import invert_transform, make_transform, quaternion_to_matrix, yaw_to_matrix
from mjpbench.data.nuscenes import TABLES, load_sample, read_dataroot
from mjpbench.data.nuscenes_writer import write_dataroot
from mjpbench.data.sample import Boxes, CameraView, MapRaster, Sample
from mjpbench.errors import InputError

SAMPLE_ROOT = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"


def _random_pose(rng: np.random.Generator, scale: float) -> np.ndarray:
    q = rng.normal(size=4)
    return make_transform(quaternion_to_matrix(q), rng.normal(size=3) * scale)


def _smooth_image(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    # Gradients plus blocks: JPEG-friendly content, so a small mean error is a fair expectation.
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([x * 255 / w, y * 255 / h, (x + y) * 127 / (w + h)], axis=-1)
    for _ in range(3):
        r0, c0 = rng.integers(0, h - 8), rng.integers(0, w - 8)
        img[r0 : r0 + 8, c0 : c0 + 8] = rng.integers(0, 255, size=3)
    return img.astype(np.uint8)


def make_sample(seed: int, token: str = "", scene: str = "", n_boxes: int = 6, with_map: bool = True) -> Sample:
    """A hand-built Sample with a random but consistent rig, boxes of every kind and a map."""
    rng = np.random.default_rng(seed)
    lidar_to_ego = _random_pose(rng, 1.0)
    ego_to_global = _random_pose(rng, 100.0)
    cameras = []
    for i, name in enumerate(CAMERAS):
        camera_to_ego = _random_pose(rng, 1.0)
        cam_ego_to_global = ego_to_global @ make_transform(yaw_to_matrix(0.001 * i), [0.01 * i, 0, 0])
        h, w = 36 + 2 * i, 64
        cameras.append(
            CameraView(
                name=name,
                image=_smooth_image(rng, h, w),
                intrinsic=np.array([[50.0 + i, 0, w / 2], [0, 50.0 + i, h / 2], [0, 0, 1]]),
                lidar_to_camera=invert_transform(cam_ego_to_global @ camera_to_ego) @ ego_to_global @ lidar_to_ego,
                camera_to_ego=camera_to_ego,
                ego_to_global=cam_ego_to_global,
                timestamp=1_000_000 * seed + 1000 * i,
            )
        )
    names = [DETECTION_CLASSES[i % len(DETECTION_CLASSES)] for i in range(n_boxes - 1)] + [IGNORED_CLASS]
    attributes = [(CLASS_ATTRIBUTES.get(n) or ("",))[0] for n in names]
    velocity = rng.normal(size=(n_boxes, 2))
    velocity[1:2] = np.nan  # one unknown velocity (when there are two boxes or more)
    boxes = Boxes(
        center=rng.normal(size=(n_boxes, 3)) * 20,
        size=rng.uniform(0.5, 5, size=(n_boxes, 3)),
        yaw=rng.uniform(-np.pi, np.pi, size=n_boxes),
        velocity=velocity,
        names=names,
        attributes=attributes,
        num_pts=rng.integers(0, 500, size=n_boxes),
    )
    bev_map = None
    if with_map:
        bev_map = MapRaster(layers=rng.random((len(MAP_LAYERS), 20, 30)) < 0.3, x_min=-3.0, y_min=-2.0, resolution=0.2)
    return Sample(
        token=token,
        cameras=cameras,
        points=rng.normal(size=(500, 5)).astype(np.float32),
        lidar_to_ego=lidar_to_ego,
        ego_to_global=ego_to_global,
        boxes=boxes,
        bev_map=bev_map,
        scene=scene,
        timestamp=1_000_000 * seed + 500,
    )


def assert_same_content(a: Sample, b: Sample, image_tol: float = 2.0) -> None:
    """Round-trip equality at the writer's precision; `image_tol` bounds the JPEG mean abs error."""
    np.testing.assert_array_equal(a.points, b.points)
    assert (a.sweeps is None) == (b.sweeps is None)
    for sa, sb in zip(a.sweeps or (), b.sweeps or (), strict=True):
        np.testing.assert_array_equal(sa.points, sb.points)
        np.testing.assert_allclose(sa.sensor_to_lidar, sb.sensor_to_lidar, atol=1e-6)
        assert sa.time_lag == pytest.approx(sb.time_lag, abs=1e-6)
    np.testing.assert_allclose(a.lidar_to_ego, b.lidar_to_ego, atol=1e-6)
    np.testing.assert_allclose(a.ego_to_global, b.ego_to_global, atol=1e-6)
    assert a.timestamp == b.timestamp
    for ca, cb in zip(a.cameras, b.cameras):
        assert ca.name == cb.name and ca.size == cb.size and ca.timestamp == cb.timestamp
        np.testing.assert_allclose(ca.intrinsic, cb.intrinsic, atol=1e-6)
        for attr in ("lidar_to_camera", "camera_to_ego", "ego_to_global"):
            np.testing.assert_allclose(getattr(ca, attr), getattr(cb, attr), atol=1e-6)
        assert np.abs(ca.image.astype(int) - cb.image.astype(int)).mean() < image_tol
    np.testing.assert_allclose(a.boxes.center, b.boxes.center, atol=1e-4)
    np.testing.assert_allclose(a.boxes.size, b.boxes.size, atol=1e-4)
    dyaw = np.angle(np.exp(1j * (a.boxes.yaw - b.boxes.yaw)))
    assert np.abs(dyaw).max(initial=0) < 1e-5
    np.testing.assert_allclose(a.boxes.velocity, b.boxes.velocity, atol=1e-6)  # NaN rows equal NaN
    assert a.boxes.names == b.boxes.names
    assert a.boxes.attributes == b.boxes.attributes
    np.testing.assert_array_equal(a.boxes.num_pts, b.boxes.num_pts)
    if a.bev_map is None:
        assert b.bev_map is None
    else:
        np.testing.assert_array_equal(a.bev_map.layers, b.bev_map.layers)
        assert (a.bev_map.x_min, a.bev_map.y_min, a.bev_map.resolution) == (b.bev_map.x_min, b.bev_map.y_min, b.bev_map.resolution)


def test_round_trip_hand_built_samples(tmp_path):
    samples = [make_sample(1, token="tok-a"), make_sample(2), make_sample(3, with_map=False, n_boxes=1)]
    out = tmp_path / "root"
    assert write_dataroot(samples, out) == 3
    db = read_dataroot(out)
    assert db.version == "v1.0-synthetic"
    assert len(db) == 3 and list(db)[0] == "tok-a"
    for i, written in enumerate(samples):
        back = load_sample(db, i)
        assert back.source == "synthetic"
        assert_same_content(written, back)


def test_layout_tables_readme_and_map_side_folder(tmp_path):
    out = tmp_path / "root"
    write_dataroot((make_sample(s) for s in (1, 2)), out)  # a generator works too
    assert sorted(p.stem for p in (out / "v1.0-synthetic").iterdir()) == sorted(TABLES)
    counts = {t: len(json.loads((out / "v1.0-synthetic" / f"{t}.json").read_text())) for t in TABLES}
    assert counts == {
        "attribute": len(ATTRIBUTES), "category": 23, "sensor": 12, "visibility": 4, "log": 1, "map": 1,
        "scene": 2, "sample": 2, "sample_data": 14, "calibrated_sensor": 14, "ego_pose": 14,
        "sample_annotation": 12, "instance": 12,
    }  # fmt: skip
    for cam in CAMERAS:
        assert len(list((out / "samples" / cam).glob("*.jpg"))) == 2
    pcds = sorted((out / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))
    assert [p.stat().st_size for p in pcds] == [500 * 20, 500 * 20]
    assert len(list((out / "maps_raster").glob("*.npz"))) == 2
    readme = (out / "README.md").read_text()
    assert "maps_raster/<sample_token>.npz" in readme and "sample_annotation.velocity" in readme
    # No leftovers beside the dataroot.
    assert [p.name for p in tmp_path.iterdir()] == ["root"]


def test_samples_of_one_scene_are_linked(tmp_path):
    out = tmp_path / "root"
    write_dataroot([make_sample(1, scene="scene-x"), make_sample(2, scene="scene-x"), make_sample(3)], out)
    db = read_dataroot(out)
    scenes = {r["name"]: r for r in db.tables["scene"].values()}
    assert scenes["scene-x"]["nbr_samples"] == 2 and len(scenes) == 2
    first, second, third = (db.tables["sample"][t] for t in db)
    assert (first["prev"], first["next"], second["prev"], second["next"]) == ("", second["token"], first["token"], "")
    assert first["scene_token"] == second["scene_token"] != third["scene_token"]
    assert load_sample(db, 1).scene == "scene-x"


def test_deterministic_output(tmp_path):
    for name in ("a", "b"):
        write_dataroot([make_sample(4)], tmp_path / name)
    for table in TABLES:
        assert (tmp_path / "a" / "v1.0-synthetic" / f"{table}.json").read_bytes() == (
            tmp_path / "b" / "v1.0-synthetic" / f"{table}.json"
        ).read_bytes()


def test_interrupted_write_leaves_nothing(tmp_path):
    def broken():
        yield make_sample(1)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError, match="renderer crashed"):
        write_dataroot(broken(), tmp_path / "root")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_needs_overwrite(tmp_path):
    out = tmp_path / "root"
    write_dataroot([make_sample(1)], out)
    with pytest.raises(InputError, match="root: already exists"):
        write_dataroot([make_sample(2)], out)
    write_dataroot([make_sample(2), make_sample(3)], out, overwrite=True)
    assert len(read_dataroot(out)) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["root"]
    with pytest.raises(InputError, match="folder not found"):
        write_dataroot([make_sample(1)], tmp_path / "missing" / "root")


def test_inconsistent_calibration_is_refused(tmp_path):
    sample = make_sample(1)
    sample.cameras[2].lidar_to_camera = sample.cameras[2].lidar_to_camera @ make_transform(np.eye(3), [0.1, 0, 0])
    with pytest.raises(ValueError, match="CAM_FRONT_LEFT: lidar_to_camera differs"):
        write_dataroot([sample], tmp_path / "root")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not SAMPLE_ROOT.is_dir(), reason=f"real nuScenes sample not found at {SAMPLE_ROOT}")
def test_round_trip_real_sample(tmp_path):
    real = load_sample(read_dataroot(SAMPLE_ROOT), 0)
    write_dataroot([real], tmp_path / "root")
    back = load_sample(read_dataroot(tmp_path / "root"), 0)
    assert_same_content(real, back)
    assert back.token == real.token and back.boxes.tokens == real.boxes.tokens
    assert [c.token for c in back.cameras] == [c.token for c in real.cameras]


def test_round_trip_real_synthetic_world(tmp_path):
    synth = pytest.importorskip("mjpbench.synth")
    if not hasattr(synth, "generate_sample"):
        pytest.skip("mjpbench.synth.generate_sample not available yet")
    from mjpbench.presets import get_preset

    small = get_preset("small")
    samples = [synth.generate_sample(small, 0, i) for i in range(2)]
    write_dataroot(samples, tmp_path / "root")
    db = read_dataroot(tmp_path / "root")
    for i, written in enumerate(samples):
        back = load_sample(db, i, small.sensors.lidar_sweeps, small.sensors.lidar_sweep_stride)  # the sweeps too
        # The renderer adds per-pixel sensor noise, which JPEG q95 keeps only to ~2.5 grey levels.
        assert_same_content(written, back, image_tol=4.0)
        assert back.token == written.token and back.scene == written.scene
        assert np.isfinite(back.boxes.velocity).any()  # synthetic objects carry velocities
