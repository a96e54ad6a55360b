"""BEVFusion's map-segmentation head (`BEVSegmentationHead`) with its sigmoid focal loss.

The BEV feature covers the LiDAR xy range; the output grid is [-seg_range, seg_range)^2 at
seg_resolution (BEVFusion: +-50 m at 0.5 m -> 200 x 200). `BEVGridTransform` resamples the
feature at the output cell centres with bilinear `grid_sample`; then two 3x3 conv + BN + ReLU
and a 1x1 conv to one logit per map layer.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mjpbench.data.classes import MAP_LAYERS



def conv_classifier(in_channels: int, hidden: int, out_channels: int) -> nn.Sequential:
    """BEVFusion's map-segmentation classifier shape: two 3x3 conv + BN + ReLU, then a 1x1 conv to
    `out_channels` logits per BEV cell (also the LiDAR pruning predictor's convs)."""
    return nn.Sequential(
        nn.Conv2d(in_channels, hidden, 3, padding=1, bias=False),
        nn.BatchNorm2d(hidden),
        nn.ReLU(inplace=True),
        nn.Conv2d(hidden, hidden, 3, padding=1, bias=False),
        nn.BatchNorm2d(hidden),
        nn.ReLU(inplace=True),
        nn.Conv2d(hidden, out_channels, 1),
    )

class BEVGridTransform(nn.Module):
    """Resample (B, C, H, W) over `in_range` (x_min, y_min, x_max, y_max) to the seg grid."""

    def __init__(self, in_range: Sequence[float], seg_range: float, seg_resolution: float) -> None:
        super().__init__()
        x_min, y_min, x_max, y_max = in_range
        size = int(round(2 * seg_range / seg_resolution))
        centres = -seg_range + (torch.arange(size, dtype=torch.float32) + 0.5) * seg_resolution
        # align_corners=False: -1 / +1 are the outer edges of the input's border cells.
        gx = (centres - x_min) / (x_max - x_min) * 2 - 1
        gy = (centres - y_min) / (y_max - y_min) * 2 - 1
        grid = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), dim=-1)  # (S, S, 2): [..., 0] = x
        self.register_buffer("grid", grid[None], persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        grid = self.grid.expand(x.shape[0], -1, -1, -1)
        return F.grid_sample(x, grid, mode="bilinear", align_corners=False)


def sigmoid_focal_loss(logits: Tensor, target: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Mean sigmoid focal loss (RetinaNet), as BEVFusion's seg head applies per class."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    loss = ce * (1 - p_t).pow(gamma)
    alpha_t = alpha * target + (1 - alpha) * (1 - target)
    return (alpha_t * loss).mean()


class SegmentationHead(nn.Module):
    """BEV feature -> (B, len(MAP_LAYERS), S, S) logits on the seg output grid."""

    def __init__(
        self,
        in_channels: int,
        in_range: Sequence[float],
        seg_range: float,
        seg_resolution: float,
        classes: Sequence[str] = MAP_LAYERS,
        hidden_channels: int | None = None,
    ) -> None:
        """hidden_channels: width of the two 3x3 convs (None = in_channels, BEVFusion's choice)."""
        super().__init__()
        hidden = hidden_channels or in_channels
        self.classes = tuple(classes)
        self.transform = BEVGridTransform(in_range, seg_range, seg_resolution)
        self.classifier = conv_classifier(in_channels, hidden, len(self.classes))

    def forward(self, bev: Tensor) -> Tensor:
        return self.classifier(self.transform(bev))

    def loss(self, logits: Tensor, target: Tensor) -> dict[str, Tensor]:
        """{"<layer>/focal" per class, "loss": their sum} (BEVFusion sums the per-class losses)."""
        losses = {f"{name}/focal": sigmoid_focal_loss(logits[:, k], target[:, k]) for k, name in enumerate(self.classes)}
        losses["loss"] = torch.stack(list(losses.values())).sum()
        return losses
