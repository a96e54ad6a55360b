"""The realism yardstick: exact statistics on a hand-built sweep, the real sample's figures,
determinism on synthetic samples, the comparison rows and the `scenes realism` command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.data.sample import Boxes
from mjpbench.presets import SMALL
from mjpbench.synth import generate_sample
from mjpbench.synth.realism import STAT_KEYS, compare, real_stats, realism_stats, sweep_stats, synthetic_stats

REAL = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="shared/nuscenes-sample not present beside the repository")


def _box(center, size, yaw=0.0) -> Boxes:
    return Boxes(
        center=np.array([center], dtype=float),
        size=np.array([size], dtype=float),
        yaw=np.array([yaw]),
        velocity=np.zeros((1, 2)),
        names=["car"],
        attributes=["vehicle.parked"],
        num_pts=np.zeros(1, dtype=np.int64),
    )


def test_sweep_stats_on_a_hand_built_sweep():
    # LiDAR 1.84 m above the ego origin, axes aligned with the ego frame.
    lidar_to_ego = np.eye(4)
    lidar_to_ego[2, 3] = 1.84
    points = np.array(
        [
            [3.05, 4.05, -1.85, 5, 0],  # ground (ego z -0.01)
            [3.07, 4.07, -1.83, 5, 0],  # ground, same 0.1 x 0.1 x 0.2 voxel as the point above
            [10.0, 0.0, -1.0, 20, 10],  # in the box below, ego z 0.84, range 10
            [0.0, -20.0, 2.0, 9, 30],  # a wall, range 20
            [0.3, 0.0, -0.1, 0, 20],  # next to the sensor (within 1 m)
            [60.0, 0.0, 0.0, 1, 25],  # outside the voxel range, range 60
        ],
        dtype=np.float32,
    )
    stats = sweep_stats(points, lidar_to_ego, _box([10.0, 0.0, -1.0], [2.0, 4.0, 1.5]))
    assert set(stats) == set(STAT_KEYS)
    assert stats["points"] == 6
    assert stats["ground_share"] == pytest.approx(2 / 6)
    assert stats["in_box_share"] == pytest.approx(1 / 6)
    # Horizontal ranges 5.07, 5.10, 10, 20, 0.3, 60: median of the middle two.
    assert stats["median_range"] == pytest.approx((np.hypot(3.07, 4.07) + 10.0) / 2, abs=1e-6)
    assert stats["nonempty_voxels"] == 4
    assert stats["annotations"] == 1
    assert stats["near_share"] == pytest.approx(1 / 6)
    assert stats["points_beyond_1m"] == 5
    assert stats["ground_share_beyond_1m"] == pytest.approx(2 / 5)
    assert stats["in_box_share_beyond_1m"] == pytest.approx(1 / 5)
    assert stats["median_range_beyond_1m"] == pytest.approx(10.0)


def test_ground_is_measured_in_the_ego_frame():
    # A LiDAR rolled by 90 degrees: its y axis is the ego vertical, so its own z says nothing.
    lidar_to_ego = np.eye(4)
    lidar_to_ego[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    lidar_to_ego[:3, 3] = [0.94, 0.0, 1.84]
    points = np.array(
        [
            [0.0, -1.84, 8.0, 1, 3],  # ego z 0: ground, though its LiDAR z is +8
            [0.0, -1.0, -1.84, 1, 9],  # ego z 0.84: not ground, though its LiDAR z is -1.84
            [5.0, -1.7, 0.0, 1, 9],  # ego z 0.14: ground
        ],
        dtype=np.float32,
    )
    assert sweep_stats(points, lidar_to_ego, Boxes.empty())["ground_share"] == pytest.approx(2 / 3)


def test_realism_stats_of_a_synthetic_sample_are_deterministic_and_plausible():
    a = realism_stats(generate_sample(SMALL, 3, 2))
    b = realism_stats(generate_sample(SMALL, 3, 2))
    assert a == b
    assert a["points"] == 32 * 1084  # one point per firing, like the real sensor
    assert 0.3 < a["ground_share"] < 0.85
    assert 0.0 < a["in_box_share"] < 0.2
    # Ego-roof returns and no-return placeholders within 1 m, as in the real sweep (23 %).
    assert 0.12 < a["near_share"] < 0.35


def _near_share_per_ring(points: np.ndarray) -> np.ndarray:
    near = np.linalg.norm(points[:, :3], axis=1) < 1.0
    ring = points[:, 4].astype(int)
    return np.bincount(ring, weights=near, minlength=32) / np.bincount(ring, minlength=32)


@needs_real
def test_near_sensor_points_per_ring_follow_the_real_sweep():
    from mjpbench.data.nuscenes import load_sample, read_dataroot

    real = _near_share_per_ring(load_sample(read_dataroot(REAL), 0).points)
    synthetic = np.mean([_near_share_per_ring(generate_sample(SMALL, 4, i).points) for i in range(2)], axis=0)
    # Roof returns dominate the lowest rings and rings looking at the scene have only the odd
    # dropout: both are the sensor's doing, per ring within 0.1 of the real share. The upper
    # rings' placeholders are the sky between buildings, so the skyline sets them (within 0.25).
    diff = np.abs(synthetic - real)
    assert np.all(diff[:22] < 0.1) and np.all(diff[22:] < 0.25), np.round(np.stack([synthetic, real]), 2)
    assert synthetic[:3].min() > 0.4 and synthetic[9:17].max() < 0.06 and synthetic[28:].min() > 0.15


@needs_real
def test_real_sample_figures_match_the_design_notes():
    real = real_stats(REAL)
    assert real["points"] == 34_688
    assert real["nonempty_voxels"] == 16_964
    assert real["annotations"] == 69
    assert real["median_range"] == pytest.approx(6.44, abs=0.01)
    assert real["ground_share"] == pytest.approx(0.456, abs=0.002)
    assert real["in_box_share"] == pytest.approx(0.0285, abs=0.0005)
    assert real["near_share"] == pytest.approx(0.2315, abs=0.0005)


def test_compare_rows_and_tolerance():
    rows = compare({"points": 25_000.0, "annotations": 0.0, "x": 1.0}, {"points": 20_000.0, "annotations": 69.0, "x": 0.0})
    assert rows[0] == {"metric": "points", "synthetic": 25_000.0, "real": 20_000.0, "ratio": 1.25, "within": True}
    assert rows[1]["ratio"] == 0.0 and rows[1]["within"] is False
    assert rows[2]["within"] is None and rows[2]["ratio"] != rows[2]["ratio"]
    assert compare({"points": 26_001.0}, {"points": 20_000.0})[0]["within"] is False


def test_synthetic_stats_reports_means_and_speed():
    mean, speed = synthetic_stats(SMALL, 5, 2)
    one, two = realism_stats(generate_sample(SMALL, 5, 0)), realism_stats(generate_sample(SMALL, 5, 1))
    assert mean["points"] == pytest.approx((one["points"] + two["points"]) / 2)
    assert speed["samples_per_s"] > 0 and speed["samples_per_cpu_s"] > 0


@needs_real
def test_cli_prints_the_table_and_speed():
    result = CliRunner().invoke(app, ["scenes", "realism", "--count", "1", "--seed", "2", "--real", str(REAL)])
    assert result.exit_code == 0, result.output
    for metric in ("points", "ground_share", "in_box_share", "median_range", "nonempty_voxels", "annotations"):
        assert metric in result.output
    assert "34,688" in result.output and "16,964" in result.output
    assert "samples/s" in result.output


def test_cli_bad_input_is_one_line_and_exit_code_2(tmp_path):
    runner = CliRunner()
    result = runner.invoke(app, ["scenes", "realism", "--count", "0", "--real", str(tmp_path)])
    assert result.exit_code == 2 and "--count" in result.output
    result = runner.invoke(app, ["scenes", "realism", "--count", "1", "--real", str(tmp_path / "missing")])
    assert result.exit_code == 2
    assert result.output.strip().startswith("error:") and len(result.output.strip().splitlines()) == 1
    result = runner.invoke(app, ["scenes", "realism", "--preset", "huge"])
    assert result.exit_code == 2 and "preset" in result.output
