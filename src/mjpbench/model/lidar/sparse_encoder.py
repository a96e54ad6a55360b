"""SECOND's sparse 3D encoder as BEVFusion configures it for nuScenes, on our sparse conv.

BEVFusion (mit-han-lab/bevfusion, configs/nuscenes/default.yaml) uses mmdet3d's `SparseEncoder`
with `block_type: basicblock`, `encoder_channels [[16,16,32],[32,32,64],[64,64,128],[128,128]]`,
`encoder_paddings [[0,0,1],[0,0,1],[0,0,[1,1,0]],[0,0]]` (written x, y, z there),
`output_channels 128`, BN1d(eps=1e-3, momentum=0.01), and a sparse shape one cell taller than
the voxel grid (1440 x 1440 x 41 for a 40-cell-high grid, mmdet3d's convention). The layout:

    conv_input      SubMConv3d(in -> base) + BN + ReLU                       indice_key subm1
    encoder_layer i every entry but the last of a stage: SparseBasicBlock (two subm convs,
                    residual); the last entry of stages 1..3: SparseConv3d k3 s2 with that
                    entry's padding, + BN + ReLU; stage 4 has no downsampling
    conv_out        SparseConv3d kernel (3, 1, 1) stride (2, 1, 1) along z, + BN + ReLU
    dense BEV       (B, C, D, H, W) -> (B, C * D, H, W), channel index c * D + d

Here coordinates are (z, y, x), so BEVFusion's x, y, z paddings [1, 1, 0] become (0, 1, 1).
With our grid (Z = 80 for the paper preset, 40 for small, plus the extra cell) z shrinks
81 -> 41 -> 21 -> 10 -> 4 (paper, D = 4) and 41 -> 21 -> 11 -> 5 -> 2 (small, D = 2), while
x, y shrink 8x to `bev_size`. BEVFusion's z range is 8 m; ours is 16 m, hence D = 4 rather than 2
at paper scale. The BEV map is (B, C_out, H, W) with H along y and W along x.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mjpbench.errors import InputError
from mjpbench.model.lidar.sparse_conv import (
    SparseBatchNorm,
    SparseConv3d,
    SparseFeatures,
    SparseReLU,
    SparseSequential,
    SubMConv3d,
    Triple,
)
from mjpbench.model.lidar.voxelize import grid_shape
from mjpbench.presets import ModelConfig

# BEVFusion's nuScenes paddings in (z, y, x) order. Only the strided conv closing each stage uses
# its padding: basic blocks are submanifold (always 'same').
BEVFUSION_PADDINGS: tuple[tuple[int | Triple, ...], ...] = ((0, 0, 1), (0, 0, 1), (0, 0, (0, 1, 1)), (0, 0))
BN_EPS = 1e-3
BN_MOMENTUM = 0.01


def _site_keys(coords: Tensor, shape: Triple) -> Tensor:
    """Linear index of each [b, z, y, x] row on the grid (row-major)."""
    b, z, y, x = coords.unbind(1)
    return ((b * shape[0] + z) * shape[1] + y) * shape[2] + x


def _bn(channels: int) -> SparseBatchNorm:
    return SparseBatchNorm(channels, eps=BN_EPS, momentum=BN_MOMENTUM)


class SparseBasicBlock(nn.Module):
    """ResNet basic block of two 3x3x3 submanifold convs: relu(bn2(conv2(relu(bn1(conv1 x)))) + x)."""

    def __init__(self, channels: int, indice_key: str) -> None:
        super().__init__()
        self.conv1 = SubMConv3d(channels, channels, 3, indice_key=indice_key)
        self.bn1 = _bn(channels)
        self.conv2 = SubMConv3d(channels, channels, 3, indice_key=indice_key)
        self.bn2 = _bn(channels)
        self.relu = SparseReLU()

    def forward(self, x: SparseFeatures) -> SparseFeatures:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        # Identity is zero at weight-0 sites, as is `out`: the sum keeps the invariant.
        return self.relu(out.with_features(out.features + x.features))


def _conv_bn_relu(conv: nn.Module, channels: int) -> SparseSequential:
    return SparseSequential(conv, _bn(channels), SparseReLU())


class SparseEncoder(nn.Module):
    """SECOND sparse encoder: SparseFeatures on the voxel grid -> dense BEV (B, C * D, H, W).

    Args:
        in_channels: voxel feature channels (5 for the mean VFE over x, y, z, intensity, ring).
        sparse_shape: (Z, Y, X) grid the encoder runs on (input coords must lie inside it).
        base_channels: width of `conv_input`.
        output_channels: width of `conv_out`.
        encoder_channels: per stage, the width of each entry (see the module docstring).
        encoder_paddings: per stage, per entry, the padding (int or (z, y, x)); used by strided convs.

    Example:
        >>> enc = SparseEncoder(5, (41, 64, 64), 4, 8, ((4, 4, 8), (8, 8, 16), (16, 16, 16), (16, 16)))
        >>> enc.output_shape, enc.out_channels
        ((2, 8, 8), 16)
    """

    def __init__(
        self,
        in_channels: int,
        sparse_shape: Sequence[int],
        base_channels: int = 16,
        output_channels: int = 128,
        encoder_channels: Sequence[Sequence[int]] = ((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128)),
        encoder_paddings: Sequence[Sequence[int | Triple]] = BEVFUSION_PADDINGS,
    ) -> None:
        super().__init__()
        if len(encoder_paddings) != len(encoder_channels) or any(
            len(p) != len(c) for p, c in zip(encoder_paddings, encoder_channels)
        ):
            raise InputError("model.sparse_channels: needs one padding per entry (BEVFusion's 4-stage layout)")
        self.in_channels = in_channels
        self.sparse_shape: Triple = tuple(int(s) for s in sparse_shape)  # type: ignore[assignment]
        self.conv_input = _conv_bn_relu(SubMConv3d(in_channels, base_channels, 3, indice_key="subm1"), base_channels)
        shape = self.sparse_shape
        channels = base_channels
        self.encoder_layers = SparseSequential()
        n_stages = len(encoder_channels)
        for i, (widths, paddings) in enumerate(zip(encoder_channels, encoder_paddings)):
            blocks: list[nn.Module] = []
            for j, (width, padding) in enumerate(zip(widths, paddings)):
                if j == len(widths) - 1 and i != n_stages - 1:
                    conv = SparseConv3d(channels, width, 3, stride=2, padding=padding, indice_key=f"spconv{i + 1}")
                    shape = conv.output_shape(shape)
                    blocks.append(_conv_bn_relu(conv, width))
                else:
                    if width != channels:
                        raise InputError(
                            f"model.sparse_channels: stage {i + 1} entry {j + 1} is a residual block, so its width "
                            f"{width} must equal its input width {channels}"
                        )
                    blocks.append(SparseBasicBlock(width, indice_key=f"subm{i + 1}"))
                channels = width
            self.encoder_layers.add_module(f"encoder_layer{i + 1}", SparseSequential(*blocks))
        conv_out = SparseConv3d(
            channels, output_channels, (3, 1, 1), stride=(2, 1, 1), padding=0, indice_key="spconv_down2"
        )
        self.output_shape: Triple = conv_out.output_shape(shape)
        self.conv_out = _conv_bn_relu(conv_out, output_channels)
        self.output_channels = output_channels
        self.out_channels = output_channels * self.output_shape[0]

    @classmethod
    def from_config(cls, cfg: ModelConfig, in_channels: int = 5) -> SparseEncoder:
        """The encoder of a preset: grid from `point_range` / `voxel_size` (+1 cell in z, as
        BEVFusion), widths from `sparse_base_channels` / `sparse_channels`, output width = the
        last stage's width (BEVFusion: 128); checks that the BEV output is `bev_size`."""
        nz, ny, nx = grid_shape(cfg.point_range, cfg.voxel_size)
        channels = cfg.sparse_channels
        layout_ok = len(channels) == len(BEVFUSION_PADDINGS) and all(
            len(c) == len(p) for c, p in zip(channels, BEVFUSION_PADDINGS)
        )
        if not layout_ok:
            raise InputError(
                f"model.sparse_channels: expected BEVFusion's layout of stages with 3, 3, 3, 2 entries, got {channels}"
            )
        encoder = cls(
            in_channels,
            (nz + 1, ny, nx),
            base_channels=cfg.sparse_base_channels,
            output_channels=channels[-1][-1],
            encoder_channels=channels,
            encoder_paddings=BEVFUSION_PADDINGS,
        )
        w, h = cfg.bev_size
        if encoder.output_shape[1:] != (h, w):
            raise InputError(
                f"model.bev_size: the sparse encoder outputs {encoder.output_shape[2]}x{encoder.output_shape[1]} "
                f"(W x H) from a {nx}x{ny} voxel grid, but bev_size is {w}x{h}"
            )
        return encoder

    def forward(self, x: SparseFeatures) -> Tensor:
        """Dense BEV features (B, out_channels, H, W) from voxel features on the grid."""
        z, y, w = x.spatial_shape
        if (y, w) != self.sparse_shape[1:] or z > self.sparse_shape[0]:
            raise ValueError(
                f"input grid {x.spatial_shape} does not fit the encoder's sparse shape {self.sparse_shape}"
            )
        # Sites in (batch, z, y, x) order make every kernel map monotone in both indices (a
        # per-offset shift of a sorted key list), so gathers and scatters walk memory forwards;
        # strided convs keep that order (their outputs come sorted from torch.unique).
        order = torch.argsort(_site_keys(x.coords, self.sparse_shape))
        weight = x.weight[order] if x.weight is not None else None
        # A fresh kernel-map cache per forward; every layer with the same indice key shares it.
        sparse = SparseFeatures(
            x.features[order], x.coords[order], self.sparse_shape, x.batch_size, weight, kernel_maps={}
        )
        sparse = self.conv_input(sparse)
        sparse = self.encoder_layers(sparse)
        sparse = self.conv_out(sparse)
        dense = sparse.dense()  # (B, C, D, H, W)
        b, c, d, h, w = dense.shape
        return dense.reshape(b, c * d, h, w)

    def sparse_convs(self) -> list[nn.Module]:
        """Every sparse conv layer, in forward order (for pair/MAC accounting)."""
        return [m for m in self.modules() if isinstance(m, (SubMConv3d, SparseConv3d))]

    @property
    def last_macs(self) -> int:
        """Multiply-accumulates of all sparse convs in the most recent forward."""
        return sum(int(m.last_macs) for m in self.sparse_convs())
