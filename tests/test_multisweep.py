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
from mjpbench.data.sample import Sweep
from mjpbench.errors import InputError
from mjpbench.model.batch import collate
from mjpbench.presets import SMALL, SensorConfig
from mjpbench.synth import generate_sample
from mjpbench.synth.generate import EGO_SPEED
from mjpbench.train.checkpoints import anchor_key
from test_nuscenes_writer import make_sample

TWO_SWEEPS = SMALL  # the keyframe and the sweep 0.45 s before it
ONE_SWEEP = replace(SMALL, sensors=replace(SMALL.sensors, lidar_sweeps=1, lidar_sweep_stride=1))
SEED, INDEX = 7, 1


@pytest.fixture(scope="module")
def pair():
    return generate_sample(ONE_SWEEP, SEED, INDEX), generate_sample(TWO_SWEEPS, SEED, INDEX)


def test_sweep_lags_follow_the_20_hz_sensor():
    assert ONE_SWEEP.sensors.sweep_lags == ()
    assert TWO_SWEEPS.sensors.sweep_lags == pytest.approx((0.45,))
    ten = replace(SMALL.sensors, lidar_sweeps=10, lidar_sweep_stride=1)  # BEVFusion's: the keyframe and the 9 before it
    assert ten.sweep_lags == pytest.approx(tuple(0.05 * j for j in range(1, 10)))


@pytest.mark.parametrize("field,value", [("lidar_sweeps", 0), ("lidar_sweep_stride", -1), ("lidar_sweeps", 1.5)])
def test_bad_sweep_settings_name_the_field(field, value):
    with pytest.raises(InputError, match=field):
        SensorConfig(render_scale=0.1, input_size=(64, 32), **{field: value})


def test_one_sweep_keeps_every_key_that_existed_before_the_option():
    # The option is hashed only when set: anchors, caches and rows of one-sweep presets keep their names.
    one = ONE_SWEEP.sensors
    assert "lidar_sweeps" not in repr(one)
    assert config_hash(one) == config_hash({k: v for k, v in vars(one).items() if k not in ("lidar_sweeps", "lidar_sweep_stride")})
    assert anchor_key(TWO_SWEEPS, "det", 0) != anchor_key(ONE_SWEEP, "det", 0)
    assert preset_fingerprint(TWO_SWEEPS) != preset_fingerprint(ONE_SWEEP)


def test_earlier_sweeps_leave_the_keyframe_and_images_as_they_were(pair):
    one, two = pair
    assert one.sweeps is None
    np.testing.assert_array_equal(one.points, two.points)
    for a, b in zip(one.cameras, two.cameras):
        np.testing.assert_array_equal(a.image, b.image)
    (sweep,) = two.sweeps
    assert sweep.time_lag == pytest.approx(0.45) and len(sweep.points) == len(two.points)  # one point per firing
    earlier = two.lidar_input()[len(two.points):]
    assert len(earlier) > 0.5 * len(two.points)
    np.testing.assert_array_equal(np.unique(earlier[:, 4]), np.float32([0.45]))


def test_a_moving_object_is_found_where_it_was_a_lag_ago_and_a_parked_one_where_it_is(pair):
    lag, fast_seen, parked_seen = 0.45, 0, 0
    for s in (pair[1], *(generate_sample(TWO_SWEEPS, SEED, i) for i in (2, 3, 4))):
        b, earlier = s.boxes, s.lidar_input()[len(s.points):]
        speed = np.hypot(b.velocity[:, 0], b.velocity[:, 1])
        now = points_in_boxes(earlier, b.center, b.size, b.yaw).sum(axis=1)
        then_centre = b.center.copy()
        then_centre[:, :2] -= lag * b.velocity
        then = points_in_boxes(earlier, then_centre, b.size, b.yaw).sum(axis=1)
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
    old = s.lidar_input()[len(s.points):, :3] @ to_ego[:3, :3].T + to_ego[:3, 3]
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
    raw = np.array([[0.5, 0.5, 0, 9, 3], [3, 0, 1, 40, 5], [0, 4, 2, 50, 6]], dtype=np.float32)  # the first within 1 m
    shift = make_transform(np.eye(3), [-4.0, 0.0, 0.5])  # the sensor was 4 m back and 0.5 m up then
    sweep = Sweep(points=raw, sensor_to_lidar=shift, time_lag=0.45)
    assert s.lidar_input() is s.points  # one sweep: the file's columns, ring included
    cloud = replace(s, sweeps=(sweep,)).lidar_input()
    np.testing.assert_array_equal(cloud[: len(s.points), :4], s.points[:, :4])
    assert (cloud[: len(s.points), 4] == 0).all()
    np.testing.assert_array_equal(cloud[len(s.points):], np.float32([[-1, 0, 1.5, 40, 0.45], [-4, 4, 2.5, 50, 0.45]]))
    np.testing.assert_array_equal(raw[0], np.float32([0.5, 0.5, 0, 9, 3]))  # the sweep itself is untouched
    none_found = replace(s, sweeps=()).lidar_input()  # a scene's first keyframe
    assert len(none_found) == len(s.points) and (none_found[:, 4] == 0).all()
    with pytest.raises(ValueError, match="points"):
        Sweep(points=np.zeros((3, 4), np.float32), sensor_to_lidar=np.eye(4), time_lag=0.05)


def test_batch_cache_and_augmentation_carry_the_sweeps(pair):
    _, s = pair
    batch = collate([s], TWO_SWEEPS, with_targets=False)
    np.testing.assert_array_equal(batch.points[0].numpy(), s.lidar_input())
    back = sample_from_arrays(sample_to_arrays(s))
    np.testing.assert_array_equal(back.lidar_input(), s.lidar_input())
    assert (back.sweeps[0].token, back.sweeps[0].filename, back.sweeps[0].time_lag) == (
        s.sweeps[0].token, s.sweeps[0].filename, s.sweeps[0].time_lag)
    assert sample_from_arrays(sample_to_arrays(replace(s, sweeps=None))).sweeps is None
    assert sample_from_arrays(sample_to_arrays(replace(s, sweeps=()))).sweeps == ()
    a = make_transform(yaw_to_matrix(0.3) * 1.05, [1.0, -2.0, 0.0])
    moved = transform_sample(s, a)
    earlier = s.lidar_input()[len(s.points):]
    expected = earlier[:, :3].astype(np.float64) @ a[:3, :3].T + a[:3, 3]
    np.testing.assert_allclose(moved.lidar_input()[len(s.points):, :3], expected, atol=1e-4)
    np.testing.assert_array_equal(moved.sweeps[0].points, s.sweeps[0].points)  # the file's points stay


def test_a_written_multi_sweep_sample_reads_back_with_its_sweeps(tmp_path, pair):
    _, s = pair
    write_dataroot([s], tmp_path / "root")
    db = read_dataroot(tmp_path / "root")
    back = load_sample(db, 0, sweeps=2, sweep_stride=9)
    np.testing.assert_array_equal(back.points, s.points)
    np.testing.assert_array_equal(back.sweeps[0].points, s.sweeps[0].points)
    assert back.sweeps[0].time_lag == pytest.approx(0.45)
    np.testing.assert_allclose(back.sweeps[0].sensor_to_lidar, s.sweeps[0].sensor_to_lidar, atol=1e-6)
    np.testing.assert_allclose(back.lidar_input(), s.lidar_input(), atol=1e-4)
    assert load_sample(db, 0, sweeps=2, sweep_stride=1).sweeps == ()  # no sweep 50 ms back was written
    assert load_sample(db, 0).sweeps is None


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

    def earlier(loaded) -> np.ndarray:
        return loaded.lidar_input()[len(loaded.points):]

    assert load_sample(db, 0).sweeps is None
    both = load_sample(db, 0, sweeps=3)
    assert [w.token for w in both.sweeps] == ["sweep-1", "sweep-2"]
    np.testing.assert_array_equal(both.sweeps[0].points, clouds[1])  # as the file holds it
    np.testing.assert_allclose(earlier(both), np.concatenate([expected(1), expected(2)]), atol=1e-4)
    np.testing.assert_allclose(earlier(load_sample(db, 0, sweeps=2, sweep_stride=2)), expected(2), atol=1e-4)
    assert load_sample(db, 0, sweeps=2, sweep_stride=3).sweeps == ()  # the chain ends first


def _quaternion(rotation: np.ndarray) -> list[float]:
    """(w, x, y, z) of a rotation matrix (trace method; our test rotations are near identity)."""
    w = np.sqrt(max(1.0 + np.trace(rotation), 1e-12)) / 2
    return [float(w), float((rotation[2, 1] - rotation[1, 2]) / (4 * w)),
            float((rotation[0, 2] - rotation[2, 0]) / (4 * w)), float((rotation[1, 0] - rotation[0, 1]) / (4 * w))]
