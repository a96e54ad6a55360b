"""Input-pruning references the paper does not have: random, a geometric ROI rule, two
content-aware zero-cost rules (LiDAR density, feature magnitude) and an oracle.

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
* lidar_density: the predictor cells holding the most LiDAR points first (`DensityKeep`).
* feature_magnitude: SPS-Conv's magnitude importance of the cheap VFE features, the largest over
  a cell's voxels, cells first by it (`MagnitudeKeep`; why this feature in its docstring).
  These two and random_cells score predictor *cells* and map them to voxels and tokens by MJP's
  own index multiplier (`cell_masks`), so they prune with MJP's region granularity.
* oracle: ground truth decides. Voxels whose centre lies in a GT box dilated by `margin` metres
  (det) or on a map element (seg) come first, then the rest by distance; tokens whose patch
  overlaps a GT box's projection (det) or shows a map-element voxel (seg) come first, then rows as
  in geometric. The oracle reads each sample's ground truth from a table keyed by its point cloud's
  bytes, built from the run's samples, because measurement batches carry no targets; a training
  batch's augmented clouds are in no table, so there it reads the targets the batch carries (boxes
  and map augmented with the cloud).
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
from mjpbench.model.lidar_predictor import lidar_density
from mjpbench.model.mjp_model import KeepMasks, MJPModel
from mjpbench.model.unit_draw import sample_generator, uniform_unit_draws
from mjpbench.object_tokens import box_corners, project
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
        vox_scores, tok_scores = uniform_unit_draws(batch.points, voxels.coords[:, 0], batch.images.shape[1], n_tok,
                                                    self.seed)
        dev = batch.images.device
        return _masks(vox_scores.to(dev), tok_scores.to(dev), voxels, ratio)


def cell_masks(model: MJPModel, batch: Batch, voxels: Voxels, cells: Tensor, ratio: float) -> KeepMasks:
    """Keep masks from per-cell scores (B, Z, H, W) on the predictor grid, mapped to the units by
    MJP's own index multiplier (a voxel takes its cell's score, a token the best cell along its
    frustum), then top-k per sample and modality: the path of every cell-based reference."""
    geometry = model.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
    vox, tok = model.index_multiplier(cells, voxels.coords, frustum_points=geometry.points)
    return _masks(vox, tok, voxels, ratio)


def cell_ranks(values: Tensor) -> Tensor:
    """(B, Z, H, W) per-cell values -> float64 scores of the same shape that order each sample's
    cells by value, ties by the lower flat cell index (k H W + i W + j): the best cell scores
    Z H W, the last 1. Distinct scores make a cell's voxels rank together, so top-k splits at
    most the one cell at the boundary, and the order never depends on voxel numbering."""
    flat = values.flatten(1)
    n = flat.shape[1]
    order = torch.sort(flat, dim=1, descending=True, stable=True).indices
    place = torch.arange(n, 0, -1, dtype=torch.float64, device=values.device).expand_as(order)
    return torch.empty(flat.shape, dtype=torch.float64, device=values.device).scatter_(1, order, place).view_as(values)


@dataclass
class RandomCellsKeep:
    """Uniform random scores per predictor *cell*, mapped to voxels and tokens by MJP's own index
    multiplier: MJP's region-wise granularity without its content awareness."""

    model: MJPModel
    seed: int = 0

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        width, height, slabs = self.model.cfg.predictor_grid
        cells = torch.stack([torch.rand(slabs, height, width, generator=sample_generator(self.seed, pts))
                             for pts in batch.points]).to(batch.images.device)
        return cell_masks(self.model, batch, voxels, cells, ratio)


def _grid_cells(model: MJPModel) -> tuple[int, tuple[int, int, int]]:
    width, height, slabs = model.cfg.predictor_grid
    return slabs * height * width, (slabs, height, width)


def voxel_magnitude(model: MJPModel, voxels: Voxels) -> Tensor:
    """(V,) float64: SPS-Conv's magnitude importance of each voxel's cheap feature, the mean
    absolute value over channels of the VFE output (the mean point: x, y, z, intensity, ring)."""
    features = model.voxel_encoder(voxels).features
    return features.to(torch.float64).abs().mean(1)


def cell_magnitude(model: MJPModel, voxels: Voxels) -> Tensor:
    """(B, Z, H, W) float64: the largest `voxel_magnitude` among each cell's voxels, -1 for a cell
    without voxels (below every magnitude, which is >= 0)."""
    n_cells, shape = _grid_cells(model)
    cells = model.index_multiplier.voxel_cells(voxels.coords)
    out = torch.full((voxels.batch_size * n_cells,), -1.0, dtype=torch.float64, device=voxels.coords.device)
    out.scatter_reduce_(0, cells, voxel_magnitude(model, voxels), reduce="amax", include_self=True)
    return out.view(voxels.batch_size, *shape)


@dataclass
class DensityKeep:
    """The densest predictor cells first: per cell the sample's LiDAR point count (raw points, not
    the up to `max_points_per_voxel` a voxel stores: `lidar_predictor.lidar_density`, the map the
    LiDAR-BEV MJP variants read), ranked by `cell_ranks` (ties: lower cell index) and mapped to
    voxels and tokens like random_cells (`cell_masks`). No learning and no ground truth: the prior
    that returns gather on surfaces near the sensor and on objects (Ada3D's density guide, alone).
    A token ranks by the densest cell its frustum reaches, so tokens that see near ground go first."""

    model: MJPModel

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        cfg = self.model.cfg
        cells = cell_ranks(lidar_density(batch.points, cfg.point_range, cfg.predictor_grid)).to(batch.images.device)
        return cell_masks(self.model, batch, voxels, cells, ratio)


@dataclass
class MagnitudeKeep:
    """SPS-Conv's importance without a predictor, moved to the input: a cell scores the largest
    feature magnitude among its voxels (`cell_magnitude`), ranked and mapped to voxels and tokens
    like random_cells (`cell_masks`).

    Why this feature and this statistic: SPS-Conv (CVMI-Lab/SPS-Conv, `attn_pred`) ranks the
    voxels entering a sparse conv by the mean absolute value of their features over channels and
    lets the low ones skip the layer. Here pruning happens before the LiDAR backbone, and the only
    feature every voxel has there without running any learned layer is the VFE output (MeanVFE:
    the mean point), so that is what is scored: zero MACs, nothing trained, nothing extra to
    measure. Running the anchor's first sparse conv on every voxel to score it would be closer to
    SPS-Conv, which scores learned features inside the backbone, but it is neither free nor input
    pruning. The statistic is SPS-Conv's
    own (mean |f|, not an L2 norm: the order differs little and it is the reference's rule);
    scoring calls the anchor's `voxel_encoder`, so its time (no MACs) shows under that module. The
    max over a cell's voxels says a cell matters if any voxel in it does (the index multiplier's
    OR over a token's cells). Read with care: on raw inputs the magnitude is dominated by the
    coordinates and the intensity, so this rule favours far and bright returns; that is what the
    transfer gives, untuned.
    """

    model: MJPModel

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks:
        cells = cell_ranks(cell_magnitude(self.model, voxels)).to(batch.images.device)
        return cell_masks(self.model, batch, voxels, cells, ratio)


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


@dataclass
class OracleKeep:
    """Ground truth first (module docstring); `truth` maps `cloud_key` to each sample's truth."""

    model: MJPModel
    truth: dict[str, Truth] = field(default_factory=dict)
    margin: float = 1.0

    def _truth(self, batch: Batch, b: int) -> Truth:
        """Sample b's truth: from the table where its cloud is a known sample's (evaluation and
        measurement: batches without targets), else from the targets its batch carries (training,
        where augmentation moved the cloud, its boxes and its map together)."""
        key = cloud_key(batch.points[b])
        if key in self.truth:
            return self.truth[key]
        if self.model.task == "det" and batch.gt_boxes is not None:
            return Truth(batch.gt_boxes[b].cpu(), None)
        if self.model.task == "seg" and batch.bev_map is not None:
            cfg = self.model.cfg
            return Truth(torch.zeros(0, 9), batch.bev_map[b].cpu().numpy() > 0.5,
                         (-cfg.seg_range, -cfg.seg_range, cfg.seg_resolution))
        raise InputError("oracle: no ground truth for this sample (not one of the run's train/val samples, "
                         "and its batch carries no targets)")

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
        for b in range(len(batch.points)):
            truth = self._truth(batch, b)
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


class LidarDensityPruner(_InputReference):
    name = "lidar_density"
    summary = "reference: keep the predictor cells with the most LiDAR points (voxels and tokens by cell), finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> DensityKeep:
        return DensityKeep(model)


class FeatureMagnitudePruner(_InputReference):
    name = "feature_magnitude"
    summary = "reference (SPS-Conv): keep the cells whose voxels have the largest VFE feature magnitude, finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> MagnitudeKeep:
        return MagnitudeKeep(model)


class OraclePruner(_InputReference):
    name = "oracle"
    summary = "reference (upper bound): keep GT boxes / map elements (+1 m margin) first, finetuned"

    def policy(self, model: MJPModel, ctx: RunContext) -> OracleKeep:
        samples: Sequence[Sample] = [d[i] for d in (ctx.train_data, ctx.val_data) for i in range(len(d))]
        return OracleKeep(model, build_truth(samples, model.cfg.point_range))
