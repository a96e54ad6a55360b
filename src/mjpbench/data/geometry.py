"""Small geometry helpers shared by the nuScenes I/O, the pictures and the models.

Conventions (those of the nuScenes devkit and `mjpbench.data.sample`):

* Quaternions are (w, x, y, z), as in the nuScenes tables and pyquaternion.
* Transforms are 4x4 homogeneous matrices named `a_to_b`, mapping points in frame a to frame b.
* Boxes are given as gravity centers (M, 3), sizes (M, 3) = (w, l, h) and yaw (M,) about z, with
  the box's length along (cos yaw, sin yaw).

Examples:
    >>> import numpy as np
    >>> t = transform_from_pose([1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    >>> apply_transform(t, np.zeros((1, 3))).tolist()
    [[1.0, 2.0, 3.0]]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def quaternion_to_matrix(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of the quaternion (w, x, y, z); the quaternion is normalized first
    (pyquaternion does the same, and release tables hold unit quaternions only to ~1e-16)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a (3, 3) rotation matrix.

    Shepperd's method: branch on the largest diagonal term so the square root is never taken of a
    number near zero, which keeps full precision for every rotation.
    """
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def yaw_to_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation about z by `yaw` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrix_to_yaw(rotation: np.ndarray) -> float:
    """Heading of the rotated x axis in the xy plane: the yaw of a ZYX (yaw-pitch-roll)
    decomposition, i.e. devkit `Quaternion.yaw_pitch_roll[0]`."""
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def make_transform(rotation: np.ndarray, translation: Sequence[float] | np.ndarray) -> np.ndarray:
    """(4, 4) transform x -> rotation @ x + translation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(translation, dtype=np.float64)
    return t


def transform_from_pose(translation: Sequence[float] | np.ndarray, quaternion: Sequence[float] | np.ndarray) -> np.ndarray:
    """(4, 4) sensor-to-parent transform of a nuScenes calibrated_sensor or ego_pose record."""
    return make_transform(quaternion_to_matrix(quaternion), translation)


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, exact for rotation + translation (no general inverse)."""
    r = transform[:3, :3]
    inv = np.eye(4)
    inv[:3, :3] = r.T
    inv[:3, 3] = -r.T @ transform[:3, 3]
    return inv


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by a (4, 4) transform (only the first three columns of `points` are used)."""
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    return xyz @ transform[:3, :3].T + transform[:3, 3]


def points_in_boxes(points: np.ndarray, center: np.ndarray, size: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """(M, N) bool: whether point n lies inside box m, faces included (as devkit `points_in_box`).

    `orientation` is either yaw (M,) about z or full box-to-frame rotations (M, 3, 3). A full
    rotation matters for real data: a nuScenes box is level in the global frame, so in the LiDAR
    frame it carries the ego's pitch and roll (about 2 degrees in the sample), which the yaw-only
    `Boxes` drop like mmdetection3d does. Points are expressed in each box's own frame (x along the
    length) and compared with the half extents; the devkit's corner-projection test is the same
    inequality written differently.
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(size, dtype=np.float64).reshape(-1, 3)
    orientation = np.asarray(orientation, dtype=np.float64)
    if len(center) == 0:
        return np.zeros((0, len(xyz)), dtype=bool)
    rotation = orientation if orientation.ndim == 3 else np.stack([yaw_to_matrix(y) for y in orientation.reshape(-1)])
    d = xyz[None, :, :] - center[:, None, :]  # (M, N, 3)
    local = np.einsum("mji,mnj->mni", rotation, d)  # R^T d: box frame
    half = size[:, [1, 0, 2]][:, None, :] / 2  # (l, w, h) along the box's x, y, z
    return np.all(np.abs(local) <= half, axis=-1)


def project_to_image(lidar_to_image: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and camera depth (N,) of LiDAR-frame points.

    `lidar_to_image` is `CameraView.lidar_to_image`. Pixels of points at depth <= 0 are meaningless;
    callers mask them with the depth.
    """
    h = apply_transform(lidar_to_image, points)
    depth = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[:, :2] / depth[:, None]
    return uv, depth


def boxes_in_image(
    corners: np.ndarray, lidar_to_camera: np.ndarray, intrinsic: np.ndarray, image_size: tuple[int, int]
) -> np.ndarray:
    """(M,) bool: devkit `box_in_image(..., BoxVisibility.ANY)` for LiDAR-frame box corners (M, 8, 3).

    A box counts when any corner is more than 1 m in front of the camera and projects strictly
    inside the (width, height) image, which is the devkit's rule.
    """
    m = len(corners)
    if m == 0:
        return np.zeros(0, dtype=bool)
    cam = apply_transform(lidar_to_camera, corners.reshape(-1, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        pix = cam @ np.asarray(intrinsic, dtype=np.float64).T
        u, v = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
    width, height = image_size
    visible = (u > 0) & (u < width) & (v > 0) & (v < height) & (cam[:, 2] > 1)
    return visible.reshape(m, 8).any(axis=1)
