"""Vectorised versions of the devkit's per-pair error functions (`eval/common/utils.py`).

Each takes matched ground-truth and prediction columns of equal length and returns one value per
pair, computed with the same arithmetic as the devkit so results agree to rounding.
"""

from __future__ import annotations

import numpy as np


def center_distance(gt_xy: np.ndarray, pred_xy: np.ndarray) -> np.ndarray:
    """L2 distance of box centers in the xy plane; broadcasts over leading axes."""
    d = pred_xy - gt_xy
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])


def velocity_l2(gt_vel: np.ndarray, pred_vel: np.ndarray) -> np.ndarray:
    """L2 distance of velocity vectors; NaN where either is NaN (ignored later by `cummean`)."""
    d = pred_vel - gt_vel
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])


def angle_diff(x: np.ndarray, y: np.ndarray, period: float) -> np.ndarray:
    """Signed smallest angle from y to x for the given period (the devkit's `angle_diff`)."""
    diff = np.mod(x - y + period / 2, period) - period / 2
    return np.where(diff > np.pi, diff - 2 * np.pi, diff)


def yaw_diff(gt_yaw: np.ndarray, pred_yaw: np.ndarray, period: float = 2 * np.pi) -> np.ndarray:
    """Absolute heading error in [0, pi]; period pi for classes whose front is ambiguous."""
    return np.abs(angle_diff(gt_yaw, pred_yaw, period))


def attr_acc(gt_attr: np.ndarray, pred_attr: np.ndarray, no_attribute: int = -1) -> np.ndarray:
    """1.0 where attributes agree, 0.0 where not, NaN where the ground truth has none."""
    acc = (gt_attr == pred_attr).astype(np.float64)
    acc[gt_attr == no_attribute] = np.nan
    return acc


def scale_iou(gt_size: np.ndarray, pred_size: np.ndarray) -> np.ndarray:
    """3D IoU of the two boxes after aligning their centers and headings (sizes w, l, h > 0)."""
    inter = np.prod(np.minimum(gt_size, pred_size), axis=-1)
    union = np.prod(gt_size, axis=-1) + np.prod(pred_size, axis=-1) - inter
    return inter / union


def cummean(x: np.ndarray) -> np.ndarray:
    """NaN-aware running mean: all NaN gives ones; leading NaNs give 0 (the devkit's rule)."""
    nan = np.isnan(x)
    if nan.all():
        return np.ones(len(x))
    sums = np.nancumsum(x.astype(np.float64))
    counts = np.cumsum(~nan)
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw of (N, 4) w, x, y, z quaternions: the angle of the rotated x axis in the xy plane,
    as the devkit's `quaternion_yaw` (normalised first, like pyquaternion)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r00 = w * w + x * x - y * y - z * z
    r10 = 2.0 * (x * y + w * z)
    return np.arctan2(r10, r00)


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """(N, 4) w, x, y, z quaternions of pure rotations about z."""
    half = 0.5 * np.asarray(yaw, np.float64)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)
