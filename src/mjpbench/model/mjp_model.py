"""`MJPModel`: the BEVFusion-style camera + LiDAR model with learned joint input pruning.

Top-level submodules (fixed names; FLOPs and latency are reported per module under them):

    predictor         PruningIndexPredictor: 1..6 camera views -> (B, Z, H, W) cell logits (the
                      paper; `MJPDesign.predictor_input` "lidar" / "camera+lidar" read the LiDAR
                      BEV instead or as well, see `model.lidar_predictor`)
    index_multiplier  IndexMultiplier: cell logits -> per-voxel and per-token logits
    camera_backbone   DeiT on the six images, dropped tokens never enter it (hard path)
    view_transform    LSS lift-splat of the kept tokens -> camera BEV (B, C_cam, H, W)
    voxel_encoder     MeanVFE on the kept voxels
    sparse_encoder    SECOND SparseEncoder on the kept voxels -> LiDAR BEV (B, C_lidar, H, W)
    fuser             ConvFuser
    bev_encoder       SECOND + SECONDFPN
    head              CenterPointHead (task det) or SegmentationHead (task seg)

Forward modes:

* "off": no predictor, nothing pruned: the anchor model.
* "hard" (inference): predictor -> index multiplier -> `select_keep` (top-k to the exact ratio
  per sample and modality, or the paper's threshold 0.5) -> dropped voxels removed before the VFE,
  dropped tokens removed before DeiT and the LSS lift.
* "soft" (training): the same decisions as float keep weights with a straight-through gradient
  (`straight_through_keep`); every unit stays in the tensors and weight 0 is exactly removal.

When the selected masks keep every unit (r = 0 under top-k), the backbones run unmasked, so
r = 0 gives outputs identical to "off" (only the predictor's cost is added).

Voxelization, the frustum geometry (calibration only) and keep selection run in `forward` itself,
outside the nine modules; measurements report them as "other".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, overload

import torch
from torch import Tensor, nn

from mjpbench.errors import InputError
from mjpbench.model.batch import Batch
from mjpbench.model.bev import BEVEncoder, ConvFuser
from mjpbench.model.camera.deit import DeiT
from mjpbench.model.camera.lss import LiftGeometry, LSSTransform
from mjpbench.model.design import MJPDesign
from mjpbench.model.heads.centerpoint import CenterPointHead, GridSpec
from mjpbench.model.heads.segmentation import SegmentationHead
from mjpbench.model.index_multiplier import IndexMultiplier
from mjpbench.model.keep import check_ratio, logistic_noise, select_keep, straight_through_keep
from mjpbench.model.lidar_predictor import FusedInputPredictor, LidarBEVPredictor, cell_occupancy, mask_empty_cells
from mjpbench.model.lidar.sparse_encoder import SparseEncoder
from mjpbench.model.lidar.vfe import MeanVFE
from mjpbench.model.lidar.voxelize import Voxels, voxelize
from mjpbench.model.predictor import PruningIndexPredictor, check_views
from mjpbench.model.unit_draw import uniform_unit_draws
from mjpbench.presets import Preset

# The coverage floor's draw seed: with the sample's cloud it fixes which units a sample's floor
# keeps (`mjpbench.model.unit_draw`), the same in every pass and for every run seed, so two runs
# of a floored design differ only in what they learned.
COVERAGE_FLOOR_SEED = 0
# The Gumbel noise's draw seed (`MJPDesign.sampling_temperature`): another draw than the floor's,
# so a design with both does not keep the units with the largest noise as its floor.
SAMPLING_NOISE_SEED = 1

Task = Literal["det", "seg"]
Mode = Literal["hard", "soft", "off"]
Selection = Literal["topk", "threshold"]
TASKS: tuple[str, ...] = ("det", "seg")
MODES: tuple[str, ...] = ("hard", "soft", "off")


@dataclass
class KeepMasks:
    """Keep decisions per input unit: voxels (V,) in `MJPModel.voxelize` order, tokens (B, 6, T).

    bool (hard) or float in [0, 1] (soft weights); None for a modality means keep all of it.
    """

    voxels: Tensor | None = None
    tokens: Tensor | None = None


class KeepPolicy(Protocol):
    """A keep rule other than the predictor: masks for `voxels` (the batch's voxelization) at `ratio`."""

    def __call__(self, batch: Batch, voxels: Voxels, ratio: float) -> KeepMasks: ...


@dataclass
class DropFractions:
    """Realized fraction of each modality's input units removed (whole batch)."""

    voxels: float = 0.0
    points: float = 0.0
    tokens: float = 0.0


@dataclass
class MJPOutput:
    """Predictions and what produced them.

    preds: det: per task group dict of raw CenterPoint maps; seg: (B, 6, S, S) logits.
    bev: the BEV encoder output (B, fpn_channels, H, W), the feature L_cons compares.
    fused: the fuser output (B, fused_channels, H, W).
    keep: the keep masks used (None in mode "off"); cell_scores: predictor logits (B, Z, H, W).
    voxels: every non-empty voxel of the batch, in the order `keep.voxels` refers to (before any
    was dropped), so callers relating masks to voxels need not voxelize again.
    """

    preds: list[dict[str, Tensor]] | Tensor
    bev: Tensor
    fused: Tensor
    keep: KeepMasks | None
    cell_scores: Tensor | None
    drop: DropFractions
    voxels: Voxels

    def tensors(self) -> tuple[Tensor, ...]:
        """Every prediction tensor, the BEV feature, then the cell scores if the predictor ran.

        A traced forward (FLOP counting) keeps only ops that feed its outputs; returning the cell
        scores keeps the predictor counted even when its masks keep everything (r = 0).
        """
        preds = (self.preds,) if isinstance(self.preds, Tensor) else tuple(t for g in self.preds for t in g.values())
        scores = () if self.cell_scores is None else (self.cell_scores,)
        return preds + (self.bev,) + scores


@dataclass
class InputSelection:
    """What the model keeps of a batch (`MJPModel.select_inputs`): every non-empty voxel, the
    frustum geometry, the predictor's cell logits (None when it did not run) and the keep masks
    (None in mode "off")."""

    voxels: Voxels
    geometry: LiftGeometry
    cell_scores: Tensor | None
    keep: KeepMasks | None


def check_task(task: object) -> str:
    if task not in TASKS:
        raise InputError(f"task: must be one of {', '.join(TASKS)}, got {task!r}")
    return str(task)


def check_mode(mode: object) -> str:
    if mode not in MODES:
        raise InputError(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
    return str(mode)


class MJPModel(nn.Module):
    """The full model for `preset` and `task` with a predictor over `views` cameras; `design`
    picks the MJP design options (`MJPDesign`; None: the paper's)."""

    def __init__(self, preset: Preset, task: Task = "det", views: int = 1, design: MJPDesign | None = None) -> None:
        super().__init__()
        self.task = check_task(task)
        self.views = check_views(views)
        if design is not None and not isinstance(design, MJPDesign):
            raise InputError(f"design: expected an MJPDesign, got {design!r}")
        self.design = design or MJPDesign()
        cfg = preset.model
        self.preset = preset
        self.cfg = cfg
        input_size = preset.sensors.input_size
        # The camera predictor is always built first, so every later module draws the same
        # initial weights whatever the design: a stage-1 anchor (which never trains the
        # predictor) is then the same whichever MJP variant happened to create it.
        camera = PruningIndexPredictor(
            views, cfg.predictor_blocks, cfg.predictor_widths, cfg.predictor_grid, cfg.point_range, input_size
        )
        self.predictor: nn.Module = camera
        if self.design.uses_lidar:
            with torch.random.fork_rng(devices=[]):
                lidar = LidarBEVPredictor(cfg.predictor_grid, cfg.point_range, self.design.lidar_channels,
                                          extra_channels=cfg.predictor_grid[2] if self.design.uses_camera else 0)
            self.predictor = FusedInputPredictor(camera, lidar) if self.design.uses_camera else lidar
        self.index_multiplier = IndexMultiplier(cfg.point_range, cfg.voxel_size, cfg.predictor_grid)
        self.camera_backbone = DeiT(input_size, cfg.patch_size, cfg.deit_dim, cfg.deit_depth, cfg.deit_heads)
        self.view_transform = LSSTransform(
            cfg.deit_dim,
            cfg.camera_bev_channels,
            cfg.depth_bins,
            cfg.bev_size,
            cfg.point_range,
            self.camera_backbone.token_grid,
            cfg.patch_size,
        )
        self.voxel_encoder = MeanVFE(5)
        self.sparse_encoder = SparseEncoder.from_config(cfg, in_channels=self.voxel_encoder.out_channels)
        self.fuser = ConvFuser((cfg.camera_bev_channels, self.sparse_encoder.out_channels), cfg.fused_channels)
        self.bev_encoder = BEVEncoder(cfg.fused_channels, cfg.second_channels, cfg.second_layers, cfg.fpn_channels)
        head: nn.Module
        if self.task == "det":
            head = CenterPointHead(
                cfg.fpn_channels,
                GridSpec.from_range(cfg.point_range, cfg.bev_size),
                share_channels=cfg.head_channels,
                head_conv=cfg.head_channels,
            )
        else:
            x0, y0, _, x1, y1, _ = cfg.point_range
            head = SegmentationHead(
                cfg.fpn_channels, (x0, y0, x1, y1), cfg.seg_range, cfg.seg_resolution, hidden_channels=cfg.seg_head_channels
            )
        self.head = head
        # A method's own keep rule (the input-pruning references): consulted by the "hard" and
        # "soft" forwards when no `keep` is passed, in place of the predictor. A plain attribute,
        # not a submodule, so it never enters the state dict or the FLOP breakdown.
        self.keep_policy: KeepPolicy | None = None
        # Where the training-time (soft mode) Gumbel exploration noise is added: "cell" perturbs
        # the predictor's cell logits, so a training mask drops whole cells like the inference
        # mask does; "unit" perturbs every voxel and token score on its own, which early in
        # training (small logit spread) makes masks voxel-level random, a different and much
        # milder kind of pruning than the region-wise masks that run at inference.
        self.noise_at: Literal["cell", "unit"] = "cell"
        # Soft top-k path only: standardise each sample's cell logits (zero mean, unit std) before
        # the noise and the sigmoid relaxation. Top-k is invariant to that, so the masks' order is
        # unchanged, but the relaxation keeps a gradient for every cell: raw logits grow to tens
        # in training (seen in the pruning pictures), and sigmoid((s - theta) / T) then passes a
        # gradient only to the few cells at the top-k boundary. Off by default; set from
        # `TrainSpec.soft_scores` (method `mjp_std`).
        self.standardize_soft_scores = False

    # ------------------------------------------------------------------------------ inputs
    def voxelize(self, batch: Batch) -> Voxels:
        """Every non-empty voxel of the batch's clouds, in the order keep masks refer to."""
        cfg = self.cfg
        return voxelize(batch.points, cfg.point_range, cfg.voxel_size, cfg.max_points_per_voxel)

    def _select(
        self, scores: Tensor, ratio: float, mode: str, selection: str, groups: Tensor | None
    ) -> Tensor:
        if mode == "hard":
            return select_keep(scores, ratio, selection, groups)  # type: ignore[arg-type]
        unit_noise = self.training and self.noise_at == "unit"
        return straight_through_keep(scores, ratio, mode=selection, groups=groups, gumbel=unit_noise)  # type: ignore[arg-type]

    def _with_coverage_floor(self, batch: Batch, voxels: Voxels, voxel_scores: Tensor, token_scores: Tensor,
                             ratio: float) -> tuple[Tensor, Tensor]:
        """The unit scores with each sample's floor units (`MJPDesign.coverage_floor` of its 1 - r
        kept units, by a fixed uniform draw) raised above every other unit, so the selection keeps
        them first and gives the rest of the budget to the predictor's ranking. The floor units'
        scores become a constant: they are kept whatever the predictor says, so it gets no
        gradient through them."""
        share = self.design.coverage_floor * (1.0 - ratio)  # > 0: the floor is set and r < 1
        owner = voxels.coords[:, 0]
        n_cam, n_tok = token_scores.shape[1:]
        vox_draw, tok_draw = uniform_unit_draws(batch.points, owner, n_cam, n_tok, COVERAGE_FLOOR_SEED)
        vox_floor = select_keep(vox_draw, 1.0 - share, "topk", owner.cpu()).to(voxel_scores.device)
        tok_floor = select_keep(tok_draw, 1.0 - share, "topk", None).to(token_scores.device)
        return _raised(voxel_scores, vox_floor), _raised(token_scores, tok_floor)

    def _with_gumbel_noise(self, batch: Batch, voxels: Voxels, voxel_scores: Tensor,
                           token_scores: Tensor) -> tuple[Tensor, Tensor]:
        """The unit scores plus standard Gumbel noise, one fixed draw per sample and unit: top-k of
        the sum keeps a sample without replacement with probabilities proportional to
        exp(score) (the Gumbel-top-k trick), so units of one cell no longer stand or fall together."""
        n_cam, n_tok = token_scores.shape[1:]
        vox_u, tok_u = uniform_unit_draws(batch.points, voxels.coords[:, 0], n_cam, n_tok, SAMPLING_NOISE_SEED)
        return (voxel_scores + _gumbel(vox_u).to(voxel_scores), token_scores + _gumbel(tok_u).to(token_scores))

    def cell_scores(self, batch: Batch) -> Tensor:
        """The predictor's (B, Z, H, W) cell logits for `batch` (inputs only, never its targets)."""
        if self.design.predictor_input == "camera":
            return self.predictor(batch.images, batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
        if self.design.predictor_input == "lidar":
            return self.predictor(batch.points)
        return self.predictor(batch.images, batch.intrinsics, batch.img_aug, batch.camera_to_lidar, batch.points)

    # ------------------------------------------------------------------------------ forward
    def select_inputs(
        self,
        batch: Batch,
        ratio: float = 0.0,
        keep: KeepMasks | None = None,
        mode: Mode = "hard",
        selection: Selection = "topk",
    ) -> InputSelection:
        """What `forward` keeps, without running the backbones: the voxelization, the frustum
        geometry, the predictor's cell logits and the keep masks (see `forward` for the arguments).
        Training a predictor on a target of its own (`MJPDesign.supervision` "heatmap") needs
        nothing more, so its stage 2 skips both full forwards."""
        ratio = check_ratio(ratio)
        mode = check_mode(mode)  # type: ignore[assignment]
        if selection not in ("topk", "threshold"):
            raise InputError(f"selection: must be 'topk' or 'threshold', got {selection!r}")
        bsz = batch.images.shape[0]
        voxels = self.voxelize(batch)
        geometry = self.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
        cell_scores: Tensor | None = None
        used: KeepMasks | None = None
        if mode != "off":
            if keep is None and self.keep_policy is not None:
                keep = self.keep_policy(batch, voxels, ratio)
            if keep is None:
                cell_scores = self.cell_scores(batch)
                unit_input = cell_scores
                if mode == "soft" and selection == "topk" and self.standardize_soft_scores:
                    unit_input = standardized(cell_scores)
                if mode == "soft" and self.training and self.noise_at == "cell":
                    unit_input = unit_input + logistic_noise(unit_input)
                temperature = self.design.sampling_temperature
                if temperature > 0:
                    unit_input = standardized(unit_input) / temperature
                if self.design.cells == "occupied":
                    cells = self.index_multiplier.voxel_cells(voxels.coords)
                    unit_input = mask_empty_cells(unit_input, cell_occupancy(cells, bsz, self.cfg.predictor_grid))
                road = batch.lidar_to_ego if self.design.token_cells == "ground" else None
                voxel_scores, token_scores = self.index_multiplier(unit_input, voxels.coords, frustum_points=geometry.points,
                                                                   road_from=road)
                if temperature > 0:
                    voxel_scores, token_scores = self._with_gumbel_noise(batch, voxels, voxel_scores, token_scores)
                if self.design.coverage_floor > 0:
                    voxel_scores, token_scores = self._with_coverage_floor(batch, voxels, voxel_scores, token_scores,
                                                                           ratio)
                used = KeepMasks(
                    voxels=self._select(voxel_scores, ratio, mode, selection, voxels.coords[:, 0]),
                    tokens=self._select(token_scores, ratio, mode, selection, None),
                )
            else:
                used = keep
        return InputSelection(voxels=voxels, geometry=geometry, cell_scores=cell_scores, keep=used)

    @overload
    def forward(self, batch: Batch, ratio: float = ..., keep: KeepMasks | None = ..., mode: Mode = ...,
                selection: Selection = ..., selection_only: Literal[False] = ...) -> MJPOutput: ...

    @overload
    def forward(self, batch: Batch, ratio: float = ..., keep: KeepMasks | None = ..., mode: Mode = ...,
                selection: Selection = ..., *, selection_only: Literal[True]) -> InputSelection: ...

    def forward(
        self,
        batch: Batch,
        ratio: float = 0.0,
        keep: KeepMasks | None = None,
        mode: Mode = "hard",
        selection: Selection = "topk",
        selection_only: bool = False,
    ) -> MJPOutput | InputSelection:
        """Run the model; see the module docstring for the modes.

        `keep` given: those masks are used as they are (no predictor). Otherwise, in modes "hard"
        and "soft", `self.keep_policy` chooses them when set, else the predictor's scores at drop
        `ratio` by `selection`. `selection_only` stops after the keep masks and returns
        `select_inputs`'s result (through `forward`, so a DistributedDataParallel wrapper still
        averages the predictor's gradients).
        """
        chosen = self.select_inputs(batch, ratio, keep, mode, selection)
        if selection_only:
            return chosen
        images = batch.images
        bsz, n_cam = images.shape[:2]
        voxels = all_voxels = chosen.voxels
        geometry, cell_scores, used = chosen.geometry, chosen.cell_scores, chosen.keep
        voxel_keep = None if used is None else used.voxels
        token_keep = None if used is None else used.tokens
        if voxel_keep is not None and voxel_keep.shape != (len(voxels),):
            raise InputError(f"keep.voxels: expected shape ({len(voxels)},), got {tuple(voxel_keep.shape)}")
        n_tokens = self.camera_backbone.num_tokens
        if token_keep is not None and token_keep.shape != (bsz, n_cam, n_tokens):
            raise InputError(f"keep.tokens: expected shape ({bsz}, {n_cam}, {n_tokens}), got {tuple(token_keep.shape)}")
        hard = mode != "soft"  # validated by select_inputs
        # Nothing dropped: run unmasked so the result is bit-identical to the anchor.
        if voxel_keep is not None and hard and bool((voxel_keep > 0.5).all()):
            voxel_keep = None
        if token_keep is not None and hard and bool((token_keep > 0.5).all()):
            token_keep = None

        # LiDAR branch
        n_voxels, n_points = len(voxels), voxels.num_kept_points
        if voxel_keep is not None and hard:
            voxels = voxels.select(voxel_keep > 0.5)
            sparse = self.voxel_encoder(voxels)
        elif voxel_keep is not None:
            sparse = self.voxel_encoder(voxels, keep_weight=voxel_keep.to(voxels.features.dtype))
        else:
            sparse = self.voxel_encoder(voxels)
        lidar_bev = self.sparse_encoder(sparse)

        # Camera branch
        flat_keep = None if token_keep is None else token_keep.reshape(bsz * n_cam, n_tokens)
        tokens, _ = self.camera_backbone(images.flatten(0, 1), flat_keep, hard)
        camera_bev = self.view_transform(tokens, geometry, flat_keep, hard)

        fused = self.fuser(camera_bev, lidar_bev)
        bev = self.bev_encoder(fused)
        preds = self.head(bev)

        drop = DropFractions()
        if used is not None:
            if used.voxels is not None and n_voxels:
                drop.voxels = float(1.0 - (used.voxels > 0.5).double().mean())
                kept_points = voxels.num_kept_points if (voxel_keep is not None and hard) else _points_in(voxels, used.voxels)
                drop.points = float(1.0 - kept_points / max(n_points, 1))
            if used.tokens is not None:
                drop.tokens = float(1.0 - (used.tokens > 0.5).double().mean())
        return MJPOutput(preds=preds, bev=bev, fused=fused, keep=used, cell_scores=cell_scores, drop=drop,
                         voxels=all_voxels)

    # ------------------------------------------------------------------------------ loss / predict
    def loss(self, output: MJPOutput, batch: Batch) -> dict[str, Tensor]:
        """The task loss terms ("loss" is their sum)."""
        if self.task == "det":
            if batch.gt_boxes is None or batch.gt_labels is None:
                raise InputError("batch: detection loss needs gt_boxes and gt_labels")
            return self.head.loss(output.preds, batch.gt_boxes, batch.gt_labels, batch.gt_velocity_valid)  # type: ignore[operator, arg-type]
        if batch.bev_map is None:
            raise InputError("batch: segmentation loss needs bev_map (the samples carry no map raster)")
        return self.head.loss(output.preds, batch.bev_map)  # type: ignore[operator, arg-type]

    @torch.no_grad()
    def predict(self, output: MJPOutput) -> list[tuple[Tensor, Tensor, Tensor]] | Tensor:
        """det: per sample (boxes (K, 9), scores, labels) in the LiDAR frame; seg: probabilities."""
        if self.task == "det":
            return self.head.decode(output.preds)  # type: ignore[operator, arg-type]
        return output.preds.sigmoid()  # type: ignore[union-attr]


def standardized(cell_logits: Tensor) -> Tensor:
    """Each sample's (B, Z, H, W) cell logits at zero mean and unit std (top-k's order unchanged)."""
    flat = cell_logits.flatten(1)
    mean, std = flat.mean(1), flat.std(1).clamp(min=1e-6)
    return (cell_logits - mean.view(-1, 1, 1, 1)) / std.view(-1, 1, 1, 1)


def _gumbel(uniform: Tensor) -> Tensor:
    """Standard Gumbel noise from uniform draws in [0, 1)."""
    u = uniform.clamp(1e-12, 1.0 - 1e-12)
    return -torch.log(-torch.log(u))


def _raised(scores: Tensor, chosen: Tensor) -> Tensor:
    """`scores` with the `chosen` units set one above the largest score (the ranking's top)."""
    if not bool(chosen.any()):
        return scores
    top = scores.detach().max() + 1.0
    return torch.where(chosen, top, scores)


def _points_in(voxels: Voxels, keep: Tensor) -> int:
    """Points represented in voxels whose keep weight is > 0.5 (soft path bookkeeping)."""
    has = voxels.point_to_voxel >= 0
    kept = (keep > 0.5)[voxels.point_to_voxel.clamp(min=0)] & has
    return int(kept.sum())
