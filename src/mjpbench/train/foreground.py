"""Foreground maps from the ground truth, for supervising the predictor (`MJPDesign.supervision`).

Training only: these read the batch's boxes or map raster, which the inference path never sees.

* det (`box_heatmap`): CenterPoint's Gaussian heatmap of the ground-truth boxes on a BEV grid over
  `point_range`, every class in one map (max over boxes), each Gaussian's radius CenterPoint's
  `gaussian_radius` (min overlap 0.1) x `radius_scale`, at least `min_radius` cells. Ada3D
  supervises its predictor with this map with the radius enlarged, so the cells around an
  object, which its points and its camera patches also occupy, count as foreground too.
* seg (`map_foreground`): 1 where any map layer covers the cell centre (nearest sample of the
  segmentation raster), else 0.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from mjpbench.errors import InputError
from mjpbench.model.batch import Batch
from mjpbench.model.heads.centerpoint import GridSpec, draw_gaussian, gaussian_radius
from mjpbench.presets import ModelConfig


def box_heatmap(
    gt_boxes: list[Tensor],
    point_range: tuple[float, ...],
    size: tuple[int, int],
    radius_scale: float = 2.0,
    min_radius: int = 2,
    min_overlap: float = 0.1,
) -> Tensor:
    """(B, H, W) float32 in [0, 1]: the Gaussian heatmap of every box (x, y, z, w, l, h, ...) on
    the (W, H) grid `size` over `point_range`; row i along y, column j along x.

    Example:
        >>> box = torch.tensor([[0.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]])
        >>> box_heatmap([box], (-8.0, -8.0, -1.0, 8.0, 8.0, 1.0), (16, 16))[0, 8, 8].item()
        1.0
    """
    grid = GridSpec.from_range(point_range, size)
    heat = torch.zeros(len(gt_boxes), grid.height, grid.width)
    for b, boxes in enumerate(gt_boxes):
        for row in boxes.tolist():
            x, y, _, w, l = row[:5]
            # As CenterPoint's targets: the box's x extent in cells is its length, y its width.
            radius = max(min_radius, int(gaussian_radius(w / grid.dy, l / grid.dx, min_overlap) * radius_scale))
            cx, cy = int(math.floor((x - grid.x_min) / grid.dx)), int(math.floor((y - grid.y_min) / grid.dy))
            if 0 <= cx < grid.width and 0 <= cy < grid.height:
                draw_gaussian(heat[b], cx, cy, radius)
    return heat


def map_foreground(
    bev_map: Tensor, seg_range: float, seg_resolution: float, point_range: tuple[float, ...], size: tuple[int, int]
) -> Tensor:
    """(B, H, W) float32 0/1: whether any layer of the (B, L, S, S) map raster on the seg grid
    [-seg_range, seg_range)^2 covers each cell centre of the (W, H) grid over `point_range`."""
    width, height = size
    x_min, y_min, _, x_max, y_max, _ = point_range
    xs = x_min + (torch.arange(width, dtype=torch.float64) + 0.5) * (x_max - x_min) / width
    ys = y_min + (torch.arange(height, dtype=torch.float64) + 0.5) * (y_max - y_min) / height
    cols = torch.floor((xs + seg_range) / seg_resolution).to(torch.int64)
    rows = torch.floor((ys + seg_range) / seg_resolution).to(torch.int64)
    side = bev_map.shape[-1]
    inside = ((rows >= 0) & (rows < side))[:, None] & ((cols >= 0) & (cols < side))[None, :]
    any_layer = bev_map.amax(dim=1)  # (B, S, S)
    sampled = any_layer[:, rows.clamp(0, side - 1)][:, :, cols.clamp(0, side - 1)]
    return (sampled * inside.to(sampled.dtype)).to(torch.float32)


def foreground_map(batch: Batch, task: str, cfg: ModelConfig, size: tuple[int, int], radius_scale: float) -> Tensor:
    """The task's foreground map (B, H, W) on the (W, H) grid `size` over `cfg.point_range`."""
    if task == "det":
        if batch.gt_boxes is None:
            raise InputError("batch: foreground supervision needs gt_boxes")
        heat = box_heatmap([b.cpu() for b in batch.gt_boxes], cfg.point_range, size, radius_scale)
        return heat.to(batch.images.device)
    if batch.bev_map is None:
        raise InputError("batch: foreground supervision needs bev_map (the samples carry no map raster)")
    return map_foreground(batch.bev_map, cfg.seg_range, cfg.seg_resolution, cfg.point_range, size)
