"""LSS view transform over DeiT tokens: lift kept tokens into depth frusta, splat them into BEV.

BEVFusion's `LSSTransform` semantics with the token grid as the feature map: a per-token linear
"depth net" (BEVFusion's 1x1 conv) gives D depth logits and C features; the lifted feature of a
token at depth bin d is softmax(depth)_d * feature; each lifted feature sits at the token's
frustum point for d (`token_frustum_points`) and is summed into the BEV cell that contains it
(z collapsed; points outside `point_range` are dropped). BEVFusion's extra downsampling convs
after pooling are not used: the pooling grid is already the model's `bev_size`.

Keep masks: hard (inference) lifts only the kept tokens, so depth-net cost and pooled volume fall
with the drop ratio; soft (training) lifts every token and multiplies its lifted features by its
keep weight m, so m = 0 contributes exactly nothing, as removal does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from mjpbench.model.camera.frustum import depth_values, token_frustum_points


@dataclass(frozen=True)
class LiftGeometry:
    """Calibration-only geometry of one batch, computed once and shared by LSS and the index
    multiplier.

    points: (B, N, T, D, 3) LiDAR-frame frustum points.
    bev_index: (B, N, T, D) int64 flat index b * H * W + row * W + col of the BEV cell holding the
        point, or -1 where the point is outside `point_range`.
    """

    points: Tensor
    bev_index: Tensor


def bev_cell_index(
    points: Tensor,
    point_range: tuple[float, float, float, float, float, float],
    bev_size: tuple[int, int],
) -> Tensor:
    """Flat BEV index per point of (B, ..., 3) points; -1 outside the range (see `LiftGeometry`).

    Row i holds y in [y_min + i*cell, y_min + (i+1)*cell), column j likewise for x (the BEV layout
    of the model contract); z must lie in [z_min, z_max).
    """
    x_min, y_min, z_min, x_max, y_max, z_max = point_range
    width, height = bev_size
    x, y, z = points.unbind(-1)
    col = torch.floor((x - x_min) / ((x_max - x_min) / width)).to(torch.int64)
    row = torch.floor((y - y_min) / ((y_max - y_min) / height)).to(torch.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height) & (z >= z_min) & (z < z_max)
    batch = torch.arange(points.shape[0], device=points.device).view(-1, *([1] * (points.dim() - 2)))
    flat = batch * (height * width) + row * width + col
    return torch.where(inside, flat, torch.full_like(flat, -1))


class LSSTransform(nn.Module):
    """Lift-splat from DeiT tokens (B*N, T, C_in) to a camera BEV map (B, C, H, W)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        depth_bins: tuple[float, float, float],
        bev_size: tuple[int, int],
        point_range: tuple[float, float, float, float, float, float],
        token_grid: tuple[int, int],
        patch_size: int,
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.depth_bins = tuple(depth_bins)
        self.num_depths = int(depth_values(depth_bins).numel())
        self.bev_size = tuple(bev_size)
        self.point_range = tuple(point_range)
        self.token_grid = tuple(token_grid)
        self.patch_size = patch_size
        self.depthnet = nn.Linear(in_channels, self.num_depths + out_channels)

    def geometry(self, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor) -> LiftGeometry:
        """Frustum points and their BEV cells for a batch's calibration ((B, N, ...) tensors)."""
        points = token_frustum_points(
            intrinsics, img_aug, camera_to_lidar, self.token_grid, self.patch_size, self.depth_bins
        )
        return LiftGeometry(points=points, bev_index=bev_cell_index(points, self.point_range, self.bev_size))

    def forward(
        self,
        tokens: Tensor,
        geometry: LiftGeometry,
        keep: Tensor | None = None,
        hard: bool = True,
    ) -> Tensor:
        """Camera BEV features (B, C, H, W).

        Args:
            tokens: (B*N, T, C_in) DeiT outputs, cameras of a sample consecutive.
            geometry: from `geometry()` for the same batch.
            keep: None (lift all) or (B*N, T) / (B, N, T) keep mask or weights.
            hard: True lifts only tokens with keep > 0.5; False multiplies lifted features by keep.
        """
        batch = geometry.bev_index.shape[0]
        width, height = self.bev_size
        depths = self.num_depths
        flat_tokens = tokens.reshape(-1, tokens.shape[-1])
        flat_index = geometry.bev_index.reshape(-1, depths)
        if flat_tokens.shape[0] != flat_index.shape[0]:
            raise ValueError(
                f"tokens give {flat_tokens.shape[0]} tokens, geometry {flat_index.shape[0]}"
            )
        weights: Tensor | None = None
        if keep is not None:
            flat_keep = keep.reshape(-1)
            if hard:
                kept = torch.nonzero(flat_keep > 0.5).squeeze(1)
                flat_tokens = flat_tokens[kept]
                flat_index = flat_index[kept]
            else:
                weights = flat_keep.to(tokens.dtype)
        out = self.depthnet(flat_tokens)
        depth = out[:, :depths].softmax(dim=-1)
        features = out[:, depths:]
        lifted = depth.unsqueeze(-1) * features.unsqueeze(1)  # (K, D, C) outer product
        if weights is not None:
            lifted = lifted * weights.view(-1, 1, 1)
        cells = batch * height * width
        # Points outside the range go to one extra dump row that is cut off afterwards: cheaper
        # than copying the in-range subset of a (K, D, C) tensor.
        index = torch.where(flat_index < 0, torch.full_like(flat_index, cells), flat_index)
        bev = lifted.new_zeros(cells + 1, self.out_channels)
        bev = bev.index_add(0, index.reshape(-1), lifted.reshape(-1, self.out_channels))
        bev = bev[:cells].view(batch, height, width, self.out_channels)
        return bev.permute(0, 3, 1, 2).contiguous()
