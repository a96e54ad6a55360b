"""The LiDAR branch in pure torch: voxelization, voxel feature encoder, sparse 3D encoder.

    points --voxelize--> Voxels --MeanVFE--> SparseFeatures --SparseEncoder--> BEV (B, C, H, W)

Input pruning acts on voxels: the hard path removes dropped voxels (`Voxels.select`) before the
VFE; the soft path (training) keeps them with a keep weight that makes weight 0 exactly
equivalent to removal (see `sparse_conv`).
"""

from mjpbench.model.lidar.sparse_conv import (
    KernelMap,
    SparseBatchNorm,
    SparseConv3d,
    SparseFeatures,
    SubMConv3d,
    build_strided_map,
    build_submanifold_map,
)
from mjpbench.model.lidar.sparse_encoder import SparseBasicBlock, SparseEncoder
from mjpbench.model.lidar.vfe import MeanVFE
from mjpbench.model.lidar.voxelize import Voxels, grid_shape, voxelize

__all__ = [
    "KernelMap",
    "MeanVFE",
    "SparseBasicBlock",
    "SparseBatchNorm",
    "SparseConv3d",
    "SparseEncoder",
    "SparseFeatures",
    "SubMConv3d",
    "Voxels",
    "build_strided_map",
    "build_submanifold_map",
    "grid_shape",
    "voxelize",
]
