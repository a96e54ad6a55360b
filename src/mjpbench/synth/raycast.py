"""First-hit ray casting of a ray grid against upright oriented boxes and the ground plane z = 0.

Both sensors are ray grids with one origin: a pinhole camera (rows x columns of pixels) and a
spinning LiDAR (rings x azimuth steps). Testing every ray against every box would cost rays x boxes;
instead each box is tested only against the rays of a conservative *window* of the grid that its
corners span (pixel rectangle for a camera, ring x azimuth range for the LiDAR). Per window the
slab test runs in the box's own frame, vectorised in numpy, and a depth buffer keeps the nearest hit.

All geometry here is in the ego frame (x forward, y left, z up, ground at z = 0); boxes rotate
about z only (yaw), which is all the world needs.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

NO_HIT = -2
GROUND = -1
# Rays that start inside a box or graze it closer than this are not hits (self-intersection guard).
MIN_T = 1e-4

Window = tuple  # a numpy index into a (rows, cols) grid: (slice, slice) or np.ix_(rows, cols)


@dataclass
class BoxSet:
    """K upright boxes: center (K, 3), half extents (K, 3) along the local (length, width, height)
    axes, yaw (K,) of the length axis about z."""

    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.yaw)

    def corners(self) -> np.ndarray:
        """(K, 8, 3) corners in the ego frame."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = signs[None, :, :] * self.half[:, None, :]
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        x = c * local[..., 0] - s * local[..., 1]
        y = s * local[..., 0] + c * local[..., 1]
        return np.stack([x, y, local[..., 2]], axis=-1) + self.center[:, None, :]

    def footprint_distance(self, xy: np.ndarray) -> np.ndarray:
        """(K,) horizontal distance from one ego-frame point (2,) to each box's footprint (0 inside)."""
        rel = np.asarray(xy, dtype=np.float64)[None, :] - self.center[:, :2]
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        along = np.abs(c * rel[:, 0] + s * rel[:, 1]) - self.half[:, 0]
        across = np.abs(-s * rel[:, 0] + c * rel[:, 1]) - self.half[:, 1]
        return np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))

    def normals(self, box: np.ndarray, face: np.ndarray) -> np.ndarray:
        """(N, 3) outward ego-frame normals of faces `face` (axis * 2 + positive side) of boxes `box`."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        zero, one = np.zeros_like(c), np.ones_like(c)
        # (K, 6, 3): faces -x, +x, -y, +y, -z, +z of every box, looked up per hit.
        table = np.stack(
            [
                np.stack([-c, -s, zero], -1),
                np.stack([c, s, zero], -1),
                np.stack([s, -c, zero], -1),
                np.stack([-s, c, zero], -1),
                np.stack([zero, zero, -one], -1),
                np.stack([zero, zero, one], -1),
            ],
            axis=1,
        )
        return table[box, face]

    def to_local(self, box: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N, 3) ego-frame points expressed in the frames of boxes `box` (origin at the centre)."""
        rel = points - self.center[box]
        c, s = np.cos(self.yaw[box]), np.sin(self.yaw[box])
        return np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=-1)


@dataclass
class Hits:
    """Per-ray first hit: distance `t` along the unit ray (inf if none), what was hit (box index,
    GROUND or NO_HIT) and which box face (axis * 2 + positive side; -1 otherwise)."""

    t: np.ndarray
    kind: np.ndarray
    face: np.ndarray


# Windows with fewer rays than this are tested together in one vectorised batch: per-window numpy
# call overhead, not arithmetic, dominates small windows (most boxes are small and far away).
BATCH_WINDOW_RAYS = 2048


def _window_size(window: Window) -> int:
    rows, cols = window
    n_rows = rows.stop - rows.start if isinstance(rows, slice) else rows.size
    n_cols = cols.stop - cols.start if isinstance(cols, slice) else cols.size
    return int(n_rows * n_cols)


def _flat_indices(window: Window, n_cols: int) -> np.ndarray:
    """Flat (row * n_cols + col) ray indices of a window."""
    rows, cols = window
    if isinstance(rows, slice):
        rows = np.arange(rows.start, rows.stop)[:, None]
    if isinstance(cols, slice):
        cols = np.arange(cols.start, cols.stop)[None, :]
    return (rows * n_cols + cols).ravel()


def _slab(o_local, d_local, half_lo, half_hi):
    """Slab test: entry distance, exit distance and per-axis entry distances. `half_lo/hi` are
    the per-axis (-half - o) and (half - o) numerators, already in the rays' dtype."""
    t_near = t_far = None
    enters = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            inv = 1.0 / d_local[axis]
            ta = half_lo[axis] * inv
            tb = half_hi[axis] * inv
            enter, leave = np.minimum(ta, tb), np.maximum(ta, tb)
            enters.append(enter)
            t_near = enter if t_near is None else np.maximum(t_near, enter)
            t_far = leave if t_far is None else np.minimum(t_far, leave)
    return t_near, t_far, enters


def _entry_face(enters, d_local, hit, near_hit) -> np.ndarray:
    """Face index (axis * 2 + positive side) where the rays `hit` entered: the slab entered last,
    from its positive side when the ray runs towards -axis."""
    axis = np.where(enters[0][hit] == near_hit, 0, np.where(enters[1][hit] == near_hit, 1, 2))
    d_axis = np.choose(axis, [d_local[0][hit], d_local[1][hit], d_local[2][hit]])
    return (axis * 2 + (d_axis < 0)).astype(np.int8)


def cast(
    origin: np.ndarray,
    dirs: np.ndarray,
    boxes: BoxSet,
    windows: Iterable[tuple[int, Window]],
    max_t: float,
) -> Hits:
    """Nearest hit of every ray `origin + t * dirs[r, c]` (dirs unit, (R, C, 3)) within `max_t`.

    `windows` yields (box index, window) pairs: the box is tested against those rays only, so the
    windows must cover every ray that can hit the box (the callers' windows are conservative).
    Large windows are visited nearest box first, and a box whose window is already filled with
    nearer hits is skipped (its horizontal distance bounds any hit distance from below); small
    windows are then tested all at once. float32 rays stay float32 throughout.
    """
    grid = dirs.shape[:2]
    n_cols = grid[1]
    t = np.full(grid, np.inf, dtype=np.float64)
    kind = np.full(grid, NO_HIT, dtype=np.int32)
    face = np.full(grid, -1, dtype=np.int8)
    # Components as separate 2D arrays: numpy reduces over a length-3 last axis slowly.
    dx, dy, dz = (np.ascontiguousarray(dirs[..., i]) for i in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dz < -1e-9, -float(origin[2]) / dz.astype(np.float64), np.inf)
    ground = t_ground <= max_t
    t[ground] = t_ground[ground]
    kind[ground] = GROUND
    windows = list(windows)
    if not windows:
        return Hits(t=t, kind=kind, face=face)
    lower_bound = boxes.footprint_distance(origin[:2])
    windows = [(k, w) for k, w in windows if lower_bound[k] <= max_t and _window_size(w) > 0]
    large = [(k, w) for k, w in windows if _window_size(w) >= BATCH_WINDOW_RAYS]
    small = [(k, w) for k, w in windows if _window_size(w) < BATCH_WINDOW_RAYS]
    for k, window in sorted(large, key=lambda kw: lower_bound[kw[0]]):
        t_window = t[window]
        if t_window.max() <= lower_bound[k]:
            continue
        # Python floats keep float32 rays in float32 (numpy scalars would promote to float64).
        c, s = float(np.cos(boxes.yaw[k])), float(np.sin(boxes.yaw[k]))
        rel = [float(v) for v in origin - boxes.center[k]]
        o_local = (c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2])
        wx, wy = dx[window], dy[window]
        d_local = (c * wx + s * wy, -s * wx + c * wy, dz[window])
        half = [float(v) for v in boxes.half[k]]
        lo = [-half[a] - o_local[a] for a in range(3)]
        hi = [half[a] - o_local[a] for a in range(3)]
        t_near, t_far, enters = _slab(o_local, d_local, lo, hi)
        hit = (t_near <= t_far) & (t_near > MIN_T) & (t_near < t_window) & (t_near <= max_t)
        if not hit.any():
            continue
        near_hit = t_near[hit]
        t_window[hit] = near_hit
        kind_window = kind[window]
        kind_window[hit] = k
        face_window = face[window]
        face_window[hit] = _entry_face(enters, d_local, hit, near_hit)
        # Write back (a no-op for slice windows, needed for the LiDAR's index-array windows).
        t[window], kind[window], face[window] = t_window, kind_window, face_window
    if small:
        flat = [_flat_indices(w, n_cols) for _, w in small]
        ray = np.concatenate(flat)
        box = np.repeat(np.array([k for k, _ in small]), [len(f) for f in flat])
        dtype = dirs.dtype
        c, s = np.cos(boxes.yaw)[box], np.sin(boxes.yaw)[box]
        rel = origin - boxes.center[box]
        o_local = (c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2])
        cf, sf = c.astype(dtype), s.astype(dtype)
        wx, wy, wz = dx.ravel()[ray], dy.ravel()[ray], dz.ravel()[ray]
        d_local = (cf * wx + sf * wy, -sf * wx + cf * wy, wz)
        half = boxes.half[box]
        lo = [(-half[:, a] - o_local[a]).astype(dtype) for a in range(3)]
        hi = [(half[:, a] - o_local[a]).astype(dtype) for a in range(3)]
        t_near, t_far, enters = _slab(o_local, d_local, lo, hi)
        t_flat, kind_flat, face_flat = t.reshape(-1), kind.reshape(-1), face.reshape(-1)
        hit = (t_near <= t_far) & (t_near > MIN_T) & (t_near < t_flat[ray]) & (t_near <= max_t)
        if hit.any():
            near_hit = t_near[hit]
            faces = _entry_face(enters, d_local, hit, near_hit)
            ray_hit, box_hit = ray[hit], box[hit]
            # Nearest hit per ray: sort by (ray, distance), keep the first of each ray.
            order = np.lexsort((near_hit, ray_hit))
            ray_hit, near_hit, box_hit, faces = ray_hit[order], near_hit[order], box_hit[order], faces[order]
            first = np.ones(len(ray_hit), dtype=bool)
            first[1:] = ray_hit[1:] != ray_hit[:-1]
            t_flat[ray_hit[first]] = near_hit[first]
            kind_flat[ray_hit[first]] = box_hit[first]
            face_flat[ray_hit[first]] = faces[first]
    return Hits(t=t, kind=kind, face=face)


def pinhole_windows(
    boxes: BoxSet, origin: np.ndarray, ego_to_camera: np.ndarray, intrinsic: np.ndarray, size: tuple[int, int]
) -> list[tuple[int, Window]]:
    """Pixel rectangles (one per box in view) bounding each box's projected corners, 1 px margin.

    A box straddling the image plane gets the whole image (projections of points behind the
    camera say nothing about where the box's visible part lands).
    """
    width, height = size
    corners = boxes.corners() - origin  # (K, 8, 3)
    cam = corners @ ego_to_camera.T  # rotation only
    z = cam[..., 2]
    out: list[tuple[int, Window]] = []
    in_front = z > 0.05
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsic[0, 0] * cam[..., 0] / z + intrinsic[0, 2]
        v = intrinsic[1, 1] * cam[..., 1] / z + intrinsic[1, 2]
    for k in range(len(boxes)):
        if not in_front[k].any():
            continue
        if not in_front[k].all():
            out.append((k, (slice(0, height), slice(0, width))))
            continue
        c0 = max(int(np.floor(u[k].min())) - 1, 0)
        c1 = min(int(np.ceil(u[k].max())) + 2, width)
        r0 = max(int(np.floor(v[k].min())) - 1, 0)
        r1 = min(int(np.ceil(v[k].max())) + 2, height)
        if c0 < c1 and r0 < r1:
            out.append((k, (slice(r0, r1), slice(c0, c1))))
    return out


def spherical_windows(
    boxes: BoxSet,
    origin: np.ndarray,
    ego_to_sensor: np.ndarray,
    elevations: np.ndarray,
    azimuth_steps: int,
    max_range: float,
    margin: float = np.radians(2.0),
) -> list[tuple[int, Window]]:
    """Ring x azimuth index windows per box for a spinning LiDAR whose column j looks at azimuth
    2*pi*j/azimuth_steps and whose ring i at `elevations[i]` (ascending), both in the sensor frame.

    Elevation bounds use the nearest and farthest footprint distance with the top and bottom
    heights, which bounds the box's true elevation span; `margin` covers the sensor's small tilt
    against the ego frame.
    """
    out: list[tuple[int, Window]] = []
    near = boxes.footprint_distance(origin[:2])
    corners = (boxes.corners() - origin) @ ego_to_sensor.T  # (K, 8, 3) sensor frame
    rho = np.hypot(corners[..., 0], corners[..., 1])
    far = rho.max(axis=1)
    top = boxes.center[:, 2] + boxes.half[:, 2] - origin[2]
    bottom = boxes.center[:, 2] - boxes.half[:, 2] - origin[2]
    step = 2 * np.pi / azimuth_steps
    all_columns = np.arange(azimuth_steps)
    for k in range(len(boxes)):
        if near[k] > max_range:
            continue
        near_k = max(near[k], 1e-6)
        el_hi = np.arctan2(top[k], near_k if top[k] > 0 else far[k])
        el_lo = np.arctan2(bottom[k], near_k if bottom[k] < 0 else far[k])
        r0 = int(np.searchsorted(elevations, el_lo - margin, side="left"))
        r1 = int(np.searchsorted(elevations, el_hi + margin, side="right"))
        if r0 >= r1:
            continue
        rows = np.arange(r0, r1)
        if near[k] < 0.5:
            columns = all_columns  # the sensor stands over (or next to) this box
        else:
            az = np.arctan2(corners[k, :, 1], corners[k, :, 0])
            centre = np.arctan2(corners[k, :, 1].mean(), corners[k, :, 0].mean())
            rel = np.angle(np.exp(1j * (az - centre)))
            lo, hi = centre + rel.min() - margin, centre + rel.max() + margin
            columns = np.arange(int(np.floor(lo / step)), int(np.ceil(hi / step)) + 1) % azimuth_steps
        out.append((k, np.ix_(rows, columns)))
    return out
