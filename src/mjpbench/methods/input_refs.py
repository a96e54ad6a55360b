"""Input-pruning references the paper does not have: random, a geometric ROI rule, and an oracle.

Each is a `KeepPolicy` installed on the anchor (`MJPModel.keep_policy`): it scores every input
unit (non-empty voxel, camera patch token) and keeps the best `round_half_up((1 - r) n)` of each
sample and modality with `select_keep`, so every reference realizes exactly r, like MJP's top-k.
The predictor never runs, so their GFLOPs hold no predictor cost; scoring runs outside the nine
modules ("other"). Each is then finetuned from the shared anchor on its own masks (the hard path)
with the task loss, for MJP's stage 2–4 budget (`finetune.finetune_budget`).

* random: scores drawn uniformly per sample, seeded by (seed, the sample's point cloud), so a
  sample gets the same mask in every evaluation and measurement.
* geometric: near-and-low first for voxels (BEV distance, penalised outside a height band around
  the road), and for tokens low image rows first (sky rows are dropped first; in a forward camera
  a lower row looks at nearer ground), the horizontal distance from the image centre breaking ties.
* oracle: ground truth decides. Voxels whose centre lies in a GT box dilated by `margin` metres
  (det) or on a map element (seg) come first, then the rest by distance; tokens whose patch
  overlaps a GT box's projection (det) or shows a map-element voxel (seg) come first, then rows as
  in geometric. The oracle reads each sample's ground truth from a table keyed by its point cloud's
  bytes, built from the run's samples, because measurement batches carry no targets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from mjpbench.data.sample import Sample
from mjpbench.errors import InputError
from mjpbench.methods.registry import PrunedModel, RunContext
from mjpbench.model.batch import Batch
from mjpbench.model.keep import select_keep
from mjpbench.model.lidar.voxelize import Voxels
from mjpbench.model.mjp_model import KeepMasks, MJPModel
from mjpbench.object_voxels import Truth, build_truth, cloud_key, object_points
from mjpbench.object_voxels import voxel_centres as _centres

# Height band (LiDAR frame, sensor about 1.8 m above the road) where road users live.
HEIGHT_BAND = (-2.5, 1.5)


def voxel_centres(model: MJPModel, voxels: Voxels) -> Tensor:
    """(V, 3) centre of each voxel in the LiDAR frame."""
    return _centres(model.cfg.point_range, model.cfg.voxel_size, voxels)


def _masks(voxel_scores: Tensor, token_scores: Tensor, voxels: Voxels, ratio: float) -> KeepMasks:
    return KeepMasks(voxels=select_keep(voxel_scores, ratio, "topk", voxels.coords[:, 0]),
                     tokens=select_keep(token_scores, ratio, "topk", None))


def _row_scores(batch_size: int, n_cam: int, grid: tuple[int, int], device: torch.device) -> Tensor:
    """Per token: lower rows higher (row fraction in [0, 1]), centre columns ahead by < 0.01."""
    f_h, f_w = grid
    rows = torch.arange(f_h, dtype=torch.float64, device=device)[:, None] / max(f_h - 1, 1)
    cols = torch.arange(f_w, dtype=torch.float64, device=device)[None, :]
    centre = (f_w - 1) / 2
    score = rows - 0.01 * (cols - centre).abs() / max(centre, 1.0)
    return score.reshape(1, 1, -1).expand(batch_size, n_cam, -1).clone()


def geometric_voxel_scores(centres: Tensor, max_range: float) -> Tensor:
    """Near first; outside the height band a voxel ranks behind every voxel inside it."""
    dist = torch.linalg.norm(centres[:, :2], dim=1) / max_range
    low, high = HEIGHT_BAND
    outside = ((centres[:, 2] < low) | (centres[:, 2] > high)).to(torch.float64)
    return -dist - 2.0 * outside


@dataclass
class RandomKeep:
    """Uniform random scores per sample, seeded by (seed, the sample's cloud)."""

    model: MJPModel
    seed: int = 0

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        n_tok = self.model.camera_backbone.num_tokens
        bsz, n_cam = batch.images.shape[:2]
        vox_scores = torch.empty(len(voxels), dtype=torch.float64)
        tok_scores = torch.empty(bsz, n_cam, n_tok, dtype=torch.float64)
        owner = voxels.coords[:, 0].cpu()
        for b, pts in enumerate(batch.points):
            gen = _sample_generator(self.seed, pts)
            mine = owner == b
            vox_scores[mine] = torch.rand(int(mine.sum()), generator=gen, dtype=torch.float64)
            tok_scores[b] = torch.rand(n_cam, n_tok, generator=gen, dtype=torch.float64)
        dev = batch.images.device
        return _masks(vox_scores.to(dev), tok_scores.to(dev), voxels, ratio)


def _sample_generator(seed: int, points: Tensor) -> torch.Generator:
    """A generator seeded by (seed, the sample's cloud): one sample, one mask, in every pass."""
    digest = int(cloud_key(points)[:12], 16)
    return torch.Generator().manual_seed(hash((seed, digest)) & 0x7FFF_FFFF_FFFF)


@dataclass
class RandomCellsKeep:
    """Uniform random scores per predictor *cell*, mapped to voxels and tokens by MJP's own index
    multiplier: MJP's region-wise granularity without its content awareness."""

    model: MJPModel
    seed: int = 0

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        width, height, slabs = self.model.cfg.predictor_grid
        cells = torch.stack([torch.rand(slabs, height, width, generator=_sample_generator(self.seed, pts))
                             for pts in batch.points]).to(batch.images.device)
        geometry = self.model.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
        vox, tok = self.model.index_multiplier(cells, voxels.coords, frustum_points=geometry.points)
        return _masks(vox, tok, voxels, ratio)


@dataclass
class GeometricKeep:
    """The hand-written ROI rule (module docstring)."""

    model: MJPModel

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        x0, y0, _, x1, y1, _ = self.model.cfg.point_range
        max_range = math.hypot(max(abs(x0), x1), max(abs(y0), y1))
        vox = geometric_voxel_scores(voxel_centres(self.model, voxels), max_range)
        bsz, n_cam = batch.images.shape[:2]
        tok = _row_scores(bsz, n_cam, self.model.camera_backbone.token_grid, batch.images.device)
        return _masks(vox, tok, voxels, ratio)


def box_corners(boxes: Tensor, margin: float) -> Tensor:
    """(M, 8, 3) corners of the boxes grown by `margin`."""
    signs = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=boxes.dtype)
    half = torch.stack([boxes[:, 4] / 2 + margin, boxes[:, 3] / 2 + margin, boxes[:, 5] / 2 + margin], 1)
    local = signs[None] * half[:, None]
    cos, sin = torch.cos(boxes[:, 6])[:, None], torch.sin(boxes[:, 6])[:, None]
    x = local[..., 0] * cos - local[..., 1] * sin
    y = local[..., 0] * sin + local[..., 1] * cos
    return torch.stack([x, y, local[..., 2]], -1) + boxes[:, None, :3]


def project(points: Tensor, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor) -> tuple[Tensor, Tensor]:
    """LiDAR-frame points (..., 3) -> input-image pixels (..., 2) and camera depth (...)."""
    lidar_to_cam = torch.linalg.inv(camera_to_lidar.to(torch.float64))
    p = points.to(torch.float64)
    cam = p @ lidar_to_cam[:3, :3].T + lidar_to_cam[:3, 3]
    depth = cam[..., 2]
    uv1 = cam @ intrinsics.to(torch.float64).T
    uv1 = uv1 / uv1[..., 2:3].clamp(min=1e-6)
    pix = uv1 @ img_aug.to(torch.float64).T
    return pix[..., :2], depth


@dataclass
class OracleKeep:
    """Ground truth first (module docstring); `truth` maps `cloud_key` to each sample's truth."""

    model: MJPModel
    truth: dict[str, Truth] = field(default_factory=dict)
    margin: float = 1.0

    def _truth(self, points: Tensor) -> Truth:
        key = cloud_key(points)
        if key not in self.truth:
            raise InputError("oracle: no ground truth for this sample (only the run's train/val samples are known)")
        return self.truth[key]

    def _important_voxels(self, centres: Tensor, truth: Truth) -> Tensor:
        return object_points(centres, truth, self.model.task, self.margin)

    def _important_tokens(self, batch: Batch, b: int, truth: Truth, centres: Tensor, vital: Tensor) -> Tensor:
        """(N_cam, T) bool: the token's patch overlaps a box projection (det) or a vital voxel (seg)."""
        backbone = self.model.camera_backbone
        f_h, f_w = backbone.token_grid
        p = backbone.patch_size
        n_cam = batch.images.shape[1]
        out = torch.zeros(n_cam, f_h, f_w, dtype=torch.bool)
        for c in range(n_cam):
            intr, aug, c2l = batch.intrinsics[b, c].cpu(), batch.img_aug[b, c].cpu(), batch.camera_to_lidar[b, c].cpu()
            if self.model.task == "det" and truth.boxes.numel():
                pix, depth = project(box_corners(truth.boxes.double(), self.margin), intr, aug, c2l)
                for k in range(pix.shape[0]):
                    front = depth[k] > 0.1
                    if not bool(front.any()):
                        continue
                    u, v = pix[k][front, 0], pix[k][front, 1]
                    c0, c1 = int(math.floor(u.min() / p)), int(math.floor(u.max() / p))
                    r0, r1 = int(math.floor(v.min() / p)), int(math.floor(v.max() / p))
                    c0, c1, r0, r1 = max(c0, 0), min(c1, f_w - 1), max(r0, 0), min(r1, f_h - 1)
                    if c0 <= c1 and r0 <= r1:
                        out[c, r0 : r1 + 1, c0 : c1 + 1] = True
            elif bool(vital.any()):
                pix, depth = project(centres[vital].cpu(), intr, aug, c2l)
                front = depth > 0.1
                col = torch.floor(pix[front, 0] / p).long()
                row = torch.floor(pix[front, 1] / p).long()
                ok = (col >= 0) & (col < f_w) & (row >= 0) & (row < f_h)
                out[c, row[ok], col[ok]] = True
        return out.reshape(n_cam, f_h * f_w)

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        x0, y0, _, x1, y1, _ = self.model.cfg.point_range
        max_range = math.hypot(max(abs(x0), x1), max(abs(y0), y1))
        centres = voxel_centres(self.model, voxels)
        dev = batch.images.device
        bsz, n_cam = batch.images.shape[:2]
        vox = -torch.linalg.norm(centres[:, :2], dim=1) / max_range  # in (-1, 0]
        tok = _row_scores(bsz, n_cam, self.model.camera_backbone.token_grid, dev)  # in [-0.01, 1]
        owner = voxels.coords[:, 0]
        for b, pts in enumerate(batch.points):
            truth = self._truth(pts)
            mine = owner == b
            vital = self._important_voxels(centres[mine], truth)
            idx = torch.nonzero(mine).squeeze(1)
            vox[idx[vital]] += 10.0
            tok[b] += 10.0 * self._important_tokens(batch, b, truth, centres[mine], vital).to(dev, torch.float64)
        return _masks(vox, tok, voxels, ratio)


class _InputReference:
    """Shared `build`: anchor -> install the policy -> finetune on its masks (hard path)."""

    name = ""
    summary = ""
    kind = "input"

    def policy(self, model: MJPModel, ctx: RunContext):  # noqa: ANN201 - a KeepPolicy
        raise NotImplementedError

    knob_range = (0.0, 0.95)

    def apply_knob(self, model: MJPModel, knob: float, ctx: RunContext) -> PrunedModel:
        """The anchor with this rule installed at drop ratio `knob`, not finetuned."""
        model.keep_policy = self.policy(model, ctx)
        if knob == 0.0:
            return PrunedModel(model.eval(), 0.0, "off", "topk", knob=0.0)
        return PrunedModel(model.eval(), knob, "hard", "topk", knob=knob)

    def build(self, ctx: RunContext) -> PrunedModel:
        from mjpbench.methods.finetune import finetune, finetune_budget, trained_anchor

        # The knob is the drop ratio itself; a matched-GFLOPs comparison may set another one
        # (these rules add no predictor cost, so at MJP's r they spend less).
        knob = ctx.ratio if ctx.knob is None else float(ctx.knob)
        pruned = self.apply_knob(trained_anchor(ctx), knob, ctx)
        if knob == 0.0:
            # Nothing dropped: the anchor itself, exactly (no finetuning changes it).
            pruned.info = {"finetune_iters": 0}
            return pruned
        iters = finetune_budget(ctx.preset)
        log = finetune(pruned.model, ctx, iters, mode="hard", ratio=knob)
        pruned.model.eval()
        pruned.info = {"finetune_iters": iters, "finetune_seconds": log.seconds}
        return pruned


class RandomPruner(_InputReference):
    name = "random"
    summary = "reference: drop r of the voxels and tokens uniformly at random per sample, finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> RandomKeep:
        return RandomKeep(model, ctx.seed)


class RandomCellsPruner(_InputReference):
    name = "random_cells"
    summary = "reference: drop r of the voxels and tokens by random predictor cells (MJP's regions, no content), finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> RandomCellsKeep:
        return RandomCellsKeep(model, ctx.seed)


class GeometricPruner(_InputReference):
    name = "geometric"
    summary = "reference: hand-written ROI rule (near/low voxels, lower image rows first), finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> GeometricKeep:
        return GeometricKeep(model)


class OraclePruner(_InputReference):
    name = "oracle"
    summary = "reference (upper bound): keep GT boxes / map elements (+1 m margin) first, finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> OracleKeep:
        samples: Sequence[Sample] = [d[i] for d in (ctx.train_data, ctx.val_data) for i in range(len(d))]
        return OracleKeep(model, build_truth(samples, model.cfg.point_range))
