"""`generate_sample`: one synthetic keyframe as a fully filled `mjpbench.data.sample.Sample`.

The world comes from `build_world(seed, index)` and does not depend on the preset; the preset only
sets the sensors (camera resolution, LiDAR pattern, map raster). Sensor noise has its own
generator, so every array is a pure function of (preset, seed, index).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mjpbench.data.classes import CAMERAS, MAP_LAYERS
from mjpbench.data.geometry import invert_transform, make_transform, points_in_boxes, transform_from_pose, yaw_to_matrix
from mjpbench.data.sample import Boxes, CameraView, MapRaster, Sample, Sweep
from mjpbench.presets import Preset, SensorConfig
from mjpbench.synth.rig import CAMERA_RIG, LIDAR_TOP, NATIVE_IMAGE_SIZE
from mjpbench.synth.sensors import render_camera, scan_lidar
from mjpbench.synth.raycast import BoxSet
from mjpbench.synth.world import World, build_world

# Keyframes are 0.5 s apart (nuScenes' 2 Hz); each seed gets its own stretch of time.
BASE_TIMESTAMP_US = 1_530_000_000_000_000
KEYFRAME_INTERVAL_US = 500_000
# Cameras fire around the LiDAR timestamp, as in nuScenes (offsets in microseconds).
CAMERA_TIME_OFFSETS_US = (-35_000, -27_000, -43_000, -10_000, 0, -20_000)
ROUTE_STEP_M = 5.0
# The ego drives the route at a constant speed (m/s); the LiDAR's sensor-fixed points need it.
EGO_SPEED = ROUTE_STEP_M / (KEYFRAME_INTERVAL_US * 1e-6)


def lidar_to_ego() -> np.ndarray:
    """(4, 4) LIDAR_TOP calibrated_sensor transform of the real rig."""
    return transform_from_pose(LIDAR_TOP.translation, LIDAR_TOP.rotation)


def camera_to_ego(name: str) -> np.ndarray:
    calib = CAMERA_RIG[name]
    return transform_from_pose(calib.translation, calib.rotation)


def camera_geometry(name: str, render_scale: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Intrinsic matrix and (width, height) of camera `name` rendered at `render_scale`."""
    k = np.array(CAMERA_RIG[name].intrinsic, dtype=np.float64)
    k[:2] *= render_scale
    width, height = NATIVE_IMAGE_SIZE
    return k, (int(round(width * render_scale)), int(round(height * render_scale)))


def ego_pose(seed: int, index: int) -> np.ndarray:
    """ego_to_global: sample `index` of seed `seed` lies ROUTE_STEP_M further along a straight route."""
    rng = np.random.default_rng([int(seed), 0xB0A7])
    heading = float(rng.uniform(-np.pi, np.pi))
    origin = rng.uniform(200.0, 1800.0, 2)
    xy = origin + index * ROUTE_STEP_M * np.array([np.cos(heading), np.sin(heading)])
    return make_transform(yaw_to_matrix(heading), [xy[0], xy[1], 0.0])


def map_raster(world: World, lidar_to_ego_: np.ndarray, sensors: SensorConfig) -> MapRaster:
    """The six map layers over [-map_range, map_range)^2 of the LiDAR frame at map_resolution."""
    res = sensors.map_resolution
    cells = int(round(2 * sensors.map_range / res))
    centres = -sensors.map_range + (np.arange(cells) + 0.5) * res
    xx, yy = np.meshgrid(centres, centres)  # row i <-> y, column j <-> x
    # A BEV raster is 2D: map cells with the LiDAR's yaw and position only (its small roll and
    # pitch would shift far cells by the sensor height times the tilt, not a map property).
    yaw = np.arctan2(lidar_to_ego_[1, 0], lidar_to_ego_[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    ego_x = c * xx - s * yy + lidar_to_ego_[0, 3]
    ego_y = s * xx + c * yy + lidar_to_ego_[1, 3]
    layers = world.layout.layers_xy(ego_x.ravel(), ego_y.ravel())
    return MapRaster(
        layers=layers.reshape(len(MAP_LAYERS), cells, cells),
        x_min=-sensors.map_range,
        y_min=-sensors.map_range,
        resolution=res,
    )


def count_points_in_boxes(points: np.ndarray, center: np.ndarray, size: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(M,) LiDAR points inside each box (devkit rule, faces included), testing only nearby points:
    points are sorted by x once, and each box looks at the x-slab its bounding circle spans."""
    counts = np.zeros(len(center), dtype=np.int64)
    xyz = points[:, :3].astype(np.float64)
    order = np.argsort(xyz[:, 0], kind="stable")
    xyz = xyz[order]
    xs = xyz[:, 0]
    for m in range(len(center)):
        reach = 0.5 * float(np.linalg.norm(size[m])) + 1e-6
        lo, hi = np.searchsorted(xs, [center[m, 0] - reach, center[m, 0] + reach])
        near = xyz[lo:hi]
        near = near[np.abs(near[:, 1] - center[m, 1]) <= reach]
        if len(near):
            counts[m] = int(points_in_boxes(near, center[m : m + 1], size[m : m + 1], yaw[m : m + 1]).sum())
    return counts


def world_before(world: World, lag: float) -> World:
    """The world `lag` seconds before the keyframe, in the keyframe's ego frame: every moving
    object's parts back along its velocity, the ego's own body back along the route."""
    shift = np.zeros((len(world.parts.center), 3))
    velocity = np.array([a.velocity for a in world.annotations]).reshape(-1, 2)
    owned = world.part_object >= 0
    shift[owned, :2] = -lag * velocity[world.part_object[owned]]
    shift[world.is_ego, 0] = -lag * EGO_SPEED
    parts = BoxSet(center=world.parts.center + shift, half=world.parts.half, yaw=world.parts.yaw)
    return replace(world, parts=parts)


def earlier_sweeps(world: World, lidar_to_ego_: np.ndarray, sensors: SensorConfig, token: str, timestamp: int,
                   seed: int, index: int) -> tuple[Sweep, ...]:
    """The sweeps before the keyframe (`SensorConfig.sweep_lags`), nearest first, each as its file
    holds it with where its sensor was relative to the keyframe's.

    Each is scanned from where the sensor was then (the ego `lag * EGO_SPEED` back along its route)
    in the world as it was then (`world_before`), with its own noise generator, so the keyframe's
    points and images are the same with or without earlier sweeps."""
    sweeps = []
    ego_to_lidar = invert_transform(lidar_to_ego_)
    for j, lag in enumerate(sensors.sweep_lags, start=1):
        sensor_then = lidar_to_ego_.copy()
        sensor_then[0, 3] -= lag * EGO_SPEED
        rng = np.random.default_rng([int(seed), int(index), 0x5E45, j])
        scan = scan_lidar(world_before(world, lag), sensor_then, sensors, rng, ego_speed=EGO_SPEED)
        time_us = timestamp - int(round(lag * 1e6))
        sweeps.append(Sweep(points=scan.points, sensor_to_lidar=ego_to_lidar @ sensor_then, time_lag=lag,
                            token=f"{token}-LIDAR_TOP-sweep{j}", filename=f"sweeps/LIDAR_TOP/{token}__LIDAR_TOP__{time_us}.pcd.bin"))
    return tuple(sweeps)


def boxes_in_lidar(world: World, lidar_to_ego_: np.ndarray, points: np.ndarray, seed: int, index: int) -> Boxes:
    """The world's annotations as LiDAR-frame `Boxes`, with num_pts counted in `points`."""
    ann = world.annotations
    if not ann:
        return Boxes.empty()
    ego_to_lidar = invert_transform(lidar_to_ego_)
    rot = ego_to_lidar[:3, :3]
    center_e = np.array([a.center for a in ann])
    center = center_e @ rot.T + ego_to_lidar[:3, 3]
    heading = np.array([[np.cos(a.yaw), np.sin(a.yaw), 0.0] for a in ann]) @ rot.T
    yaw = np.arctan2(heading[:, 1], heading[:, 0])
    velocity = (np.array([[a.velocity[0], a.velocity[1], 0.0] for a in ann]) @ rot.T)[:, :2]
    size = np.array([a.size for a in ann])
    return Boxes(
        center=center,
        size=size,
        yaw=yaw,
        velocity=velocity,
        names=[a.name for a in ann],
        attributes=[a.attribute for a in ann],
        num_pts=count_points_in_boxes(points, center, size, yaw),
        tokens=[f"synth-{seed}-{index}-ann{k:03d}" for k in range(len(ann))],
    )


def generate_sample(preset: Preset, seed: int, index: int) -> Sample:
    """Synthetic keyframe `index` of the set `seed`, sensors as configured by `preset`.

    Deterministic: the same (preset, seed, index) gives bitwise-identical arrays.

    >>> from mjpbench.presets import SMALL
    >>> s = generate_sample(SMALL, seed=0, index=0)
    >>> s.camera("CAM_FRONT").size, s.points.shape[1], s.source
    ((256, 144), 5, 'synthetic')
    """
    world = build_world(seed, index)
    sensors = preset.sensors
    l2e = lidar_to_ego()
    noise = np.random.default_rng([int(seed), int(index), 0x5E45])
    scan = scan_lidar(world, l2e, sensors, noise, ego_speed=EGO_SPEED)
    e2g = ego_pose(seed, index)
    token = f"synth-{seed}-{index}"
    timestamp = BASE_TIMESTAMP_US + int(seed) % 1000 * 10**9 + int(index) * KEYFRAME_INTERVAL_US
    cameras = []
    for name, offset in zip(CAMERAS, CAMERA_TIME_OFFSETS_US):
        c2e = camera_to_ego(name)
        intrinsic, size = camera_geometry(name, sensors.render_scale)
        image = render_camera(world, c2e, intrinsic, size, noise)
        cam_time = timestamp + offset
        cameras.append(
            CameraView(
                name=name,
                image=image,
                intrinsic=intrinsic,
                lidar_to_camera=invert_transform(c2e) @ l2e,
                camera_to_ego=c2e,
                ego_to_global=e2g,
                token=f"{token}-{name}",
                filename=f"samples/{name}/{token}__{name}__{cam_time}.jpg",
                timestamp=cam_time,
            )
        )
    return Sample(
        token=token,
        cameras=cameras,
        points=scan.points,
        lidar_to_ego=l2e,
        ego_to_global=e2g,
        boxes=boxes_in_lidar(world, l2e, scan.points, seed, index),
        bev_map=map_raster(world, l2e, sensors),
        sweeps=earlier_sweeps(world, l2e, sensors, token, timestamp, seed, index) if sensors.lidar_sweeps > 1 else None,
        source="synthetic",
        scene=f"synth-{seed}-scene-{index:05d}",
        timestamp=timestamp,
        lidar_token=f"{token}-LIDAR_TOP",
        lidar_filename=f"samples/LIDAR_TOP/{token}__LIDAR_TOP__{timestamp}.pcd.bin",
    )
