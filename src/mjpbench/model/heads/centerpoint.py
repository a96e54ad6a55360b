"""CenterPoint detection head (model name `head` when task = det): targets, losses, decoding.

Follows mmdet3d's `CenterHead` with BEVFusion's nuScenes settings: a shared 3x3 conv (64 ch),
six task groups, each with separate 2-conv branches for heatmap (classes of the group), reg
(sub-cell offset, 2), height (gravity-centre z, 1), dim (log w, l, h, 3), rot (sin, cos) and vel
(vx, vy). Targets: a gaussian of CenterPoint's `gaussian_radius` (min_overlap 0.1, min radius 2)
per box on the BEV grid; regression at the centre cell. Losses: gaussian focal loss on the
heatmap (normalised by the number of peaks), L1 on the regression with code weights (velocity
0.2) times 0.25, as in the config.

Decoding (post-processing, outside the timed/counted forward pass): per group top-K heatmap
peaks (K = 500), box reconstruction, score threshold 0.1, the centre-limit range, then
**circle NMS** per group with CenterPoint's nuScenes radii (official CenterPoint nuScenes
test_cfg: `circle_nms=True`, min_radius [4, 12, 10, 1, 0.85, 0.175] compared with squared centre
distance in metres, 83 boxes kept per group), and at most 500 boxes per sample.

Box layout everywhere: (x, y, z, w, l, h, yaw, vx, vy) in the LiDAR frame, gravity centre,
length along (cos yaw, sin yaw). The dim target stores log(w, l, h) in that same order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mjpbench.data.classes import DETECTION_CLASSES

TASK_GROUPS: tuple[tuple[str, ...], ...] = (
    ("car",),
    ("truck", "construction_vehicle"),
    ("bus", "trailer"),
    ("barrier",),
    ("motorcycle", "bicycle"),
    ("pedestrian", "traffic_cone"),
)
# name -> output channels of each regression branch
COMMON_HEADS: dict[str, int] = {"reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2}
CODE_WEIGHTS: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
BBOX_LOSS_WEIGHT = 0.25
CIRCLE_NMS_RADIUS: tuple[float, ...] = (4.0, 12.0, 10.0, 1.0, 0.85, 0.175)


@dataclass(frozen=True)
class DecodeConfig:
    """CenterPoint nuScenes test_cfg values."""

    topk: int = 500
    score_threshold: float = 0.1
    post_center_range: tuple[float, ...] = (-61.2, -61.2, -10.0, 61.2, 61.2, 10.0)
    nms_radius: tuple[float, ...] = CIRCLE_NMS_RADIUS
    post_max_size: int = 83
    max_per_sample: int = 500


def gaussian_radius(height: float, width: float, min_overlap: float = 0.1) -> float:
    """CenterPoint's `gaussian_radius` (from CornerNet, with CenterPoint's /2 denominators kept,
    so radii match the reference implementation's targets)."""
    b1 = height + width
    c1 = width * height * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1**2 - 4 * c1)) / 2
    a2, b2, c2 = 4.0, 2 * (height + width), (1 - min_overlap) * width * height
    r2 = (b2 + math.sqrt(b2**2 - 4 * a2 * c2)) / 2
    a3, b3, c3 = 4 * min_overlap, -2 * min_overlap * (height + width), (min_overlap - 1) * width * height
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def gaussian_2d(radius: int) -> Tensor:
    """(2r+1, 2r+1) gaussian with sigma = diameter / 6 and peak 1 (values < eps*max set to 0)."""
    sigma = (2 * radius + 1) / 6
    y = torch.arange(-radius, radius + 1, dtype=torch.float32)[:, None]
    x = torch.arange(-radius, radius + 1, dtype=torch.float32)[None, :]
    g = torch.exp(-(x * x + y * y) / (2 * sigma * sigma))
    g[g < torch.finfo(torch.float32).eps * g.max()] = 0
    return g


def draw_gaussian(heatmap: Tensor, cx: int, cy: int, radius: int) -> None:
    """Max-paste a gaussian of `radius` centred at column cx, row cy into heatmap (H, W)."""
    g = gaussian_2d(radius)
    h, w = heatmap.shape
    left, right = min(cx, radius), min(w - cx, radius + 1)
    top, bottom = min(cy, radius), min(h - cy, radius + 1)
    region = heatmap[cy - top : cy + bottom, cx - left : cx + right]
    patch = g[radius - top : radius + bottom, radius - left : radius + right]
    torch.maximum(region, patch, out=region)


@dataclass
class GridSpec:
    """The BEV output grid: origin (x_min, y_min), cell size (dx, dy), size (W, H)."""

    x_min: float
    y_min: float
    dx: float
    dy: float
    width: int
    height: int

    @staticmethod
    def from_range(point_range: Sequence[float], bev_size: tuple[int, int]) -> GridSpec:
        w, h = bev_size
        return GridSpec(point_range[0], point_range[1], (point_range[3] - point_range[0]) / w, (point_range[4] - point_range[1]) / h, w, h)


@dataclass
class DetTargets:
    """Per task group: heatmap (B, C_g, H, W), box targets (B, K, 10), flat indices (B, K),
    object mask (B, K) and per-code weight mask (B, K, 10) (velocity zeroed where unknown)."""

    heatmaps: list[Tensor]
    boxes: list[Tensor]
    indices: list[Tensor]
    masks: list[Tensor]
    weights: list[Tensor]


def build_targets(
    gt_boxes: list[Tensor],
    gt_labels: list[Tensor],
    grid: GridSpec,
    velocity_valid: list[Tensor] | None = None,
    max_objs: int = 500,
    min_radius: int = 2,
    min_overlap: float = 0.1,
) -> DetTargets:
    """CenterPoint targets for a batch (see mmdet3d `CenterHead.get_targets_single`)."""
    bsz = len(gt_boxes)
    out = DetTargets([], [], [], [], [])
    for group in TASK_GROUPS:
        class_ids = [DETECTION_CLASSES.index(c) for c in group]
        heat = torch.zeros(bsz, len(group), grid.height, grid.width)
        boxes = torch.zeros(bsz, max_objs, 10)
        inds = torch.zeros(bsz, max_objs, dtype=torch.int64)
        mask = torch.zeros(bsz, max_objs)
        weights = torch.zeros(bsz, max_objs, 10)
        for b in range(bsz):
            k = 0
            labels = gt_labels[b].tolist()
            for m, label in enumerate(labels):
                if label not in class_ids or k >= max_objs:
                    continue
                x, y, z, w, l, h, yaw, vx, vy = gt_boxes[b][m].tolist()
                # mmdet3d: the box's x extent in cells is its length (dx), the y extent its width.
                radius = gaussian_radius(w / grid.dy, l / grid.dx, min_overlap)
                radius = max(min_radius, int(radius))
                fx = (x - grid.x_min) / grid.dx
                fy = (y - grid.y_min) / grid.dy
                cx, cy = int(math.floor(fx)), int(math.floor(fy))
                if not (0 <= cx < grid.width and 0 <= cy < grid.height):
                    continue
                draw_gaussian(heat[b, class_ids.index(label)], cx, cy, radius)
                inds[b, k] = cy * grid.width + cx
                mask[b, k] = 1
                boxes[b, k] = torch.tensor(
                    [fx - cx, fy - cy, z, math.log(w), math.log(l), math.log(h), math.sin(yaw), math.cos(yaw), vx, vy]
                )
                weights[b, k] = torch.tensor(CODE_WEIGHTS)
                if velocity_valid is not None and not bool(velocity_valid[b][m]):
                    weights[b, k, 8:] = 0
                k += 1
        out.heatmaps.append(heat)
        out.boxes.append(boxes)
        out.indices.append(inds)
        out.masks.append(mask)
        out.weights.append(weights)
    return out


def gaussian_focal_loss(pred: Tensor, target: Tensor, alpha: float = 2.0, gamma: float = 4.0, eps: float = 1e-12) -> Tensor:
    """CornerNet/CenterNet focal loss on probabilities, summed (caller normalises)."""
    pos_w = target.eq(1).float()
    neg_w = (1 - target).pow(gamma)
    pos = -(pred + eps).log() * (1 - pred).pow(alpha) * pos_w
    neg = -(1 - pred + eps).log() * pred.pow(alpha) * neg_w
    return (pos + neg).sum()


class SeparateHead(nn.Module):
    """One task group's branches: each a 3x3 conv + BN + ReLU, then a 3x3 conv to its outputs."""

    def __init__(self, in_channels: int, heads: dict[str, int], head_conv: int = 64) -> None:
        super().__init__()
        self.names = tuple(heads)
        branches = {}
        for name, cout in heads.items():
            last = nn.Conv2d(head_conv, cout, 3, padding=1, bias=True)
            if name == "heatmap":
                # prior probability 0.1 at init, as CenterPoint does, so the focal loss starts sane
                nn.init.constant_(last.bias, -2.19)
            branches[name] = nn.Sequential(
                nn.Conv2d(in_channels, head_conv, 3, padding=1, bias=False), nn.BatchNorm2d(head_conv), nn.ReLU(inplace=True), last
            )
        self.branches = nn.ModuleDict(branches)

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        return {name: self.branches[name](x) for name in self.names}


class CenterPointHead(nn.Module):
    """BEV feature (B, C, H, W) -> per task group dict of raw maps."""

    def __init__(self, in_channels: int, grid: GridSpec, share_channels: int = 64, head_conv: int = 64, decode: DecodeConfig | None = None) -> None:
        super().__init__()
        self.grid = grid
        self.decode_cfg = decode or DecodeConfig()
        self.shared = nn.Sequential(nn.Conv2d(in_channels, share_channels, 3, padding=1, bias=True), nn.BatchNorm2d(share_channels), nn.ReLU(inplace=True))
        self.tasks = nn.ModuleList(
            [SeparateHead(share_channels, {**COMMON_HEADS, "heatmap": len(group)}, head_conv) for group in TASK_GROUPS]
        )

    def forward(self, bev: Tensor) -> list[dict[str, Tensor]]:
        x = self.shared(bev)
        return [task(x) for task in self.tasks]

    # ----------------------------------------------------------------------------- loss
    def loss(
        self,
        preds: list[dict[str, Tensor]],
        gt_boxes: list[Tensor],
        gt_labels: list[Tensor],
        velocity_valid: list[Tensor] | None = None,
    ) -> dict[str, Tensor]:
        """{"heatmap_<g>", "bbox_<g>" per group, "loss": their sum}."""
        targets = build_targets([b.detach().cpu() for b in gt_boxes], [l.cpu() for l in gt_labels], self.grid, velocity_valid)
        device = preds[0]["heatmap"].device
        losses: dict[str, Tensor] = {}
        total = torch.zeros((), device=device)
        for g, pred in enumerate(preds):
            heat_t = targets.heatmaps[g].to(device)
            heat_p = pred["heatmap"].sigmoid().clamp(1e-4, 1 - 1e-4)
            num_pos = max(float(heat_t.eq(1).sum()), 1.0)
            l_heat = gaussian_focal_loss(heat_p, heat_t) / num_pos
            box_p = torch.cat([pred[n] for n in COMMON_HEADS], dim=1)  # (B, 10, H, W)
            bsz, c = box_p.shape[:2]
            flat = box_p.view(bsz, c, -1).permute(0, 2, 1)  # (B, HW, 10)
            ind = targets.indices[g].to(device)
            gathered = flat.gather(1, ind[..., None].expand(-1, -1, c))
            w = targets.weights[g].to(device)
            num = float(targets.masks[g].sum())
            l_box = (F.l1_loss(gathered, targets.boxes[g].to(device), reduction="none") * w).sum() / (num + 1e-4)
            losses[f"heatmap_{g}"] = l_heat
            losses[f"bbox_{g}"] = BBOX_LOSS_WEIGHT * l_box
            total = total + l_heat + BBOX_LOSS_WEIGHT * l_box
        losses["loss"] = total
        return losses

    # ----------------------------------------------------------------------------- decode
    @torch.no_grad()
    def decode(self, preds: list[dict[str, Tensor]]) -> list[tuple[Tensor, Tensor, Tensor]]:
        """Per sample (boxes (K, 9), scores (K,), labels (K,) in DETECTION_CLASSES)."""
        cfg = self.decode_cfg
        bsz = preds[0]["heatmap"].shape[0]
        per_sample: list[list[tuple[Tensor, Tensor, Tensor]]] = [[] for _ in range(bsz)]
        for g, (group, pred) in enumerate(zip(TASK_GROUPS, preds)):
            boxes, scores, labels = decode_group(pred, self.grid, cfg.topk)
            class_ids = torch.tensor([DETECTION_CLASSES.index(c) for c in group], device=labels.device)
            for b in range(bsz):
                bx, sc, lb = boxes[b], scores[b], class_ids[labels[b]]
                lo = torch.tensor(cfg.post_center_range[:3], device=bx.device)
                hi = torch.tensor(cfg.post_center_range[3:], device=bx.device)
                ok = (sc > cfg.score_threshold) & (bx[:, :3] >= lo).all(1) & (bx[:, :3] <= hi).all(1)
                bx, sc, lb = bx[ok], sc[ok], lb[ok]
                keep = circle_nms(bx[:, :2], sc, cfg.nms_radius[g], cfg.post_max_size)
                per_sample[b].append((bx[keep], sc[keep], lb[keep]))
        results = []
        for parts in per_sample:
            bx = torch.cat([p[0] for p in parts])
            sc = torch.cat([p[1] for p in parts])
            lb = torch.cat([p[2] for p in parts])
            order = sc.argsort(descending=True)[: cfg.max_per_sample]
            results.append((bx[order], sc[order], lb[order]))
        return results


def decode_group(pred: dict[str, Tensor], grid: GridSpec, topk: int) -> tuple[Tensor, Tensor, Tensor]:
    """Top-K peaks over (classes x H x W) of one group -> boxes (B, K, 9), scores, group labels."""
    heat = pred["heatmap"].sigmoid()
    bsz, ncls, h, w = heat.shape
    k = min(topk, ncls * h * w)
    scores, flat = heat.view(bsz, -1).topk(k)
    labels = flat // (h * w)
    cell = flat % (h * w)
    rows, cols = cell // w, cell % w

    def at(name: str) -> Tensor:
        m = pred[name]
        return m.view(bsz, m.shape[1], -1).gather(2, cell[:, None, :].expand(-1, m.shape[1], -1)).permute(0, 2, 1)

    reg, height, dim, rot, vel = at("reg"), at("height"), at("dim"), at("rot"), at("vel")
    x = (cols.float() + reg[..., 0]) * grid.dx + grid.x_min
    y = (rows.float() + reg[..., 1]) * grid.dy + grid.y_min
    yaw = torch.atan2(rot[..., 0], rot[..., 1])
    boxes = torch.cat([x[..., None], y[..., None], height, dim.exp(), yaw[..., None], vel], dim=-1)
    return boxes, scores, labels


def circle_nms(centers: Tensor, scores: Tensor, radius_sq: float, post_max_size: int) -> Tensor:
    """Indices kept by greedy circle NMS (CenterPoint): in score order, a box suppresses every
    lower-scored box whose squared centre distance is <= radius_sq. At most post_max_size kept."""
    order = scores.argsort(descending=True)
    c = centers[order]
    d2 = (c[:, None, :] - c[None, :, :]).pow(2).sum(-1)
    close = (d2 <= radius_sq).cpu().numpy()
    suppressed = np.zeros(len(order), dtype=bool)
    kept: list[int] = []
    for i in range(len(order)):
        if suppressed[i]:
            continue
        kept.append(i)
        if len(kept) >= post_max_size:
            break
        suppressed |= close[i]
    return order[torch.as_tensor(kept, dtype=torch.int64, device=order.device)]
