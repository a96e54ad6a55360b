"""`MJPDesign`: the design options of the MJP method, one ingredient the field uses per field.

The paper's MJP is one point of this space (`MJPDesign()`, every field at its default):

* `predictor_input`: what the pruning index predictor reads.
  - "camera": the paper's ResNet trunk over 1..6 camera views (`views`), projected onto the cells.
  - "lidar": a LiDAR BEV density map (points per predictor cell, every height slab a channel)
    through three small convolutions, as Ada3D's predictor reads cheap LiDAR BEV features. It is
    all-round where a front camera sees ~70 degrees of the BEV, and costs almost nothing.
  - "camera+lidar": both; the camera predictor's cell logits enter the LiDAR convolutions as
    extra channels, so the LiDAR map decides where the camera evidence is used.
* `supervision`: what trains the predictor in stages 2-3.
  - "cons": the paper's L_cons (MSE between the pruned and the unpruned BEV features).
  - "cons_fg": L_cons weighted per BEV location by 1 + `fg_weight` x a foreground map (det: a
    Gaussian heatmap of the ground-truth boxes; seg: the union of the map layers), so errors on
    objects count more than errors on empty road.
  - "heatmap": Ada3D's direct target: MSE between sigmoid(cell logits) and a CenterPoint Gaussian
    heatmap of the ground-truth boxes with the radius enlarged by `radius_scale` (seg: the map
    foreground), in place of L_cons as the predictor's term (stage 3 keeps the paper's L and adds
    it).
  - "distill": DynamicViT's distillation: L_cons on the BEV features plus `distill_weight` x the
    KL divergence between the pruned and the unpruned model's class outputs (det: the per-cell
    class heatmaps, seg: the map-class logits; both sigmoid, so a binary KL per output). The
    predictor learns to keep what changes the predictions, with no ground truth at all.
* `predictor_grad`: what trains the predictor in stage 3 (end to end).
  - "all": every stage-3 loss (the paper): the task loss, L_cons and the penalty reach the
    predictor through the straight-through keep weights.
  - "target": only its own target (supervision "heatmap"); the task loss, L_cons and the
    penalty train the backbones under its masks, as Ada3D trains its predictor apart from the
    detector. Measured (det seed 0, r = 0.5, small preset): with "all", stage 3 took Ada3D's
    recipe from 97 % of the object voxels kept after stage 2 to 71 %, and its mAP from 31.4 to
    27.1 (`results/lanes/README.md`).
* `schedule`: how the stages after the anchor train.
  - "paper": the paper's stages 2-4 (predictor alone; everything, soft masks; the backbones under
    hard masks), `stage_iters[1:4]` iterations.
  - "ada3d": Ada3D's: stage 2 (the predictor alone, on the frozen anchor), then one finetuning
    loop of the backbones under the predictor's hard masks with the task loss alone, as long as
    stages 2-4 together: the budget, learning-rate schedule and loss of the control's and every
    input reference's finetuning loop (its own data-order and noise seeds), so against them only
    the keep rule differs. Measured first (det seed 0,
    r = 0.5, `benchmarks/pruned_modality.py`): the control's weights under the four-stage
    recipe's masks, never trained with them, scored 46.4 mAP, the recipe's own model 44.6.
    Stage 3 does not run, so `predictor_grad` stays at its default.
* `predictor_scale`: stage 2's budget, the predictor's training on the frozen anchor, as a multiple
  of the preset's stage-2 iterations (a multiple, so that a design means the same at every
  preset's scale). A predictor that reads only the LiDAR density map against the
  heatmap target runs no backbone in stage 2 (`MJPModel.select_inputs`, ~10x a finetuning step's
  speed), so it can train to its plateau for little; the backbones' budget is unchanged (under
  the "ada3d" schedule, the control's). Measured first (det seed 0, r = 0.5,
  `benchmarks/object_coverage.py`): after the preset's 750 stage-2 iterations `mjp_ada3d`'s masks
  left no voxel of 5.0 % of the objects (traffic cones 10.4 %, pedestrians 8.1 %).
* `cells`: which cells the keep selection ranks.
  - "all": every cell (the paper).
  - "occupied": Ada3D's top-k among non-empty cells only: cells holding no LiDAR voxel rank
    below every occupied one (`mask_empty_cells`), so a camera token is kept for the occupied
    cells its frustum crosses, never for empty space; voxels are always in occupied cells.
* `token_cells`: which cells score a camera token (`mjpbench.model.index_multiplier`).
  - "ray": the max over every cell its frustum crosses (the paper's inverse camera-to-BEV
    transform): a token matters if anything along its ray does.
  - "ground": the cell where its centre ray meets the road, as inverse perspective mapping reads
    a camera for the map; meant for segmentation, whose classes lie on the road. There the max
    along the ray kept 52.5 % of the map's tokens at r = 0.5 (content-blind: 50 %), since nearly
    every ray passes over some kept map cell in its 1-60 m of depth. Measured on that finetuned
    seg model (seed 0, `benchmarks/token_cells.py`): at the road 86.6 % kept, mIoU unchanged at
    45.1; no run has trained with it yet.

* `coverage_floor`: the share of the kept units (voxels, camera tokens) drawn uniformly at random
  before the predictor ranks the rest (`mjpbench.model.unit_draw`, one fixed draw per sample); 0
  (the paper) gives the whole 1 - r budget to the top-scoring cells, 1 would be random thinning.
  In between every region keeps at least a share `coverage_floor * (1 - r)` of its units, so a
  head that must see the whole BEV (segmentation's map covers most of it) is never blind in a
  dropped cell. Measured first (seg seed 0, r = 0.5, `benchmarks/coverage_floor.py`, the anchor
  under `mjp_ada3d_long`'s stage-2 predictor, no finetuning): 39.1 / 46.6 / 48.8 mIoU at floors
  0 / 0.5 / 0.8 (map voxels kept 84.4 / 69.8 / 58.2 %); random thinning 49.9, the oracle's cells
  30.7.

* `sampling_temperature`: Gumbel-top-k over the predictor's cell logits in place of plain top-k
  (0, the paper: plain top-k, whole cells). Each sample's cell logits are standardised (zero
  mean, unit std), divided by the temperature, and every voxel and token adds its own Gumbel
  noise (one fixed draw per sample, `mjpbench.model.unit_draw`) before top-k: the kept units are
  a sample without replacement with probabilities proportional to exp(logit / T), so a cell
  keeps a share of its units that grows with its score instead of all or none. T -> 0 is the
  cells' top-k, T -> infinity random thinning; T is in units of the logits' spread. Empty cells
  stay below every occupied one (`cells = "occupied"`): the noise is far smaller than their offset.
  Measured first (as for the floor): 45.5 / 48.2 / 49.6 mIoU at T = 0.5 / 1 / 2, keeping 82.2 /
  77.0 / 67.9 % of the map voxels, where the floor kept 69.8 % for 46.6.

Ground truth may supervise, never feed the inference path: an option that would read boxes or
the map at inference is refused here, at construction.

The other selection options already exist elsewhere and stay there: the paper's 0.5 threshold is
`TrainSpec.selection`, standardised logits `TrainSpec.soft_scores` (method `mjp_std`).

Example:
    >>> MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied").uses_lidar
    True
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from mjpbench.errors import InputError

PREDICTOR_INPUTS: tuple[str, ...] = ("camera", "lidar", "camera+lidar")
SUPERVISIONS: tuple[str, ...] = ("cons", "cons_fg", "heatmap", "distill")
CELL_SCOPES: tuple[str, ...] = ("all", "occupied")
TOKEN_CELLS: tuple[str, ...] = ("ray", "ground")
SCHEDULES: tuple[str, ...] = ("paper", "ada3d")
PREDICTOR_GRADS: tuple[str, ...] = ("all", "target")
# The options that make one design another (the rest are their hyperparameters).
DESIGN_INGREDIENTS: tuple[str, ...] = ("predictor_input", "supervision", "cells", "token_cells", "predictor_grad",
                                       "schedule")
# The keep rule's options beside the ingredients, recorded in an MJP run's row too (`info.design.*`),
# so a row says how its masks were drawn; rows made before they were recorded lack them.
RECORDED_SELECTION: tuple[str, ...] = ("coverage_floor", "sampling_temperature")
# Options added after runs were made, with their defaults (see `MJPDesign.to_dict`).
LATER_OPTIONS: dict[str, Any] = {"distill_weight": 1.0, "predictor_grad": "all", "schedule": "paper", "predictor_scale": 1,
                                 "token_cells": "ray", "coverage_floor": 0.0, "sampling_temperature": 0.0}
# Predictor inputs that only ground truth provides: refused, with the reason, rather than
# listed as unknown (they may supervise the predictor; they cannot feed it).
GROUND_TRUTH_INPUTS: tuple[str, ...] = ("boxes", "gt", "ground_truth", "heatmap", "map", "oracle")


def _choice(name: str, value: object, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise InputError(f"{name}: must be one of {', '.join(valid)}, got {value!r}")
    return str(value)


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise InputError(f"{name}: must be a positive number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class MJPDesign:
    """One MJP design (see the module docstring); the default is the paper's formulation."""

    predictor_input: str = "camera"
    supervision: str = "cons"
    cells: str = "all"
    token_cells: str = "ray"
    predictor_grad: str = "all"
    schedule: str = "paper"
    # Gaussian radius multiplier of the foreground heatmap (Ada3D enlarges CenterPoint's radius).
    radius_scale: float = 2.0
    # cons_fg: per-location weight 1 + fg_weight * foreground.
    fg_weight: float = 10.0
    # Hidden channels of the LiDAR BEV convolutions.
    lidar_channels: int = 16
    # distill: weight of the KL term beside L_cons (DynamicViT's distill_weight is 0.5 on top of
    # its task loss; here the KL is the predictor's only view of the head, so it counts fully).
    distill_weight: float = 1.0
    # Stage 2's iterations, in multiples of the preset's `stage_iters[1]`.
    predictor_scale: int = 1
    # Share of the kept units drawn uniformly before the predictor's ranking, in [0, 1).
    coverage_floor: float = 0.0
    # Gumbel-top-k temperature over the standardised cell logits (0: plain top-k).
    sampling_temperature: float = 0.0

    def __post_init__(self) -> None:
        if self.predictor_input in GROUND_TRUTH_INPUTS:
            raise InputError(
                f"predictor_input: {self.predictor_input!r} would need ground truth at inference; boxes and the map "
                f"may only supervise (supervision cons_fg or heatmap); choose from {', '.join(PREDICTOR_INPUTS)}"
            )
        _choice("predictor_input", self.predictor_input, PREDICTOR_INPUTS)
        _choice("supervision", self.supervision, SUPERVISIONS)
        _choice("cells", self.cells, CELL_SCOPES)
        _choice("token_cells", self.token_cells, TOKEN_CELLS)
        _choice("predictor_grad", self.predictor_grad, PREDICTOR_GRADS)
        _choice("schedule", self.schedule, SCHEDULES)
        if self.schedule == "ada3d" and self.predictor_grad != "all":
            raise InputError("predictor_grad: schedule 'ada3d' has no stage 3, where it would apply; leave it at 'all'")
        if self.predictor_grad == "target" and self.supervision != "heatmap":
            raise InputError(f"predictor_grad: 'target' needs supervision 'heatmap' (a target of the predictor's own); "
                             f"{self.supervision!r} reaches it only through the backbones")
        _positive("radius_scale", self.radius_scale)
        _positive("fg_weight", self.fg_weight)
        _positive("distill_weight", self.distill_weight)
        if isinstance(self.lidar_channels, bool) or not isinstance(self.lidar_channels, int) or self.lidar_channels < 1:
            raise InputError(f"lidar_channels: must be a positive integer, got {self.lidar_channels!r}")
        if isinstance(self.predictor_scale, bool) or not isinstance(self.predictor_scale, int) or self.predictor_scale < 1:
            raise InputError(f"predictor_scale: must be a whole number >= 1 (stage 2 in multiples of the preset's "
                             f"budget), got {self.predictor_scale!r}")

        floor = self.coverage_floor
        if isinstance(floor, bool) or not isinstance(floor, (int, float)) or not 0.0 <= floor < 1.0:
            raise InputError(f"coverage_floor: must be a share of the kept units in [0, 1) (1 would be random "
                             f"thinning, method 'random'), got {floor!r}")
        temperature = self.sampling_temperature
        if (isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not math.isfinite(temperature)
                or temperature < 0):
            raise InputError(f"sampling_temperature: must be a number >= 0 (0: plain top-k), got {temperature!r}")

    @property
    def is_paper(self) -> bool:
        """True for the paper's formulation (every field at its default)."""
        return self == MJPDesign()

    @property
    def uses_camera(self) -> bool:
        return self.predictor_input in ("camera", "camera+lidar")

    @property
    def uses_lidar(self) -> bool:
        return self.predictor_input in ("lidar", "camera+lidar")

    @property
    def needs_foreground(self) -> bool:
        """Whether training needs the foreground map (ground truth, supervision only)."""
        return self.supervision in ("cons_fg", "heatmap")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        # Options added after runs were made are stored only when set, so those runs keep their keys.
        for name, default in LATER_OPTIONS.items():
            if d[name] == default:
                d.pop(name)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any] | None) -> MJPDesign:
        """The design a run's spec dict stores (None or absent: the paper's)."""
        if d is None:
            return MJPDesign()
        if not isinstance(d, dict):
            raise InputError(f"design: expected a table of options, got {d!r}")
        known = {f.name for f in fields(MJPDesign)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"design: unknown option {unknown[0]!r} (choose from {', '.join(sorted(known))})")
        return MJPDesign(**d)


# The registered MJP methods' designs by method name (`mjpbench.methods.registry` registers a method for
# each; the report's design table knows the MJP methods by these names without importing the models,
# and reads each run's design from its row). One ingredient of
# content-aware input pruning each (Ada3D, Focal Sparse Conv, DynamicViT; DESIGN.md §7), then Ada3D's
# recipe, which combines them. `mjp_std` is the paper's design with standardised logits in the
# relaxation (`TrainSpec.soft_scores`), not a design option.
NAMED_DESIGNS: dict[str, MJPDesign] = {
    "mjp": MJPDesign(),
    "mjp_std": MJPDesign(),
    "mjp_lidar": MJPDesign(predictor_input="lidar"),
    "mjp_fusedin": MJPDesign(predictor_input="camera+lidar"),
    "mjp_consfg": MJPDesign(supervision="cons_fg"),
    "mjp_camheat": MJPDesign(supervision="heatmap", predictor_grad="target"),
    "mjp_distill": MJPDesign(supervision="distill"),
    "mjp_occupied": MJPDesign(cells="occupied"),
    "mjp_heatmap": MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied", predictor_grad="target"),
    "mjp_ada3d": MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied", schedule="ada3d"),
    # mjp_ada3d with its predictor trained to its plateau: on `small` the heatmap loss stops falling
    # after ~2000 stage-2 iterations (750 the preset's), and the masks at 3000 leave no voxel of
    # 0.6 % of the objects against 5.0 % at 750 (`benchmarks/object_coverage.py`, det seed 0).
    "mjp_ada3d_long": MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied", schedule="ada3d",
                                predictor_scale=4),
    # mjp_ada3d_long with half of its kept units drawn uniformly (a coverage floor): for segmentation,
    # where dropping whole cells blinds the map head (module docstring, `coverage_floor`).
    "mjp_ada3d_floor": MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied", schedule="ada3d",
                                 predictor_scale=4, coverage_floor=0.5),
    # mjp_ada3d_long with Gumbel-top-k at temperature 1 (the standardised logits' own unit, chosen
    # before any run): a cell keeps a share of its voxels and tokens that grows with its logit.
    "mjp_ada3d_sample": MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied", schedule="ada3d",
                                  predictor_scale=4, sampling_temperature=1.0),
}

# The best MJP design, the one the README names (issue 14): the ratio sweep and the views ablation
# show it beside the paper's MJP. Chosen by the rule written down before its deciding rows
# (results/lanes/README.md, "Which design is the best"; `report.design_targets.rule_outcome` reads it
# off the store, and a test keeps this name equal to its outcome): over det seeds 0-2 at r = 0.5
# `mjp_ada3d_sample` is +0.9 [+0.2, +1.6] mAP over `mjp_ada3d_long`, the incumbent, and meets every
# det target of issue 14; on seg seed 0 it also scores 51.9 mIoU at r = 0.5 against 45.1.
BEST_DESIGN = "mjp_ada3d_sample"
