"""Pruning index predictor: ResNet34-style residual trunk over 1..6 camera views -> cell logits.

Trunk: the ResNet stem (7x7 stride-2 conv, BN, ReLU, 3x3 stride-2 max pool) and four stages of
BasicBlocks (`predictor_blocks`, `predictor_widths`; the paper's (3, 4, 6, 3), (64, 128, 256, 512)
is ResNet34), strides 1, 2, 2, 2 (output stride 32). The same trunk weights serve every view.
Views are the first `views` cameras of `PREDICTOR_VIEW_ORDER` (front first), picked out of the
batch's CAMERAS-ordered images.

Image -> grid map (the paper does not say how a 2D trunk yields a W x H x Z index; this is our
choice). A 1x1 "neck" conv reduces the last feature map to a few channels, so that sampling it at
every cell stays cheap. Each cell centre (Z x H x W of them, over `point_range`) is projected into
each used view (camera_to_lidar^-1, K, img_aug; calibration only, so computed once per forward
from the batch) and the neck features are sampled bilinearly there (zero when the centre is
behind the camera or outside the image); views that see a cell are averaged. Each cell then gets
a learned positional embedding, factorised as a per-BEV-column term plus a per-height-slab term
(4 % of the parameters of a full per-cell table at paper scale), and a flag saying whether any
view saw it, so cells no camera sees still get a learned prior. A per-cell MLP (1x1x1 convs)
gives one logit per cell, and a residual 3x3 conv over the BEV plane (the Z slabs as channels)
lets neighbouring cells agree.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from mjpbench.data.classes import CAMERAS, PREDICTOR_VIEW_ORDER
from mjpbench.errors import InputError
from mjpbench.model.counting import is_counting

# Cells closer than this to a camera plane are treated as behind it (projection blows up).
_MIN_DEPTH = 0.1


def check_views(views: object) -> int:
    """`views` if it is an integer in 1..6; an `InputError("views: ...")` otherwise."""
    if isinstance(views, bool) or not isinstance(views, int) or not 1 <= views <= len(PREDICTOR_VIEW_ORDER):
        raise InputError(f"views: must be an integer in 1..{len(PREDICTOR_VIEW_ORDER)}, got {views!r}")
    return views


class BasicBlock(nn.Module):
    """ResNet BasicBlock: two 3x3 conv-BN, identity or 1x1 projection shortcut, ReLU."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetTrunk(nn.Module):
    """ResNet stem + four BasicBlock stages; output stride 32."""

    def __init__(self, blocks: tuple[int, ...], widths: tuple[int, ...]) -> None:
        super().__init__()
        if len(blocks) != len(widths) or not blocks:
            raise ValueError(f"predictor_blocks {blocks} and predictor_widths {widths} must pair up")
        self.stem = nn.Sequential(
            nn.Conv2d(3, widths[0], 7, 2, 3, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        stages = []
        in_channels = widths[0]
        for index, (count, width) in enumerate(zip(blocks, widths)):
            stride = 1 if index == 0 else 2
            layers = [BasicBlock(in_channels, width, stride)]
            layers += [BasicBlock(width, width) for _ in range(count - 1)]
            stages.append(nn.Sequential(*layers))
            in_channels = width
        self.stages = nn.Sequential(*stages)
        self.out_channels = in_channels
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: Tensor) -> Tensor:
        return self.stages(self.stem(images))


def cell_centres(
    point_range: tuple[float, float, float, float, float, float], grid: tuple[int, int, int]
) -> Tensor:
    """(Z*H*W, 3) LiDAR-frame centres of the (W, H, Z) grid cells, flattened in (Z, H, W) order."""
    x_min, y_min, z_min, x_max, y_max, z_max = point_range
    width, height, slabs = grid
    xs = x_min + (torch.arange(width, dtype=torch.float64) + 0.5) * (x_max - x_min) / width
    ys = y_min + (torch.arange(height, dtype=torch.float64) + 0.5) * (y_max - y_min) / height
    zs = z_min + (torch.arange(slabs, dtype=torch.float64) + 0.5) * (z_max - z_min) / slabs
    zz, yy, xx = torch.meshgrid(zs, ys, xs, indexing="ij")
    return torch.stack([xx.reshape(-1), yy.reshape(-1), zz.reshape(-1)], dim=-1)


def project_to_input(
    points: Tensor,
    intrinsics: Tensor,
    img_aug: Tensor,
    camera_to_lidar: Tensor,
    image_size: tuple[int, int],
) -> tuple[Tensor, Tensor]:
    """Input-image pixels (B, V, P, 2) of LiDAR points (P, 3) and a (B, V, P) "visible" mask.

    Calibration tensors are (B, V, ...). Visible: in front of the camera (depth > 0.1 m) and
    inside [0, W) x [0, H) of the input image (continuous pixel coordinates).
    """
    lidar_to_camera = torch.linalg.inv(camera_to_lidar.to(torch.float64))
    pts = points.to(torch.float64).to(intrinsics.device)
    cam = torch.einsum("bvij,pj->bvpi", lidar_to_camera[..., :3, :3], pts) + lidar_to_camera[..., None, :3, 3]
    depth = cam[..., 2]
    pix = torch.einsum("bvij,bvpj->bvpi", intrinsics.to(torch.float64), cam)
    pix = pix / pix[..., 2:3].clamp(min=_MIN_DEPTH) * (depth > _MIN_DEPTH).unsqueeze(-1)
    aug = torch.einsum("bvij,bvpj->bvpi", img_aug.to(torch.float64), pix)
    uv = aug[..., :2] / aug[..., 2:3].clamp(min=1e-9)
    width, height = image_size
    visible = (
        (depth > _MIN_DEPTH) & (uv[..., 0] >= 0) & (uv[..., 0] < width) & (uv[..., 1] >= 0) & (uv[..., 1] < height)
    )
    return uv.to(torch.float32), visible


class PruningIndexPredictor(nn.Module):
    """Camera views -> (B, Z, H, W) logits over the pruning grid (see module docstring)."""

    def __init__(
        self,
        views: int,
        blocks: tuple[int, ...],
        widths: tuple[int, ...],
        grid: tuple[int, int, int],
        point_range: tuple[float, float, float, float, float, float],
        image_size: tuple[int, int],
        neck_channels: int = 32,
        embed_channels: int = 16,
        hidden_channels: int = 32,
        input_scale: float = 1.0,
    ) -> None:
        """grid is (W, H, Z) cells; image_size is the model input (W, H).

        input_scale < 1 resizes the views (bilinear) before the trunk: the trunk's cost falls with
        its square while the cell sampling, done in normalised image coordinates, is unchanged.
        """
        super().__init__()
        self.views = check_views(views)
        if not 0.0 < input_scale <= 1.0:
            raise InputError(f"input_scale: must be in (0, 1], got {input_scale!r}")
        self.input_scale = float(input_scale)
        # Indices into the batch's CAMERAS-ordered images of the views this predictor looks at.
        self.view_index = tuple(CAMERAS.index(name) for name in PREDICTOR_VIEW_ORDER[: self.views])
        self.grid = tuple(grid)
        self.point_range = tuple(point_range)
        self.image_size = tuple(image_size)
        width, height, slabs = self.grid
        self.trunk = ResNetTrunk(tuple(blocks), tuple(widths))
        self.neck = nn.Sequential(
            nn.Conv2d(self.trunk.out_channels, neck_channels, 1, bias=False),
            nn.BatchNorm2d(neck_channels),
            nn.ReLU(inplace=True),
        )
        self.column_embed = nn.Parameter(torch.zeros(embed_channels, height, width))
        self.slab_embed = nn.Parameter(torch.zeros(embed_channels, slabs))
        nn.init.trunc_normal_(self.column_embed, std=0.02)
        nn.init.trunc_normal_(self.slab_embed, std=0.02)
        self.cell_head = nn.Sequential(
            nn.Conv3d(neck_channels + embed_channels + 1, hidden_channels, 1),
            nn.ReLU(inplace=True),
            nn.Conv3d(hidden_channels, 1, 1),
        )
        self.context = nn.Conv2d(slabs, slabs, 3, padding=1)
        nn.init.zeros_(self.context.weight)  # starts as identity through the residual
        nn.init.zeros_(self.context.bias)
        self.register_buffer("centres", cell_centres(self.point_range, self.grid).to(torch.float32), persistent=False)
        self._grid_cache: tuple[tuple[Tensor, ...], tuple[Tensor, Tensor]] | None = None

    def sampling_grid(self, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor) -> tuple[Tensor, Tensor]:
        """grid_sample coordinates (B, V, P, 2) in [-1, 1] and visibility (B, V, P) of the cell
        centres in the used views; inputs are the batch's (B, 6, ...) calibration tensors.

        A pure function of the calibration, projected in float64 for every cell: the last result
        is kept and reused while the same calibration comes again (every frame of one rig at
        inference), which was a third of the predictor's time."""
        index = list(self.view_index)
        calibration = (intrinsics[:, index], img_aug[:, index], camera_to_lidar[:, index])
        if is_counting():  # counters see the projection's MACs on every frame
            return self._project(*calibration)
        cached = self._grid_cache
        if cached is not None and all(
            a.shape == b.shape and a.device == b.device and torch.equal(a, b) for a, b in zip(cached[0], calibration)
        ):
            return cached[1]
        result = self._project(*calibration)
        self._grid_cache = (tuple(t.detach().clone() for t in calibration), result)
        return result

    def _project(self, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor) -> tuple[Tensor, Tensor]:
        uv, visible = project_to_input(self.centres, intrinsics, img_aug, camera_to_lidar, self.image_size)
        width, height = self.image_size
        # align_corners=False: -1 and 1 are the outer edges of the image, i.e. pixel coords 0 and W.
        norm = torch.stack([uv[..., 0] / width * 2 - 1, uv[..., 1] / height * 2 - 1], dim=-1)
        return norm, visible

    def forward(self, images: Tensor, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor) -> Tensor:
        """Logits (B, Z, H, W) from (B, 6, 3, H_in, W_in) images and their calibration."""
        batch = images.shape[0]
        used = images[:, list(self.view_index)]
        views = used.shape[1]
        trunk_input = used.flatten(0, 1)
        if self.input_scale != 1.0:
            trunk_input = F.interpolate(trunk_input, scale_factor=self.input_scale, mode="bilinear", align_corners=False)
        features = self.neck(self.trunk(trunk_input))  # (B*V, C, h, w)
        norm, visible = self.sampling_grid(intrinsics, img_aug, camera_to_lidar)
        cells = norm.shape[2]
        sampled = F.grid_sample(
            features, norm.reshape(batch * views, 1, cells, 2), mode="bilinear", padding_mode="zeros", align_corners=False
        ).view(batch, views, -1, cells)
        weight = visible.to(sampled.dtype)
        seen = weight.sum(dim=1)  # (B, P) number of views that see each cell
        pooled = (sampled * weight.unsqueeze(2)).sum(dim=1) / seen.clamp(min=1).unsqueeze(1)
        width, height, slabs = self.grid
        pooled = pooled.view(batch, -1, slabs, height, width)
        embed = self.column_embed.unsqueeze(1) + self.slab_embed[:, :, None, None]  # (E, Z, H, W)
        flag = (seen > 0).to(pooled.dtype).view(batch, 1, slabs, height, width)
        cell_input = torch.cat([pooled, embed.expand(batch, -1, -1, -1, -1), flag], dim=1)
        logits = _pointwise_mlp(self.cell_head, cell_input).squeeze(1)  # (B, Z, H, W)
        return logits + self.context(logits)


def _pointwise_mlp(mlp: nn.Sequential, x: Tensor) -> Tensor:
    """`mlp` (1x1x1 Conv3d and ReLU layers) applied to (B, C, Z, H, W) as GEMMs over the flattened
    cells: the same weights and result, but CPU conv3d has no fast path for 1x1x1 kernels (it ran
    at a fifth of the speed of the equivalent conv1d)."""
    batch, _, *cells = x.shape
    out = x.flatten(2)
    for layer in mlp:
        if isinstance(layer, nn.Conv3d):
            out = F.conv1d(out, layer.weight.flatten(2), layer.bias)
        else:
            out = layer(out)
    return out.view(batch, -1, *cells)
