"""Predictors that read the LiDAR BEV, and the occupied-cells-only selection (`MJPDesign`).

* `lidar_density`: points per predictor cell, (B, Z, H, W) counts over `point_range` (row i along
  y, column j along x, slab k along z: the cell-score contract of `index_multiplier`).
* `LidarBEVPredictor` (design input "lidar"): log(1 + density) of every height slab as a channel,
  plus three fixed coordinate channels (x, y, range), through three small convolutions (3x3 conv-
  BN-ReLU, 3x3 conv-BN-ReLU, 1x1 conv to one logit per slab). Ada3D's predictor likewise reads
  cheap LiDAR BEV features with a few convs; unlike a front camera it sees the whole grid. The
  density map is data movement only (a bincount), so the predictor's MACs are its convs.
* `FusedInputPredictor` (design input "camera+lidar"): the paper's camera predictor, whose cell
  logits enter the LiDAR convolutions as Z more channels.
* `cell_occupancy`, `mask_empty_cells`, `occupied_topk` (design cells "occupied"): Ada3D keeps
  top-k among non-empty cells only. r counts input units here (voxels, tokens; DESIGN.md §2), so
  the model does not keep a cell count: it pushes every empty cell's score below every occupied
  one (`EMPTY_CELL_OFFSET`, order among empty cells kept) before the index multiplier, and the
  usual per-unit top-k follows. Voxels always lie in occupied cells, so their ranking is
  unchanged; a camera token takes the max over its frustum's cells and so ranks by the occupied
  cells it crosses, and a token crossing only empty cells goes before any that crosses an
  occupied one. `occupied_topk` is the same rule at cell level: it keeps exactly
  round_half_up((1 - r) x occupied) cells per sample and never an empty one.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mjpbench.model.index_multiplier import NO_CELL_LOGIT, point_cell_index
from mjpbench.model.heads.segmentation import conv_classifier
from mjpbench.model.keep import select_keep
from mjpbench.model.predictor import cell_centres

# Added to the score of a cell without LiDAR voxels under cells="occupied": far below any logit
# the predictor produces (so every occupied cell outranks every empty one) and far above
# `NO_CELL_LOGIT` (tokens whose frustum leaves the grid stay last).
EMPTY_CELL_OFFSET = NO_CELL_LOGIT / 2


def lidar_density(
    points: Sequence[Tensor],
    point_range: tuple[float, float, float, float, float, float],
    grid: tuple[int, int, int],
) -> Tensor:
    """(B, Z, H, W) float32 number of points of each cloud (N_i, >= 3) in each cell of the (W, H, Z)
    grid over `point_range`; points outside it are not counted.

    Example:
        >>> pts = torch.tensor([[0.5, 0.5, 0.5], [0.6, 0.1, 0.9], [-0.5, 0.5, 0.5]])
        >>> lidar_density([pts], (-1.0, -1.0, 0.0, 1.0, 1.0, 1.0), (2, 2, 1))[0, 0].tolist()
        [[0.0, 0.0], [1.0, 2.0]]
    """
    width, height, slabs = grid
    cells = width * height * slabs
    maps = []
    for cloud in points:
        flat = point_cell_index(cloud[None, :, :3], point_range, grid)[0]
        flat = flat[flat >= 0]
        maps.append(torch.bincount(flat, minlength=cells).to(torch.float32))
    if not maps:
        return torch.zeros(0, slabs, height, width)
    return torch.stack(maps).view(len(maps), slabs, height, width)


def cell_occupancy(cells: Tensor, batch_size: int, grid: tuple[int, int, int]) -> Tensor:
    """(B, Z, H, W) bool: which cells hold at least one voxel, from the voxels' flat cell indices
    (`IndexMultiplier.voxel_cells`)."""
    width, height, slabs = grid
    count = torch.bincount(cells.reshape(-1), minlength=batch_size * slabs * height * width)
    return (count > 0).view(batch_size, slabs, height, width)


def mask_empty_cells(scores: Tensor, occupied: Tensor) -> Tensor:
    """`scores` with every cell outside `occupied` moved below every occupied cell (see module
    docstring); differentiable (the offset is a constant)."""
    return torch.where(occupied, scores, scores + EMPTY_CELL_OFFSET)


def occupied_topk(scores: Tensor, occupied: Tensor, ratio: float) -> Tensor:
    """Cell keep mask (B, Z, H, W) bool: per sample, the round_half_up((1 - r) x n_occupied)
    best-scoring occupied cells; an empty cell is never kept.

    Example:
        >>> s = torch.tensor([[[[3.0, 2.0, 1.0, 0.0]]]])
        >>> occ = torch.tensor([[[[False, True, True, True]]]])
        >>> occupied_topk(s, occ, 0.5).int().tolist()
        [[[[0, 1, 1, 0]]]]
    """
    keep = torch.zeros_like(occupied, dtype=torch.bool)
    batch = torch.arange(scores.shape[0], device=scores.device).view(-1, 1, 1, 1).expand_as(scores)
    if bool(occupied.any()):
        keep[occupied] = select_keep(scores[occupied], ratio, "topk", groups=batch[occupied])
    return keep


def _coordinate_channels(
    point_range: tuple[float, float, float, float, float, float], grid: tuple[int, int, int]
) -> Tensor:
    """(1, 3, H, W): cell-centre x and y over half the range's extent, and range over its max."""
    x_min, y_min, _, x_max, y_max, _ = point_range
    width, height, _ = grid
    centres = cell_centres(point_range, (width, height, 1)).reshape(height, width, 3)
    x = centres[..., 0] / max(abs(x_min), abs(x_max))
    y = centres[..., 1] / max(abs(y_min), abs(y_max))
    r = torch.sqrt(x * x + y * y) / (2**0.5)
    return torch.stack([x, y, r])[None].to(torch.float32)


class LidarBEVPredictor(nn.Module):
    """LiDAR points -> (B, Z, H, W) cell logits through three small convs (module docstring).

    `extra_channels` > 0: `forward` takes a (B, extra_channels, H, W) map to read as well (the
    fused predictor passes the camera predictor's logits)."""

    def __init__(
        self,
        grid: tuple[int, int, int],
        point_range: tuple[float, float, float, float, float, float],
        hidden_channels: int = 16,
        extra_channels: int = 0,
    ) -> None:
        super().__init__()
        self.grid = tuple(grid)
        self.point_range = tuple(point_range)
        self.extra_channels = int(extra_channels)
        slabs = self.grid[2]
        in_channels = slabs + 3 + self.extra_channels
        self.convs = conv_classifier(in_channels, hidden_channels, slabs)
        for module in self.convs:
            if isinstance(module, nn.Conv2d) and module.kernel_size == (3, 3):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        self.register_buffer("coords", _coordinate_channels(self.point_range, self.grid), persistent=False)

    def forward(self, points: Sequence[Tensor], extra: Tensor | None = None) -> Tensor:
        density = lidar_density(points, self.point_range, self.grid).to(self.coords.device)
        batch = density.shape[0]
        parts = [torch.log1p(density), self.coords.expand(batch, -1, -1, -1)]
        if self.extra_channels:
            if extra is None:
                raise ValueError("this predictor reads an extra map: pass `extra`")
            parts.append(extra)
        return self.convs(torch.cat(parts, dim=1))


class FusedInputPredictor(nn.Module):
    """The paper's camera predictor and a LiDAR BEV predictor that reads its logits."""

    def __init__(self, camera: nn.Module, lidar: LidarBEVPredictor) -> None:
        super().__init__()
        self.camera = camera
        self.lidar = lidar
        self.views = camera.views  # type: ignore[attr-defined]

    def forward(
        self, images: Tensor, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor, points: Sequence[Tensor]
    ) -> Tensor:
        camera_logits = self.camera(images, intrinsics, img_aug, camera_to_lidar)
        return self.lidar(points, extra=camera_logits)
