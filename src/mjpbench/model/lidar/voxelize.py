"""Hard voxelization of LiDAR point clouds, vectorised in torch.

Semantics are those of mmcv's `Voxelization` (hard mode, deterministic), which BEVFusion uses:

* a point belongs to voxel ``floor((p - range_min) / voxel_size)`` per axis; points whose voxel
  falls outside the grid are dropped;
* voxels are numbered in order of their first point (sample 0's voxels first, then sample 1's...);
* each voxel keeps its first ``max_points`` points in input order; later ones are dropped;
* optionally only the first ``max_voxels`` voxels of each sample are kept.

Nothing loops over points or voxels in Python: the voxel of every point is a linearised key, the
first-appearance order comes from a scatter-min over `torch.unique`'s inverse, and the slot of a
point inside its voxel from a stable sort. `point_to_voxel` records, per input point, the voxel it
landed in or -1, so the realized drop of points can be counted after `Voxels.select`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from mjpbench.errors import InputError


@dataclass(eq=False)
class Voxels:
    """Non-empty voxels of a batch of point clouds.

    Attributes:
        features: (V, P, C) points of each voxel, zero-padded after `num_points[v]` rows.
        num_points: (V,) int64, points stored in each voxel (1..P).
        coords: (V, 4) int64 voxel indices [batch, z, y, x] (mmdet3d order).
        point_to_voxel: (sum N_i,) int64 index into the V voxels for every input point (the
            batch's point clouds concatenated), -1 where the point was dropped.
        batch_size: number of point clouds B.
        spatial_shape: grid size (Z, Y, X).
    """

    features: Tensor
    num_points: Tensor
    coords: Tensor
    point_to_voxel: Tensor
    batch_size: int
    spatial_shape: tuple[int, int, int]

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    @property
    def num_kept_points(self) -> int:
        """How many input points are represented in some voxel."""
        return int((self.point_to_voxel >= 0).sum())

    def select(self, keep: Tensor) -> Voxels:
        """The voxels where `keep` (V,) bool is True, in their current order (the hard skip).

        Points of dropped voxels get `point_to_voxel == -1`; kept points are re-indexed.
        """
        if keep.dtype != torch.bool or keep.shape != (len(self),):
            raise ValueError(
                f"keep must be a bool tensor of shape ({len(self)},), got {keep.dtype} {tuple(keep.shape)}"
            )
        new_index = torch.cumsum(keep, 0) - 1
        remap = torch.where(keep, new_index, torch.full_like(new_index, -1))
        has_voxel = self.point_to_voxel >= 0
        point_to_voxel = torch.where(
            has_voxel, remap[self.point_to_voxel.clamp(min=0)], torch.full_like(self.point_to_voxel, -1)
        )
        return Voxels(
            features=self.features[keep],
            num_points=self.num_points[keep],
            coords=self.coords[keep],
            point_to_voxel=point_to_voxel,
            batch_size=self.batch_size,
            spatial_shape=self.spatial_shape,
        )


def grid_shape(
    point_range: Sequence[float], voxel_size: Sequence[float]
) -> tuple[int, int, int]:
    """Grid size (Z, Y, X) of `voxel_size` cells over `point_range` (x0, y0, z0, x1, y1, z1).

    Rounded like mmcv (`round((max - min) / size)`), so 102.4 / 0.1 gives 1024, not 1023.
    """
    if len(point_range) != 6:
        raise InputError(f"point_range: expected 6 numbers (x0, y0, z0, x1, y1, z1), got {len(point_range)}")
    if len(voxel_size) != 3:
        raise InputError(f"voxel_size: expected 3 numbers (x, y, z), got {len(voxel_size)}")
    sizes = []
    for axis in range(3):
        lo, hi, step = float(point_range[axis]), float(point_range[axis + 3]), float(voxel_size[axis])
        if step <= 0:
            raise InputError(f"voxel_size: every size must be positive, got {tuple(voxel_size)}")
        if hi <= lo:
            raise InputError(f"point_range: max must exceed min on every axis, got {tuple(point_range)}")
        sizes.append(int(round((hi - lo) / step)))
    nx, ny, nz = sizes
    return nz, ny, nx


def voxelize(
    points: Sequence[Tensor],
    point_range: Sequence[float],
    voxel_size: Sequence[float],
    max_points: int,
    max_voxels: int | None = None,
) -> Voxels:
    """Hard-voxelize a batch of point clouds (see the module docstring for the rules).

    Args:
        points: B tensors (N_i, C) with C >= 3; columns 0..2 are x, y, z. All C columns are stored.
        point_range: (x0, y0, z0, x1, y1, z1) of the grid.
        voxel_size: (sx, sy, sz).
        max_points: most points stored per voxel (P).
        max_voxels: most voxels kept per sample (first by appearance); None keeps all.

    Example:
        >>> pts = torch.tensor([[0.05, 0.05, 0.1, 1.0, 0.0], [0.06, 0.01, 0.0, 2.0, 0.0]])
        >>> v = voxelize([pts], (0, 0, 0, 1, 1, 1), (0.1, 0.1, 0.2), max_points=4)
        >>> v.coords.tolist(), v.num_points.tolist()
        ([[0, 0, 0, 0]], [2])
    """
    if max_points < 1:
        raise InputError(f"max_points: must be at least 1, got {max_points}")
    if max_voxels is not None and max_voxels < 1:
        raise InputError(f"max_voxels: must be at least 1 or None, got {max_voxels}")
    if len(points) == 0:
        raise InputError("points: the batch holds no point cloud")
    channels = {int(p.shape[1]) if p.dim() == 2 else -1 for p in points}
    if len(channels) != 1 or min(channels) < 3:
        shapes = [tuple(p.shape) for p in points]
        raise InputError(f"points: every cloud must be (N, C) with the same C >= 3, got shapes {shapes}")
    nz, ny, nx = grid_shape(point_range, voxel_size)
    batch_size = len(points)
    pts = torch.cat(list(points), 0)
    device, n_total, n_channels = pts.device, int(pts.shape[0]), int(pts.shape[1])
    counts = torch.tensor([int(p.shape[0]) for p in points], device=device)
    batch_of_point = torch.repeat_interleave(torch.arange(batch_size, device=device), counts)

    # Voxel index per point, computed in the points' dtype as mmcv does.
    lo = torch.tensor([float(v) for v in point_range[:3]], dtype=pts.dtype, device=device)
    step = torch.tensor([float(v) for v in voxel_size], dtype=pts.dtype, device=device)
    cell_xyz = torch.floor((pts[:, :3] - lo) / step).long()
    shape_xyz = torch.tensor([nx, ny, nz], device=device)
    inside = ((cell_xyz >= 0) & (cell_xyz < shape_xyz)).all(1)
    point_index = inside.nonzero().squeeze(1)  # ascending: input order is preserved
    cell = cell_xyz[point_index]
    batch = batch_of_point[point_index]
    key = ((batch * nz + cell[:, 2]) * ny + cell[:, 1]) * nx + cell[:, 0]

    unique_keys, inverse = torch.unique(key, return_inverse=True)
    n_found = int(unique_keys.shape[0])
    n_inside = int(point_index.shape[0])
    # First point of every voxel; voxels are numbered by it (mmcv's first-appearance order).
    first = torch.full((n_found,), n_inside, dtype=torch.long, device=device)
    first.scatter_reduce_(0, inverse, torch.arange(n_inside, device=device), reduce="amin")
    order = torch.argsort(first)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(n_found, device=device)
    voxel_of_point = rank[inverse]

    # Slot of each point inside its voxel: its position among the voxel's points in input order.
    sorted_voxel, by_voxel = torch.sort(voxel_of_point, stable=True)
    per_voxel = torch.bincount(voxel_of_point, minlength=n_found)
    starts = torch.cumsum(per_voxel, 0) - per_voxel
    slot = torch.empty_like(voxel_of_point)
    slot[by_voxel] = torch.arange(n_inside, device=device) - starts[sorted_voxel]

    voxel_batch = batch[first[order]]
    keep_voxel = torch.ones(n_found, dtype=torch.bool, device=device)
    if max_voxels is not None:
        # Voxels are grouped by sample, so a voxel's rank inside its sample is its global rank
        # minus the number of voxels of earlier samples.
        per_sample = torch.bincount(voxel_batch, minlength=batch_size)
        sample_start = torch.cumsum(per_sample, 0) - per_sample
        keep_voxel = (torch.arange(n_found, device=device) - sample_start[voxel_batch]) < max_voxels
    new_id = torch.cumsum(keep_voxel, 0) - 1
    n_voxels = int(keep_voxel.sum())

    stored = (slot < max_points) & keep_voxel[voxel_of_point]
    stored_voxel = new_id[voxel_of_point[stored]]
    features = pts.new_zeros((n_voxels, max_points, n_channels))
    features[stored_voxel, slot[stored]] = pts[point_index[stored]]
    num_points = per_voxel.clamp(max=max_points)[keep_voxel]
    first_cell = cell[first[order]][keep_voxel]
    coords = torch.stack([voxel_batch[keep_voxel], first_cell[:, 2], first_cell[:, 1], first_cell[:, 0]], 1)
    point_to_voxel = torch.full((n_total,), -1, dtype=torch.long, device=device)
    point_to_voxel[point_index[stored]] = stored_voxel
    return Voxels(
        features=features,
        num_points=num_points,
        coords=coords,
        point_to_voxel=point_to_voxel,
        batch_size=batch_size,
        spatial_shape=(nz, ny, nx),
    )
