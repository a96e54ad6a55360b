"""Index multiplier: from the predictor's cell scores to one score per actual input unit.

The predictor scores a (Z, H, W) grid of cells over `point_range` (model contract: scores are
(B, Z, H, W), row i along y, column j along x, slab k along z). Pruning removes *inputs*, so
each input unit takes the score of the cells it occupies:

* LiDAR voxel [b, z, y, x] (voxel-grid coords, mmdet3d order) -> the cell containing it. The
  voxel grid must nest in the cell grid: cells per axis divide the voxel counts per axis
  (paper: 1024x1024x80 voxels in 128x128x16 cells, 8x8x5 voxels per cell; small: 512x512x40 in
  64x64x8, also 8x8x5). Checked at construction.
* camera token -> the cells its frustum crosses (`token_frustum_points`, the LSS lift's geometry
  run in reverse, the paper's "inverse of the camera-to-BEV transformation"). Aggregation: the
  *max* logit over the frustum samples that fall in the grid. A token's content is lifted along
  its whole ray, and it matters if any cell along that ray matters, so the token is an OR over
  its cells; with the paper's threshold this reads "a patch is removed only if every cell its
  frustum reaches is dropped" (max logit >= 0 iff some cell has sigmoid >= 0.5). A mean would
  let the many empty cells along a ray outvote the one that holds an object. Tokens with no
  sample in the grid (sky above 8 m, rays leaving the range) get `no_cell_score`, below every
  real score and negative, so top-k drops them first and the threshold drops them.
* camera token, scored at the road (`ground_token_scores`, design option `token_cells="ground"`):
  the cell where the ray through the token's centre meets the road, ego z = 0, as inverse
  perspective mapping reads a camera for the map. What a map is about lies on the road, while
  nearly every ray passes over some kept map cell somewhere along its 1-60 m of depth, so the max
  along the frustum scores almost every ground-viewing token alike (seg, r = 0.5: 52.5 % of the
  map's tokens kept, content-blind 50 %; scored at the road, 86.6 %, with the same mIoU: that
  model barely reads its camera, `results/lanes/README.md`). A ray that meets the road outside the
  frustum's depth range or the grid (sky, the horizon) gets `NO_CELL_LOGIT`.

Voxel and token scores stay logits; `mjpbench.model.keep` turns them into keep masks.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from mjpbench.errors import InputError

# Score of a token whose frustum never enters the grid: far below any logit the predictor
# produces, yet finite so relaxations (s - theta) / temperature never see inf - inf.
NO_CELL_LOGIT = -1.0e4


def nesting_ratio(
    point_range: tuple[float, float, float, float, float, float],
    voxel_size: tuple[float, float, float],
    predictor_grid: tuple[int, int, int],
) -> tuple[int, int, int]:
    """Voxels per predictor cell along (x, y, z); an `InputError` if the grids do not nest."""
    ratios = []
    for axis, (size, cells) in enumerate(zip(voxel_size, predictor_grid)):
        extent = point_range[axis + 3] - point_range[axis]
        voxels = extent / size
        if abs(voxels - round(voxels)) > 1e-6 * max(voxels, 1.0):
            raise InputError(f"voxel_size: {size} does not divide the range extent {extent} on axis {'xyz'[axis]}")
        voxels = round(voxels)
        if voxels % cells:
            raise InputError(
                f"predictor_grid: {cells} cells on axis {'xyz'[axis]} do not divide {voxels} voxels"
            )
        ratios.append(voxels // cells)
    return (ratios[0], ratios[1], ratios[2])


def point_cell_index(
    points: Tensor,
    point_range: tuple[float, float, float, float, float, float],
    predictor_grid: tuple[int, int, int],
) -> Tensor:
    """Flat index b*Z*H*W + k*H*W + i*W + j of the cell holding each point of (B, ..., 3) points,
    or -1 outside the grid."""
    x_min, y_min, z_min, x_max, y_max, z_max = point_range
    width, height, slabs = predictor_grid
    x, y, z = points.unbind(-1)
    col = torch.floor((x - x_min) * (width / (x_max - x_min))).to(torch.int64)
    row = torch.floor((y - y_min) * (height / (y_max - y_min))).to(torch.int64)
    slab = torch.floor((z - z_min) * (slabs / (z_max - z_min))).to(torch.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height) & (slab >= 0) & (slab < slabs)
    batch = torch.arange(points.shape[0], device=points.device).view(-1, *([1] * (points.dim() - 2)))
    flat = ((batch * slabs + slab) * height + row) * width + col
    return torch.where(inside, flat, torch.full_like(flat, -1))


class IndexMultiplier(nn.Module):
    """Cell scores (B, Z, H, W) -> (voxel scores (V,), token scores (B, N, T)). No parameters."""

    def __init__(
        self,
        point_range: tuple[float, float, float, float, float, float],
        voxel_size: tuple[float, float, float],
        predictor_grid: tuple[int, int, int],
    ) -> None:
        super().__init__()
        self.point_range = tuple(point_range)
        self.voxel_size = tuple(voxel_size)
        self.predictor_grid = tuple(predictor_grid)
        self.voxels_per_cell = nesting_ratio(point_range, voxel_size, predictor_grid)

    def voxel_cells(self, voxel_coords: Tensor) -> Tensor:
        """(V,) flat cell index of voxels given as int64 [batch, z, y, x] voxel-grid coords."""
        width, height, slabs = self.predictor_grid
        rx, ry, rz = self.voxels_per_cell
        b, z, y, x = voxel_coords.to(torch.int64).unbind(-1)
        return ((b * slabs + z // rz) * height + y // ry) * width + x // rx

    def frustum_cells(self, frustum_points: Tensor) -> Tensor:
        """(B, N, T, D) flat cell index of each frustum sample, -1 outside the grid.

        Depends on calibration only, so a caller may compute it once per batch.
        """
        return point_cell_index(frustum_points, self.point_range, self.predictor_grid)

    def token_scores(self, scores: Tensor, frustum_cells: Tensor) -> Tensor:
        """(B, N, T) max cell logit along each token's frustum (`NO_CELL_LOGIT` if none)."""
        flat = scores.reshape(-1)
        inside = frustum_cells >= 0
        sampled = flat[frustum_cells.clamp(min=0)]
        sampled = torch.where(inside, sampled, torch.full_like(sampled, float("-inf")))
        best = sampled.amax(dim=-1)
        return torch.where(inside.any(dim=-1), best, torch.full_like(best, NO_CELL_LOGIT))

    def ground_token_scores(self, scores: Tensor, frustum_points: Tensor, lidar_to_ego: Tensor) -> Tensor:
        """(B, N, T) logit of the cell where each token's centre ray meets the road (`NO_CELL_LOGIT`
        where it does not, within the frustum's depth range and the grid).

        `frustum_points` (B, N, T, D, 3) are the ray's points at increasing depth (LiDAR frame); the
        road is ego z = 0, i.e. n . p + d = 0 with (n, d) the third row of `lidar_to_ego` (B, 4, 4).
        """
        near, far = frustum_points[..., 0, :].double(), frustum_points[..., -1, :].double()
        plane = lidar_to_ego.double()[:, 2]  # (B, 4)
        normal, offset = plane[:, None, None, :3], plane[:, None, None, 3]
        h_near = (near * normal).sum(-1) + offset  # height above the road, (B, N, T)
        h_far = (far * normal).sum(-1) + offset
        # The ray goes down through the road between its first and last depth sample.
        crosses = (h_near >= 0) & (h_far < 0)
        # Where it does not cross, the fraction is meaningless (or 0/0) and is replaced, never used.
        along = torch.where(crosses, h_near / (h_near - h_far), torch.zeros_like(h_near))
        ground = (near + along[..., None] * (far - near)).float()
        cells = point_cell_index(ground, self.point_range, self.predictor_grid)
        cells = torch.where(crosses, cells, torch.full_like(cells, -1))
        sampled = scores.reshape(-1)[cells.clamp(min=0)]
        return torch.where(cells >= 0, sampled, torch.full_like(sampled, NO_CELL_LOGIT))

    def forward(
        self,
        scores: Tensor,
        voxel_coords: Tensor,
        frustum_points: Tensor | None = None,
        frustum_cells: Tensor | None = None,
        road_from: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """(voxel_scores (V,), token_scores (B, N, T)).

        Pass either `frustum_points` (B, N, T, D, 3) or their precomputed `frustum_cells`; tokens take
        the max along their frustum, or, given `road_from` (the batch's `lidar_to_ego`, and then
        `frustum_points`), the cell where their centre ray meets the road.
        """
        expected = tuple(reversed(self.predictor_grid))
        if scores.dim() != 4 or tuple(scores.shape[1:]) != expected:
            raise ValueError(f"scores must be (B, {expected[0]}, {expected[1]}, {expected[2]}), got {tuple(scores.shape)}")
        voxel_scores = scores.reshape(-1)[self.voxel_cells(voxel_coords)]
        if road_from is not None:
            if frustum_points is None:
                raise ValueError("scoring tokens at the road needs frustum_points")
            return voxel_scores, self.ground_token_scores(scores, frustum_points, road_from)
        if frustum_cells is None:
            if frustum_points is None:
                raise ValueError("give frustum_points or frustum_cells")
            frustum_cells = self.frustum_cells(frustum_points)
        return voxel_scores, self.token_scores(scores, frustum_cells)
