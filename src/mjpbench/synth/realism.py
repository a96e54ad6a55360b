"""The realism yardstick: sweep statistics of a sample, computed the same way for synthetic and real.

The real nuScenes keyframe in shared/nuscenes-sample is the reference (DESIGN.md section 4). Every
statistic is a function of the LiDAR points, the LiDAR->ego transform and the boxes only, so one
definition serves both sources:

* ``points``: points in the sweep.
* ``ground_share``: share of points whose ego-frame height is below GROUND_HEIGHT (the ego frame's
  z = 0 is the road under the rear axle, so these are returns from the road surface, curbs and
  markings; the margin absorbs slope and sensor noise).
* ``in_box_share``: share of points inside at least one annotated box (faces included).
* ``median_range``: median horizontal distance of the points from the LiDAR (m).
* ``nonempty_voxels``: 0.1 x 0.1 x 0.2 m voxels over (-51.2, -51.2, -8)..(51.2, 51.2, 8) in the
  LiDAR frame holding at least one point.
* ``annotations``: annotated boxes.

Extra rows, because nuScenes sweeps keep returns from the ego vehicle's roof and no-return
placeholders next to the sensor (23 % of the real sample's points lie within 1 m of it; the devkit's
`remove_close(1.0)` exists for them). The synthetic LiDAR emits both too
(`mjpbench.synth.near_sensor`); these rows show the near cloud and the scene apart:

* ``near_share``: share of points within NEAR_RADIUS of the sensor (3D distance).
* ``points_beyond_1m``, ``ground_share_beyond_1m``, ``in_box_share_beyond_1m``,
  ``median_range_beyond_1m``: the same statistics over the points beyond NEAR_RADIUS only, i.e.
  over the returns from the scene itself.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mjpbench.data.geometry import apply_transform, points_in_boxes
from mjpbench.data.sample import Boxes, Sample
from mjpbench.errors import InputError
from mjpbench.presets import Preset

GROUND_HEIGHT = 0.3
NEAR_RADIUS = 1.0
VOXEL_SIZE = (0.1, 0.1, 0.2)
VOXEL_RANGE = (-51.2, -51.2, -8.0, 51.2, 51.2, 8.0)

STAT_KEYS: tuple[str, ...] = (
    "points",
    "ground_share",
    "in_box_share",
    "median_range",
    "nonempty_voxels",
    "annotations",
    "near_share",
    "points_beyond_1m",
    "ground_share_beyond_1m",
    "in_box_share_beyond_1m",
    "median_range_beyond_1m",
)


def sweep_stats(points: np.ndarray, lidar_to_ego: np.ndarray, boxes: Boxes) -> dict[str, float]:
    """The yardstick's statistics (module docstring) of one sweep with its boxes.

    >>> import numpy as np
    >>> pts = np.array([[5.0, 0.0, -1.8, 1.0, 0.0], [0.0, 12.0, 0.0, 1.0, 5.0]], dtype=np.float32)
    >>> l2e = np.eye(4); l2e[2, 3] = 1.84
    >>> s = sweep_stats(pts, l2e, Boxes.empty())
    >>> s["points"], s["ground_share"], s["median_range"], s["nonempty_voxels"]
    (2.0, 0.5, 8.5, 2.0)
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    n = len(xyz)
    if n == 0:
        return {key: 0.0 for key in STAT_KEYS} | {"annotations": float(len(boxes))}
    ego_z = apply_transform(lidar_to_ego, xyz)[:, 2]
    in_box = np.zeros(n, dtype=bool)
    for m in range(len(boxes)):
        in_box |= points_in_boxes(xyz, boxes.center[m : m + 1], boxes.size[m : m + 1], boxes.yaw[m : m + 1])[0]
    lo, hi = np.array(VOXEL_RANGE[:3]), np.array(VOXEL_RANGE[3:])
    inside = np.all((xyz >= lo) & (xyz < hi), axis=1)
    cells = np.floor((xyz[inside] - lo) / np.array(VOXEL_SIZE)).astype(np.int64)
    dims = np.round((hi - lo) / np.array(VOXEL_SIZE)).astype(np.int64)
    linear = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    ground = ego_z < GROUND_HEIGHT
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    scene = np.linalg.norm(xyz, axis=1) >= NEAR_RADIUS
    any_scene = bool(scene.any())
    return {
        "points": float(n),
        "ground_share": float(np.mean(ground)),
        "in_box_share": float(np.mean(in_box)),
        "median_range": float(np.median(horizontal)),
        "nonempty_voxels": float(len(np.unique(linear))),
        "annotations": float(len(boxes)),
        "near_share": float(1.0 - np.mean(scene)),
        "points_beyond_1m": float(scene.sum()),
        "ground_share_beyond_1m": float(np.mean(ground[scene])) if any_scene else 0.0,
        "in_box_share_beyond_1m": float(np.mean(in_box[scene])) if any_scene else 0.0,
        "median_range_beyond_1m": float(np.median(horizontal[scene])) if any_scene else 0.0,
    }


def realism_stats(sample: Sample) -> dict[str, float]:
    """`sweep_stats` of a `Sample` (synthetic or real)."""
    return sweep_stats(sample.points, sample.lidar_to_ego, sample.boxes)


def mean_stats(rows: list[dict[str, float]]) -> dict[str, float]:
    """Per-key mean over several samples' statistics."""
    if not rows:
        raise InputError("count: need at least one sample")
    return {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}


def synthetic_stats(preset: Preset, seed: int, count: int) -> tuple[dict[str, float], dict[str, float]]:
    """Mean statistics of synthetic samples 0..count-1 of `seed`, and generation speed:
    {"samples_per_s": by wall clock, "samples_per_cpu_s": by this process's CPU time (what one
    uncontended core would do)}."""
    from mjpbench.synth.generate import generate_sample

    if count < 1:
        raise InputError(f"count: must be at least 1, got {count}")
    rows = []
    wall, cpu = 0.0, 0.0
    for index in range(count):
        w0, c0 = time.perf_counter(), time.process_time()
        sample = generate_sample(preset, seed, index)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        rows.append(realism_stats(sample))
    speed = {"samples_per_s": count / wall, "samples_per_cpu_s": count / max(cpu, 1e-9)}
    return mean_stats(rows), speed


def real_stats(dataroot: str | Path, index: int = 0) -> dict[str, float]:
    """The yardstick's statistics of keyframe `index` of a nuScenes v1.0 dataroot (read with
    `mjpbench.data.nuscenes`, which raises `InputError` naming a missing or malformed file)."""
    from mjpbench.data.nuscenes import load_sample, read_dataroot

    return realism_stats(load_sample(read_dataroot(Path(dataroot)), index))


def compare(synthetic: dict[str, float], real: dict[str, float], tolerance: float = 0.3) -> list[dict]:
    """Rows (metric, synthetic, real, ratio, within) for every statistic; `within` is whether the
    ratio synthetic / real lies in [1 - tolerance, 1 + tolerance] (None where real is 0)."""
    rows = []
    for key in synthetic:
        s, r = synthetic[key], real.get(key, float("nan"))
        ratio = s / r if r else float("nan")
        within = bool(abs(ratio - 1.0) <= tolerance) if r else None
        rows.append({"metric": key, "synthetic": s, "real": r, "ratio": ratio, "within": within})
    return rows
