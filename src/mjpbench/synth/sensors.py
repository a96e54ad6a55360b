"""The two sensors of the synthetic world: pinhole cameras and a 32-ring spinning LiDAR.

Both ray-cast the same `World` (`mjpbench.synth.raycast`), so what a camera sees and where the
LiDAR's points land agree by construction. Noise comes from a generator the caller passes in.

The LiDAR writes a point for every firing, as the real nuScenes sensor does: returns from the
scene, returns from the ego vehicle's own roof, and near-sensor placeholders for rays without an
echo (`mjpbench.synth.near_sensor` says what the real sensor emits and how it was fitted).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import functools

import numpy as np

from mjpbench.presets import SensorConfig
from mjpbench.synth import appearance as look
from mjpbench.synth import near_sensor as near
from mjpbench.synth.raycast import GROUND, NO_HIT, BoxSet, Hits, cast, pinhole_windows, spherical_windows
from mjpbench.synth.world import World

CAMERA_MAX_DEPTH = 600.0
# Pixels per cast call: bounds the temporary arrays of the slab tests on large images.
CAMERA_PIXEL_CHUNK = 400_000
LIDAR_RANGE_NOISE = 0.02  # metres (HDL-32E: +-2 cm)
LIDAR_BASE_DROPOUT = 0.015
LIDAR_FAR_DROPOUT = 0.25  # extra dropout probability at max range, growing with range squared
# Intensity = gain * reflectivity * incidence term * log-normal speckle; gain and speckle are fitted
# to the real sample's intensity percentiles (10/50/90/99 %: 4, 12, 44, 88 beyond 1 m).
LIDAR_GAIN = 1.3
LIDAR_SPECKLE = 0.5
LIDAR_DARK_DROPOUT = 0.6  # extra dropout on a part of reflectivity 0, decaying with reflectivity
LIDAR_DARK_REFLECTIVITY = 8.0


def _hash_noise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) per integer lattice cell (a, b): texture grain."""
    return np.mod(np.sin(a * 12.9898 + b * 78.233) * 43758.5453, 1.0)


def _shade_boxes(world: World, kind: np.ndarray, face: np.ndarray, points: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N, 3) colours of box hits: base colour, Lambert + ambient light, facade windows, leaf grain."""
    color = world.part_color[kind].astype(np.float32)
    normal = world.parts.normals(kind, face.astype(np.int64))
    light = 0.5 + 0.5 * np.clip(normal @ world.sun, 0.0, None) + 0.08 * normal[:, 2]
    texture = world.part_texture[kind]
    facade = np.flatnonzero((texture == look.FACADE) & (face < 4))  # windows on the side faces
    if len(facade):
        k = kind[facade]
        rel_x = points[facade, 0] - world.parts.center[k, 0]
        rel_y = points[facade, 1] - world.parts.center[k, 1]
        c, s = np.cos(world.parts.yaw[k]), np.sin(world.parts.yaw[k])
        # The horizontal coordinate along the face: local y on the +-x faces, local x on +-y.
        across = np.where(face[facade] < 2, c * rel_y - s * rel_x, c * rel_x + s * rel_y)
        z = points[facade, 2]
        top = world.parts.center[k, 2] + world.parts.half[k, 2]
        u, v = np.mod(across / 3.0, 1.0), np.mod(z / 3.3, 1.0)
        window = (u > 0.25) & (u < 0.75) & (v > 0.35) & (v < 0.8) & (z > 1.8) & (z < top - 0.6)
        glass = facade[window]
        color[glass] = 0.35 * color[glass] + 0.65 * np.array([0.16, 0.2, 0.26], dtype=np.float32)
    foliage = texture == look.FOLIAGE
    if foliage.any():
        p = np.floor(points[foliage] * 2.5)
        grain = _hash_noise(p[:, 0] + 7.0 * p[:, 2], p[:, 1])
        color[foliage] *= (0.7 + 0.6 * grain)[:, None]
    return color * light[:, None].astype(np.float32)


@functools.lru_cache(maxsize=12)
def _camera_rays(rotation: bytes, intrinsic: bytes, width: int, r0: int, n_rows: int) -> np.ndarray:
    """(n_rows, width, 3) float32 unit ego-frame rays of image rows r0.. (cached: the rig is fixed,
    so the six small cameras' rays are computed once per process)."""
    rot = np.frombuffer(rotation, dtype=np.float64).reshape(3, 3)
    inv_k = np.linalg.inv(np.frombuffer(intrinsic, dtype=np.float64).reshape(3, 3))
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(r0, r0 + n_rows, dtype=np.float64))
    dirs = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ (rot @ inv_k).T
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    out = dirs.astype(np.float32)
    out.flags.writeable = False
    return out


def _camera_chunks(
    world: World, camera_to_ego: np.ndarray, intrinsic: np.ndarray, size: tuple[int, int]
) -> Iterator[tuple[np.ndarray, np.ndarray, Hits, np.ndarray]]:
    """Ray-cast the image in row chunks: yields (rows, rays (n, W, 3), hits, part index of each
    hit kind >= 0). The ego vehicle's parts are left out: the cameras sit on its roof."""
    width, height = size
    rotation = camera_to_ego[:3, :3]
    origin = camera_to_ego[:3, 3].astype(np.float64)
    visible = np.flatnonzero(~world.is_ego)
    parts = world.parts
    sub_parts = BoxSet(center=parts.center[visible], half=parts.half[visible], yaw=parts.yaw[visible])
    row_chunk = max(1, CAMERA_PIXEL_CHUNK // width)
    for r0 in range(0, height, row_chunk):
        rows = np.arange(r0, min(r0 + row_chunk, height))
        dirs = _camera_rays(rotation.tobytes(), intrinsic.tobytes(), width, r0, len(rows))
        # Windows are pixel rectangles of the full image; shift them into this chunk of rows.
        chunk_intrinsic = intrinsic.copy()
        chunk_intrinsic[1, 2] -= r0
        windows = pinhole_windows(sub_parts, origin, rotation.T, chunk_intrinsic, (width, len(rows)))
        yield rows, dirs, cast(origin, dirs, sub_parts, windows, CAMERA_MAX_DEPTH), visible


def camera_hits(world: World, camera_to_ego: np.ndarray, intrinsic: np.ndarray, size: tuple[int, int]) -> Hits:
    """Per-pixel first hit (distance along the unit ray, world part index / GROUND / NO_HIT)."""
    width, height = size
    t = np.empty((height, width))
    kind = np.empty((height, width), dtype=np.int32)
    face = np.empty((height, width), dtype=np.int8)
    for rows, _dirs, hits, visible in _camera_chunks(world, camera_to_ego, intrinsic, size):
        t[rows], face[rows] = hits.t, hits.face
        kind[rows] = np.where(hits.kind >= 0, visible[np.maximum(hits.kind, 0)], hits.kind)
    return Hits(t=t, kind=kind, face=face)


def render_camera(
    world: World,
    camera_to_ego: np.ndarray,
    intrinsic: np.ndarray,
    size: tuple[int, int],
    rng: np.random.Generator,
    noise_sigma: float = 0.012,
) -> np.ndarray:
    """(H, W, 3) uint8 RGB image of the world; pixel (row i, column j) looks through (u, v) = (j, i)."""
    width, height = size
    origin = camera_to_ego[:3, 3].astype(np.float64)
    image = np.empty((height, width, 3), dtype=np.float32)
    for rows, dirs, hits, visible in _camera_chunks(world, camera_to_ego, intrinsic, size):
        flat_dirs = dirs.reshape(-1, 3)
        t = hits.t.reshape(-1)
        kind = hits.kind.reshape(-1)
        face = hits.face.reshape(-1)
        color = np.empty((len(t), 3), dtype=np.float32)
        # Sky: a gradient from a pale horizon to a blue zenith; rays that miss below it see haze.
        sky = kind == NO_HIT
        up = np.clip(flat_dirs[sky, 2], 0.0, 1.0) ** 0.6
        color[sky] = look.SKY_HORIZON * (1 - up[:, None]) + look.SKY_ZENITH * up[:, None]
        ground = kind == GROUND
        if ground.any():
            p = origin + t[ground, None] * flat_dirs[ground]
            material = world.layout.ground_material(p[:, :2])
            grain = _hash_noise(np.floor(p[:, 0] * 4.0), np.floor(p[:, 1] * 4.0))
            light = 0.62 + 0.38 * world.sun[2]
            color[ground] = look.GROUND_COLOR[material] * ((0.88 + 0.24 * grain) * light)[:, None]
        boxes = kind >= 0
        if boxes.any():
            p = origin + t[boxes, None] * flat_dirs[boxes]
            color[boxes] = _shade_boxes(world, visible[kind[boxes]], face[boxes], p, flat_dirs[boxes])
        # Distance haze on everything but the sky (whose distance is infinite).
        fade = np.exp(np.where(sky, 0.0, -t / look.FOG_DISTANCE)).astype(np.float32)[:, None]
        color = color * fade + look.HAZE.astype(np.float32) * (1 - fade)
        image[rows] = color.reshape(len(rows), width, 3)
    image += rng.standard_normal(image.shape, dtype=np.float32) * np.float32(noise_sigma)
    np.clip(image, 0.0, 1.0, out=image)
    return (image * np.float32(255.0) + np.float32(0.5)).astype(np.uint8)


# `LidarScan.hit_part` of a no-return placeholder (ground is -1, a part its index >= 0).
PLACEHOLDER = NO_HIT


@dataclass
class LidarScan:
    """One sweep: points (N, 5) float32 in the LiDAR frame (x, y, z, intensity, ring), one per
    firing in firing order (azimuth-major: all rings at one azimuth, then the next), and per point
    what it is: `hit_part` (the part index hit, ego-body parts included; -1 for the ground;
    PLACEHOLDER for a no-return placeholder) and `ground_material` (`mjpbench.synth.layout` id,
    -1 for everything but the ground)."""

    points: np.ndarray
    hit_part: np.ndarray
    ground_material: np.ndarray


def lidar_directions(sensors: SensorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ring elevations (rings,) in radians, ascending (ring 0 lowest, as in nuScenes), and unit ray
    directions (rings, azimuth_steps, 3) in the LiDAR frame."""
    elevations = np.radians(np.linspace(sensors.lidar_fov_deg[0], sensors.lidar_fov_deg[1], sensors.lidar_rings))
    azimuths = 2 * np.pi * np.arange(sensors.lidar_azimuth_steps) / sensors.lidar_azimuth_steps
    el, az = np.meshgrid(elevations, azimuths, indexing="ij")
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    return elevations, dirs


def scan_lidar(
    world: World, lidar_to_ego: np.ndarray, sensors: SensorConfig, rng: np.random.Generator, ego_speed: float = 0.0
) -> LidarScan:
    """A sweep as the real nuScenes LiDAR writes it: one point per firing (rings x azimuth steps).

    A ray whose first hit is the scene gives a return with range noise and a material intensity,
    unless it drops out (base rate, growing with range, more on dark surfaces). A ray blocked by
    the ego vehicle's body gives a body return on it, or per ring sometimes none. Every ray
    without a return (sky, beyond `lidar_max_range`, dropped out) gives a placeholder point at the
    sensor. Body returns and placeholders are fixed to the sensor, so they get the shift that
    nuScenes' motion compensation gives them at `ego_speed` m/s (`mjpbench.synth.near_sensor`).
    """
    rotation = lidar_to_ego[:3, :3]
    origin = lidar_to_ego[:3, 3].astype(np.float64)
    elevations, dirs_lidar = lidar_directions(sensors)
    dirs = dirs_lidar @ rotation.T
    windows = spherical_windows(
        world.parts, origin, rotation.T, elevations, sensors.lidar_azimuth_steps, sensors.lidar_max_range
    )
    hits = cast(origin, dirs, world.parts, windows, sensors.lidar_max_range)
    # Azimuth-major order, as the sensor fires: all rings at one azimuth, then the next azimuth.
    t_all = hits.t.T.reshape(-1)
    kind_all = hits.kind.T.reshape(-1)
    lidar_all = dirs_lidar.transpose(1, 0, 2).reshape(-1, 3)
    ring_all = np.tile(np.arange(sensors.lidar_rings), sensors.lidar_azimuth_steps)
    column_all = np.repeat(np.arange(sensors.lidar_azimuth_steps), sensors.lidar_rings)
    n_rays = len(t_all)
    on_ego = (kind_all >= 0) & world.is_ego[np.maximum(kind_all, 0)]
    scene_hit = (kind_all != NO_HIT) & ~on_ego
    p_drop = LIDAR_BASE_DROPOUT + LIDAR_FAR_DROPOUT * np.minimum(t_all / sensors.lidar_max_range, 1.0) ** 2
    # Dark surfaces (tyres, paint, glass) often return nothing: extra dropout on low reflectivity.
    on_part = kind_all >= 0
    p_drop[on_part] += LIDAR_DARK_DROPOUT * np.exp(-world.part_reflectivity[kind_all[on_part]] / LIDAR_DARK_REFLECTIVITY)
    keep = scene_hit & (rng.random(n_rays) >= p_drop)
    t, kind, face = t_all[keep], kind_all[keep], hits.face.T.reshape(-1)[keep]
    flat_dirs = dirs.transpose(1, 0, 2).reshape(-1, 3)[keep]
    flat_lidar = lidar_all[keep]
    hit_points = origin + t[:, None] * flat_dirs
    reflectivity = np.empty(len(t))
    cos_incidence = np.empty(len(t))
    ground = kind == GROUND
    material = np.full(len(t), -1, dtype=np.int64)
    material[ground] = world.layout.ground_material(hit_points[ground, :2])
    reflectivity[ground] = look.GROUND_REFLECTIVITY[material[ground]]
    cos_incidence[ground] = np.abs(flat_dirs[ground, 2])
    boxes = ~ground
    reflectivity[boxes] = world.part_reflectivity[kind[boxes]]
    normals = world.parts.normals(kind[boxes], face[boxes].astype(np.int64))
    cos_incidence[boxes] = np.abs(np.sum(normals * flat_dirs[boxes], axis=-1))
    intensity = LIDAR_GAIN * reflectivity * (0.55 + 0.45 * cos_incidence) * rng.lognormal(0.0, LIDAR_SPECKLE, len(t))
    intensity = np.clip(np.round(intensity), 0, 255)
    measured = t + rng.normal(0.0, LIDAR_RANGE_NOISE, len(t))

    points = np.empty((n_rays, 5), dtype=np.float32)
    points[:, 4] = ring_all
    points[keep, :3] = measured[:, None] * flat_lidar
    points[keep, 3] = intensity
    hit_part = np.full(n_rays, PLACEHOLDER, dtype=np.int64)
    hit_part[keep] = np.where(ground, -1, kind)
    ground_material = np.full(n_rays, -1, dtype=np.int64)
    ground_material[keep] = material

    # Sensor-fixed points draw from a child generator: the scene's draws above, and the camera
    # noise the caller draws next from `rng`, stay what they were without them.
    near_rng = rng.spawn(1)[0]
    body = on_ego & (near_rng.random(n_rays) >= near.ego_no_return_probability(ring_all))
    placeholder = ~keep & ~body
    offsets = near.compensation_offsets(lidar_to_ego, column_all, sensors.lidar_azimuth_steps, ego_speed)
    body_range = t_all[body] + near_rng.normal(0.0, LIDAR_RANGE_NOISE, int(body.sum()))
    points[body, :3] = body_range[:, None] * lidar_all[body] + offsets[body]
    points[body, 3] = near.body_intensity(near_rng, int(body.sum()))
    hit_part[body] = kind_all[body]
    points[placeholder, :3] = offsets[placeholder]
    # A scene hit that dropped out had a (rejected) weak echo; sky and blocked rays had none.
    points[placeholder, 3] = near.placeholder_intensity(near_rng, ring_all[placeholder], scene_hit[placeholder])
    return LidarScan(points=points, hit_part=hit_part, ground_material=ground_material)
