"""Multi-sweep LiDAR input (`SensorConfig.lidar_sweeps`): the synthetic earlier sweeps, the nuScenes
loader's `prev` chain, the model's point cloud and the keys that must not move for one sweep."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from mjpbench.config_hash import config_hash
from mjpbench.data.augment import transform_sample
from mjpbench.data.dataset import preset_fingerprint, sample_from_arrays, sample_to_arrays
from mjpbench.data.geometry import invert_transform, make_transform, points_in_boxes, yaw_to_matrix
from mjpbench.data.nuscenes import load_sample, read_dataroot
from mjpbench.data.nuscenes_writer import write_dataroot
from mjpbench.errors import InputError
from mjpbench.model.batch import collate
from mjpbench.presets import SMALL, SensorConfig
from mjpbench.synth import generate_sample
from mjpbench.synth.generate import EGO_SPEED
from mjpbench.train.checkpoints import anchor_key
from test_nuscenes_writer import make_sample

TWO_SWEEPS = replace(SMALL, sensors=replace(SMALL.sensors, lidar_sweeps=2, lidar_sweep_stride=9))
SEED, INDEX = 7, 1


@pytest.fixture(scope="module")
def pair():
    return generate_sample(SMALL, SEED, INDEX), generate_sample(TWO_SWEEPS, SEED, INDEX)


def test_sweep_lags_follow_the_20_hz_sensor():
    assert SMALL.sensors.sweep_lags == ()
    assert TWO_SWEEPS.sensors.sweep_lags == pytest.approx((0.45,))
    ten = replace(SMALL.sensors, lidar_sweeps=10)  # BEVFusion's: the keyframe and the 9 before it
    assert ten.sweep_lags == pytest.approx(tuple(0.05 * j for j in range(1, 10)))


@pytest.mark.parametrize("field,value", [("lidar_sweeps", 0), ("lidar_sweep_stride", -1), ("lidar_sweeps", 1.5)])
def test_bad_sweep_settings_name_the_field(field, value):
    with pytest.raises(InputError, match=field):
        SensorConfig(render_scale=0.1, input_size=(64, 32), **{field: value})


def test_one_sweep_keeps_every_key_that_existed_before_the_option():
    # The option is hashed only when set: anchors, caches and rows of one-sweep presets keep their names.
    assert "lidar_sweeps" not in repr(SMALL.sensors)
    assert config_hash(SMALL.sensors) == config_hash(
        {k: v for k, v in vars(SMALL.sensors).items() if k not in ("lidar_sweeps", "lidar_sweep_stride")})
    assert anchor_key(TWO_SWEEPS, "det", 0) != anchor_key(SMALL, "det", 0)
    assert preset_fingerprint(TWO_SWEEPS) != preset_fingerprint(SMALL)


def test_earlier_sweeps_leave_the_keyframe_and_images_as_they_were(pair):
    one, two = pair
    assert one.sweeps is None
    np.testing.assert_array_equal(one.points, two.points)
    for a, b in zip(one.cameras, two.cameras):
        np.testing.assert_array_equal(a.image, b.image)
    assert two.sweeps.shape[1] == 5 and len(two.sweeps) > 0.5 * len(two.points)
    np.testing.assert_array_equal(np.unique(two.sweeps[:, 4]), np.float32([0.45]))


def test_a_moving_object_is_found_where_it_was_a_lag_ago_and_a_parked_one_where_it_is(pair):
    lag, fast_seen, parked_seen = 0.45, 0, 0
    for s in (pair[1], *(generate_sample(TWO_SWEEPS, SEED, i) for i in (2, 3, 4))):
        b = s.boxes
        speed = np.hypot(b.velocity[:, 0], b.velocity[:, 1])
        now = points_in_boxes(s.sweeps, b.center, b.size, b.yaw).sum(axis=1)
        then_centre = b.center.copy()
        then_centre[:, :2] -= lag * b.velocity
        then = points_in_boxes(s.sweeps, then_centre, b.size, b.yaw).sum(axis=1)
        fast = (speed * lag > b.size[:, 1] + 0.5) & (b.num_pts >= 10)  # moved by more than its length
        parked = (speed == 0) & (b.num_pts >= 30)
        assert (then[fast] >= 3).all() and (now[fast] <= 0.2 * then[fast]).all()
        # seen from 4.5 m further back, occlusion differs: compare totals, not every box
        assert now[parked].sum() >= 0.5 * b.num_pts[parked].sum()
        fast_seen, parked_seen = fast_seen + int(fast.sum()), parked_seen + int(parked.sum())
    assert fast_seen >= 2 and parked_seen >= 4


def test_static_world_lines_up_across_sweeps(pair):
    """Ego motion is compensated: above the ground, the earlier sweep's points lie on the surfaces the
    keyframe sees (nearest keyframe point within the ring spacing), which they miss by metres uncompensated."""
    import torch

    _, s = pair
    to_ego = s.lidar_to_ego
    key = s.points[:, :3] @ to_ego[:3, :3].T + to_ego[:3, 3]
    old = s.sweeps[:, :3] @ to_ego[:3, :3].T + to_ego[:3, 3]
    near = lambda p: p[(np.hypot(p[:, 0], p[:, 1]) < 30) & (p[:, 2] > 0.5)]  # noqa: E731
    key, old = near(key), near(old)[::5]
    assert len(old) > 200

    def median_gap(points: np.ndarray) -> float:
        return float(torch.cdist(torch.from_numpy(points), torch.from_numpy(key)).min(dim=1).values.median())

    uncompensated = old.copy()
    uncompensated[:, 0] += 0.45 * EGO_SPEED
    assert median_gap(old) < 0.3  # about the spacing of the rings on a surface
    assert median_gap(uncompensated) > 3 * median_gap(old)


def test_model_input_puts_the_time_lag_in_the_fifth_column():
    s = make_sample(1)
    sweeps = np.array([[1, 2, 3, 40, 0.45], [4, 5, 6, 50, 0.9]], dtype=np.float32)
    assert s.lidar_input() is s.points  # one sweep: the file's columns, ring included
    multi = replace(s, sweeps=sweeps)
    cloud = multi.lidar_input()
    np.testing.assert_array_equal(cloud[: len(s.points), :4], s.points[:, :4])
    assert (cloud[: len(s.points), 4] == 0).all()
    np.testing.assert_array_equal(cloud[len(s.points):], sweeps)
    none_found = replace(s, sweeps=np.zeros((0, 5), np.float32)).lidar_input()  # a scene's first keyframe
    assert len(none_found) == len(s.points) and (none_found[:, 4] == 0).all()
    with pytest.raises(ValueError, match="sweeps"):
        replace(s, sweeps=np.zeros((3, 4), np.float32))


def test_batch_cache_and_augmentation_carry_the_sweeps(pair):
    _, s = pair
    batch = collate([s], TWO_SWEEPS, with_targets=False)
    np.testing.assert_array_equal(batch.points[0].numpy(), s.lidar_input())
    back = sample_from_arrays(sample_to_arrays(s))
    np.testing.assert_array_equal(back.sweeps, s.sweeps)
    assert sample_from_arrays(sample_to_arrays(replace(s, sweeps=None))).sweeps is None
    a = make_transform(yaw_to_matrix(0.3) * 1.05, [1.0, -2.0, 0.0])
    moved = transform_sample(s, a)
    expected = s.sweeps[:, :3].astype(np.float64) @ a[:3, :3].T + a[:3, 3]
    np.testing.assert_allclose(moved.sweeps[:, :3], expected, atol=1e-4)
    np.testing.assert_array_equal(moved.sweeps[:, 3:], s.sweeps[:, 3:])


def test_the_writer_refuses_sweeps_it_could_not_place(tmp_path, pair):
    _, s = pair
    with pytest.raises(InputError, match="sweeps"):
        write_dataroot([s], tmp_path / "root")
    assert not (tmp_path / "root").exists()


def test_loader_follows_the_prev_chain_into_the_keyframe_frame(tmp_path):
    """Two sweeps before a keyframe, each with its own ego pose: every stride-th is taken, moved
    into the keyframe's LiDAR frame, its close points removed and its fifth column the lag."""
    sample = make_sample(3)
    root = tmp_path / "root"
    write_dataroot([sample], root)
    tables = root / "v1.0-synthetic"
    sample_data = json.loads((tables / "sample_data.json").read_text())
    poses = json.loads((tables / "ego_pose.json").read_text())
    key = next(r for r in sample_data if r["filename"].startswith("samples/LIDAR_TOP"))
    rng = np.random.default_rng(0)
    clouds, ego_poses, previous = {}, {}, key
    for j in (1, 2):  # sweep j lies 50 ms * j before the keyframe, the ego 0.5 m * j back
        token = f"sweep-{j}"
        ego_to_global = sample.ego_to_global @ make_transform(yaw_to_matrix(0.02 * j), [-0.5 * j, 0.1, 0.0])
        poses.append({"token": f"pose-{j}", "timestamp": key["timestamp"] - 50_000 * j,
                      "translation": ego_to_global[:3, 3].tolist(),
                      "rotation": _quaternion(ego_to_global[:3, :3])})
        cloud = rng.normal(size=(40, 5)).astype(np.float32) * 5
        cloud[:3, :2] = 0.2  # within 1 m of the sensor: removed
        (root / f"sweeps/LIDAR_TOP/{token}.pcd.bin").parent.mkdir(parents=True, exist_ok=True)
        (root / f"sweeps/LIDAR_TOP/{token}.pcd.bin").write_bytes(cloud.astype("<f4").tobytes())
        sample_data.append({**key, "token": token, "ego_pose_token": f"pose-{j}", "is_key_frame": False,
                            "timestamp": key["timestamp"] - 50_000 * j, "filename": f"sweeps/LIDAR_TOP/{token}.pcd.bin",
                            "prev": "", "next": previous["token"]})
        previous["prev"] = token
        previous = sample_data[-1]
        clouds[j], ego_poses[j] = cloud, ego_to_global
    (tables / "sample_data.json").write_text(json.dumps(sample_data))
    (tables / "ego_pose.json").write_text(json.dumps(poses))
    db = read_dataroot(root)

    def expected(j: int) -> np.ndarray:
        far = np.hypot(clouds[j][:, 0], clouds[j][:, 1]) >= 1.0
        assert not far[:3].any()
        cloud = clouds[j][far].copy()
        to_key = invert_transform(sample.ego_to_global @ sample.lidar_to_ego) @ ego_poses[j] @ sample.lidar_to_ego
        cloud[:, :3] = cloud[:, :3].astype(np.float64) @ to_key[:3, :3].T + to_key[:3, 3]
        cloud[:, 4] = 0.05 * j
        return cloud

    assert load_sample(db, 0).sweeps is None
    np.testing.assert_allclose(load_sample(db, 0, sweeps=3).sweeps, np.concatenate([expected(1), expected(2)]), atol=1e-4)
    np.testing.assert_allclose(load_sample(db, 0, sweeps=2, sweep_stride=2).sweeps, expected(2), atol=1e-4)
    assert len(load_sample(db, 0, sweeps=2, sweep_stride=3).sweeps) == 0  # the chain ends first


def _quaternion(rotation: np.ndarray) -> list[float]:
    """(w, x, y, z) of a rotation matrix (trace method; our test rotations are near identity)."""
    w = np.sqrt(max(1.0 + np.trace(rotation), 1e-12)) / 2
    return [float(w), float((rotation[2, 1] - rotation[1, 2]) / (4 * w)),
            float((rotation[0, 2] - rotation[2, 0]) / (4 * w)), float((rotation[1, 0] - rotation[0, 1]) / (4 * w))]
