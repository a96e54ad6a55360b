"""Which input voxels hold what the task is about: inside a ground-truth box (det) or on a map
element (seg).

Two users: the oracle reference keeps these first, and the evaluation reports the share of them
a pruning method kept (`object_voxels_kept`), the direct measure of content awareness. Random
pruning keeps (1 - r) of them in expectation; a content-aware method keeps more.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from mjpbench.data.sample import Sample
from mjpbench.model.batch import box_targets
from mjpbench.model.lidar.voxelize import Voxels
from mjpbench.model.unit_draw import cloud_key


@dataclass
class Truth:
    """One sample's ground truth in the LiDAR frame."""

    boxes: Tensor  # (M, 9) LiDAR frame
    map_layers: np.ndarray | None  # (L, H, W) bool, or None
    map_origin: tuple[float, float, float] = (0.0, 0.0, 1.0)  # x_min, y_min, resolution


def build_truth(samples: Iterable[Sample], point_range: Sequence[float]) -> dict[str, Truth]:
    """Every sample's boxes (LiDAR frame) and map raster, by `cloud_key` of its point cloud."""
    table: dict[str, Truth] = {}
    for s in samples:
        boxes, _, _ = box_targets(s, tuple(point_range))
        if s.bev_map is not None:
            raster = s.bev_map
            truth = Truth(boxes, raster.layers.astype(bool), (raster.x_min, raster.y_min, raster.resolution))
        else:
            truth = Truth(boxes, None)
        table[cloud_key(s.lidar_input())] = truth  # the cloud the model's batch holds
    return table


def voxel_centres(point_range: Sequence[float], voxel_size: Sequence[float], voxels: Voxels) -> Tensor:
    """(V, 3) centre of each voxel in the LiDAR frame (coords are [batch, z, y, x])."""
    x0, y0, z0 = point_range[:3]
    vx, vy, vz = voxel_size
    c = voxels.coords.to(torch.float64)
    return torch.stack([x0 + (c[:, 3] + 0.5) * vx, y0 + (c[:, 2] + 0.5) * vy, z0 + (c[:, 1] + 0.5) * vz], 1)


def points_in_each_box(points: Tensor, boxes: Tensor, margin: float) -> Tensor:
    """(N, M) bool: point n lies in box m (x, y, z, w, l, h, yaw) grown by `margin`.

    nuScenes sizes are (width, length, height) with the length along the heading.
    """
    if boxes.numel() == 0 or points.numel() == 0:
        return torch.zeros(points.shape[0], boxes.shape[0] if boxes.dim() == 2 else 0, dtype=torch.bool,
                           device=points.device)
    b = boxes.to(points.dtype)
    d = points[:, None, :3] - b[None, :, :3]
    cos, sin = torch.cos(b[:, 6]), torch.sin(b[:, 6])
    along = d[..., 0] * cos + d[..., 1] * sin
    across = -d[..., 0] * sin + d[..., 1] * cos
    return ((along.abs() <= b[:, 4] / 2 + margin) & (across.abs() <= b[:, 3] / 2 + margin)
            & (d[..., 2].abs() <= b[:, 5] / 2 + margin))


def points_in_boxes(points: Tensor, boxes: Tensor, margin: float) -> Tensor:
    """(N,) bool: the point lies in at least one box grown by `margin` (`points_in_each_box`)."""
    return points_in_each_box(points, boxes, margin).any(dim=1)


def points_on_map(points: Tensor, truth: Truth, margin: float) -> Tensor:
    """(N,) bool: the point's BEV position lies on any map layer, dilated by `margin` metres."""
    if truth.map_layers is None:
        return torch.zeros(len(points), dtype=torch.bool, device=points.device)
    x_min, y_min, res = truth.map_origin
    layers = torch.from_numpy(truth.map_layers.any(axis=0)).to(points.device)
    r = max(0, int(math.ceil(margin / res)))
    if r:  # dilation: max-pool over a square window of raster cells
        layers = torch.nn.functional.max_pool2d(layers[None, None].float(), 2 * r + 1, 1, r)[0, 0] > 0
    h, w = layers.shape
    col = torch.floor((points[:, 0] - x_min) / res).long()
    row = torch.floor((points[:, 1] - y_min) / res).long()
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = torch.zeros(len(points), dtype=torch.bool, device=points.device)
    out[ok] = layers[row[ok], col[ok]]
    return out


def object_points(points: Tensor, truth: Truth, task: str, margin: float) -> Tensor:
    """(N,) bool: det: inside a box grown by `margin`; seg: on a map element grown by `margin`."""
    if task == "det":
        return points_in_boxes(points, truth.boxes.to(points.device), margin)
    return points_on_map(points, truth, margin)


def object_voxel_mask(
    voxels: Voxels,
    clouds: Sequence[Tensor],
    truth: dict[str, Truth],
    task: str,
    point_range: Sequence[float],
    voxel_size: Sequence[float],
    margin: float = 0.0,
) -> Tensor:
    """(V,) bool over a batch's voxels: the voxel centre is an object point of its sample.

    `clouds[b]` is sample b's point cloud (to look its truth up by `cloud_key`); a sample missing
    from `truth` raises KeyError.
    """
    centres = voxel_centres(point_range, voxel_size, voxels)
    out = torch.zeros(len(voxels), dtype=torch.bool, device=centres.device)
    owner = voxels.coords[:, 0]
    for b, cloud in enumerate(clouds):
        mine = owner == b
        if bool(mine.any()):
            out[mine] = object_points(centres[mine], truth[cloud_key(cloud)], task, margin)
    return out
