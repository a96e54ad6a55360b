"""Voxel feature encoder: the mean of each voxel's points (mmdet3d's HardSimpleVFE).

BEVFusion's nuScenes LiDAR branch (configs/nuscenes/default.yaml, `voxelize_reduce: true`)
averages the up-to-10 points of a voxel, `feats.sum(1) / num_points`, and feeds those 5 numbers
(x, y, z, intensity, and the fifth point column) straight into the sparse encoder
(`in_channels: 5`); the learned VoxelNet VFE (point-wise linear + max) is not used there. Both
presets follow BEVFusion, so this encoder has no parameters and costs no multiply-accumulates.

The soft keep weight of each voxel (training with input pruning) multiplies its feature, so a
weight-0 voxel carries exactly zero — the sparse encoder treats that as absent — and the weight
rides along in `SparseFeatures.weight` for every later layer.
"""

from __future__ import annotations

from torch import Tensor, nn

from mjpbench.model.lidar.sparse_conv import SparseFeatures
from mjpbench.model.lidar.voxelize import Voxels


class MeanVFE(nn.Module):
    """Voxels (V, P, C) -> SparseFeatures (V, C): the mean of the stored points of each voxel."""

    def __init__(self, in_channels: int = 5) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = in_channels

    def forward(self, voxels: Voxels, keep_weight: Tensor | None = None) -> SparseFeatures:
        """Mean point per voxel; `keep_weight` (V,) in [0, 1] gates voxels on the soft path."""
        if voxels.features.shape[2] != self.in_channels:
            raise ValueError(f"expected {self.in_channels} point channels, got {voxels.features.shape[2]}")
        # Padding rows are zero, so the sum over all P slots is the sum over stored points.
        count = voxels.num_points.clamp(min=1).to(voxels.features.dtype).unsqueeze(1)
        features = voxels.features.sum(1) / count
        if keep_weight is not None:
            if keep_weight.shape != (len(voxels),):
                raise ValueError(f"keep_weight must have shape ({len(voxels)},), got {tuple(keep_weight.shape)}")
            keep_weight = keep_weight.to(features.dtype)
            features = features * keep_weight.unsqueeze(1)
        return SparseFeatures(
            features=features,
            coords=voxels.coords,
            spatial_shape=voxels.spatial_shape,
            batch_size=voxels.batch_size,
            weight=keep_weight,
        )
