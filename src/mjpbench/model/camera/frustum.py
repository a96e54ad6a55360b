"""Per-token camera frusta in the LiDAR frame: the geometry of the LSS lift and of its inverse.

Lift-Splat-Shoot (and BEVFusion's `BaseTransform.get_geometry`) places, for every feature-map
location and every depth bin d, a 3D point: the pixel is mapped back through the image
augmentation (resize + crop), then through K^-1 to a camera ray, scaled to depth d, and carried
into the LiDAR frame. Here the feature map is the DeiT token grid, so there is one frustum per
token. The same points drive the LSS pooling and the index multiplier (which scores a token by
the pruning-grid cells its frustum crosses), so both live in this one function.

Pixel convention: continuous input-image coordinates in which pixel column k covers [k, k+1),
the convention of projecting a point with K and scaling by the resize factor; the token (i, j) of
a patch-p grid covers columns [j*p, (j+1)*p) and its centre is ((j + 0.5) * p, (i + 0.5) * p).
Depth values follow BEVFusion: `torch.arange(start, stop, step)` of the `depth_bins` triple (the
bin start values, e.g. 1.0, 1.5, ..., 59.5 for (1, 60, 0.5): 118 bins).
"""

from __future__ import annotations

import torch
from torch import Tensor


def depth_values(depth_bins: tuple[float, float, float], device: torch.device | None = None) -> Tensor:
    """The D depth values (metres) of the `(start, stop, step)` triple, float32."""
    start, stop, step = depth_bins
    if step <= 0 or stop <= start or start <= 0:
        raise ValueError(f"depth_bins must be (start > 0, stop > start, step > 0), got {depth_bins}")
    return torch.arange(start, stop, step, dtype=torch.float64, device=device).to(torch.float32)


def token_pixel_centres(token_grid: tuple[int, int], patch_size: int, device: torch.device | None = None) -> Tensor:
    """(T, 2) input-image pixel (u, v) of each token centre, tokens in row-major (fH, fW) order."""
    f_h, f_w = token_grid
    v = (torch.arange(f_h, dtype=torch.float32, device=device) + 0.5) * patch_size
    u = (torch.arange(f_w, dtype=torch.float32, device=device) + 0.5) * patch_size
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu.reshape(-1), vv.reshape(-1)], dim=-1)


def token_frustum_points(
    intrinsics: Tensor,
    img_aug: Tensor,
    camera_to_lidar: Tensor,
    token_grid: tuple[int, int],
    patch_size: int,
    depth_bins: tuple[float, float, float],
) -> Tensor:
    """LiDAR-frame points (B, N, T, D, 3) of every token centre at every depth bin.

    Args:
        intrinsics: (B, N, 3, 3) K of the native (un-augmented) image.
        img_aug: (B, N, 3, 3) homogeneous 2D map from native pixels to input pixels.
        camera_to_lidar: (B, N, 4, 4).
        token_grid: (fH, fW) tokens per camera; T = fH * fW in row-major order.
        patch_size: pixels per token side in the input image.
        depth_bins: (start, stop, step) in metres along the camera z axis.
    """
    device = intrinsics.device
    # Geometry in float64: K^-1 and the augmentation inverse of a 1600-pixel camera lose
    # centimetres at 60 m in float32.
    k = intrinsics.to(torch.float64)
    aug = img_aug.to(torch.float64)
    c2l = camera_to_lidar.to(torch.float64)
    uv = token_pixel_centres(token_grid, patch_size, device).to(torch.float64)  # (T, 2)
    ones = torch.ones_like(uv[:, :1])
    uv1 = torch.cat([uv, ones], dim=-1)  # (T, 3) input pixels, homogeneous
    native = torch.einsum("bnij,tj->bnti", torch.linalg.inv(aug), uv1)
    native = native / native[..., 2:3]  # a projective (not only affine) aug is undone too
    rays = torch.einsum("bnij,bntj->bnti", torch.linalg.inv(k), native)  # z = 1
    depths = depth_values(depth_bins, device).to(torch.float64)  # (D,)
    cam = rays[:, :, :, None, :] * depths[None, None, None, :, None]  # (B, N, T, D, 3)
    rot = c2l[:, :, :3, :3]
    trans = c2l[:, :, :3, 3]
    lidar = torch.einsum("bnij,bntdj->bntdi", rot, cam) + trans[:, :, None, None, :]
    return lidar.to(torch.float32)
