"""`Pruner`: what every pruning method provides, and the registry that names them."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch

from mjpbench.data.sample import Sample
from mjpbench.errors import InputError
from mjpbench.model.design import DESIGN_INGREDIENTS, NAMED_DESIGNS, RECORDED_SELECTION, MJPDesign
from mjpbench.model.mjp_model import MJPModel
from mjpbench.presets import Preset
from mjpbench.train.distributed import DistInfo


@dataclass
class RunContext:
    """Everything a method needs to produce its pruned model for one run."""

    preset: Preset
    task: str
    ratio: float
    views: int
    seed: int
    selection: str
    run_dir: Path
    anchors: Path
    train_data: Sequence[Sample]
    val_data: Sequence[Sample]
    device: torch.device = torch.device("cpu")
    dist: DistInfo = field(default_factory=DistInfo)
    on_event: Callable[[Any], None] | None = None
    # The method's own setting (channel ratio, token keep ratio, ...); None: the method's default
    # for `ratio` (a matched-GFLOPs comparison sets it from `knob_search`).
    knob: float | None = None
    # The run's id in its sweep (its folder's name under work/runs): set, a finetuning loop checkpoints
    # there and resumes (`finetune`); None (a run built outside a sweep), it trains in one go.
    run_id: str | None = None


@dataclass
class PrunedModel:
    """A trained model and the forward that evaluates it (passed to `MJPModel.forward`).

    Input methods other than MJP install their keep rule as `model.keep_policy` and use mode
    "hard"; model methods return the pruned network with mode "off" (nothing dropped from the
    input). `info` holds method figures that go into the run's row as `info.<key>` columns.
    """

    model: MJPModel
    ratio: float
    mode: str  # "off" (nothing pruned) or "hard" (inference path)
    selection: str = "topk"
    knob: float | None = None  # the method's own setting, when it differs from the ratio
    info: dict[str, Any] = field(default_factory=dict)


class Pruner(Protocol):
    name: str
    summary: str
    kind: str  # "input" or "model"

    def build(self, ctx: RunContext) -> PrunedModel: ...


class KnobPruner(Pruner, Protocol):
    """A baseline whose knob can be searched: `apply_knob` prunes a copy of the anchor at a knob
    without finetuning (cheap), which is what `knob_search` measures."""

    knob_range: tuple[float, float]

    def apply_knob(self, model: MJPModel, knob: float, ctx: RunContext) -> PrunedModel: ...


def anchor_curve(curve: list[dict[str, Any]]) -> list[dict[str, float]]:
    """The stage-1 learning curve as a row stores it: step and headline metrics per point."""
    return [{"step": int(c["step"]), **{k: float(c["metrics"][k]) for k in ("mAP", "NDS", "mIoU") if k in c["metrics"]}}
            for c in curve]


class MJPPruner:
    """The paper's method: learned joint input pruning, four-stage training (`train_mjp`)."""

    name = "mjp"
    summary = "learned multi-modal joint input pruning (the paper): predictor + index multiplier, 4 stages"
    kind = "input"
    soft_scores = "raw"
    design = MJPDesign()  # the paper's; `MJPVariant` registers the others
    ablation = False  # True: a design ablation, left out of compare-methods' default set

    def build(self, ctx: RunContext) -> PrunedModel:
        from mjpbench.train.trainer import TrainSpec, stage_iterations, train_mjp

        # The drop ratio is the knob: a matched-GFLOPs comparison may train at another one than the
        # comparison ratio its row is keyed by (`sweep.matched`), as the input references do.
        ratio = ctx.ratio if ctx.knob is None else float(ctx.knob)
        spec = TrainSpec(ctx.preset, ctx.task, ratio, ctx.views, ctx.seed, ctx.selection,
                         soft_scores=self.soft_scores, design=self.design)
        # r = 0 (top-k) prunes nothing: the run is the shared stage-1 anchor itself.
        anchor_only = ratio == 0.0 and ctx.selection == "topk"
        result = train_mjp(spec, ctx.run_dir, ctx.anchors, ctx.train_data, ctx.val_data, on_event=ctx.on_event,
                           dist=ctx.dist, device=ctx.device, stop_after=1 if anchor_only else 4)
        assert result.model is not None
        model = result.model.eval()
        mode = "off" if anchor_only else "hard"
        s2, s3, s4 = (0, 0, 0) if anchor_only else (stage_iterations(spec, k) for k in (2, 3, 4))
        # Stage 2 trains the predictor alone, stage 3 everything, stage 4 all but the predictor.
        info = {"anchor": str(result.anchor), "finetune_iters": s2 + s3 + s4, "backbone_iters": s3 + s4,
                "predictor_iters": s2 + s3, "learning_curve": anchor_curve(result.learning_curve),
                # the design as trained, in the row (`info.design.*`): the report never infers it from the name
                **{f"design.{k}": getattr(self.design, k) for k in DESIGN_INGREDIENTS + RECORDED_SELECTION}}
        # Training time, over every process that trained a part (runs resumed across sessions):
        # unknown, and left out, where a checkpoint predates the record.
        seconds = {"finetune_seconds": 0.0 if anchor_only else result.finetune_seconds,
                   "anchor_seconds": result.stage_seconds.get(1)}
        info.update({k: v for k, v in seconds.items() if v is not None})
        return PrunedModel(model, ratio, mode, ctx.selection, knob=ctx.knob, info=info)


class MJPStandardizedPruner(MJPPruner):
    """MJP trained with standardised cell logits on the soft top-k path (the relaxation keeps a
    gradient for every cell instead of saturating); inference is MJP's, unchanged."""

    name = "mjp_std"
    summary = "MJP trained with per-sample standardised cell logits in the soft top-k relaxation"
    soft_scores = "standardized"


class MJPVariant(MJPPruner):
    """MJP with other design options (`MJPDesign`): the same four stages, anchor and inference
    path, another predictor input, predictor supervision or cell scope."""

    ablation = True

    def __init__(self, name: str, summary: str, design: MJPDesign) -> None:
        self.name, self.summary, self.design = name, summary, design


# The design variants (their designs: `NAMED_DESIGNS`); `sweeps/mjp_design.toml` runs them side by side.
MJP_VARIANTS: tuple[MJPVariant, ...] = tuple(
    MJPVariant(name, summary, NAMED_DESIGNS[name]) for name, summary in (
        ("mjp_lidar", "MJP whose predictor reads a LiDAR BEV density map (3 small convs) instead of the camera"),
        ("mjp_fusedin", "MJP whose predictor reads the camera and the LiDAR BEV density map"),
        ("mjp_consfg", "MJP with L_cons weighted by a ground-truth foreground map (training only)"),
        ("mjp_camheat", "MJP (camera predictor) trained to a foreground heatmap (det: boxes, seg: map; training only)"),
        ("mjp_distill", "MJP whose predictor also keeps the head's outputs: L_cons + KL on the class logits (DynamicViT)"),
        ("mjp_occupied", "MJP whose top-k ranks occupied (non-empty LiDAR) cells only"),
        ("mjp_heatmap", "Ada3D's recipe in MJP: LiDAR BEV predictor, Gaussian heatmap target, top-k among occupied cells"),
        ("mjp_ada3d", "Ada3D's recipe and schedule: mjp_heatmap's predictor trained alone, then the backbones "
                      "finetuned under its hard masks on the control's budget and schedule"),
        ("mjp_ada3d_long", "mjp_ada3d with its predictor trained 4x the preset's stage-2 iterations (to its plateau); "
                           "the backbones' budget unchanged"),
        ("mjp_ada3d_floor", "mjp_ada3d_long with a coverage floor: half of the kept voxels and tokens drawn "
                            "uniformly, the other half by the predictor (for segmentation)"),
        ("mjp_ada3d_sample", "mjp_ada3d_long keeping a Gumbel-top-k sample at temperature 1: each cell keeps a share "
                             "of its units that grows with its score (for segmentation)"),
    )
)


def mjp_variant(name: str) -> MJPPruner:
    """The MJP method (the paper's, `mjp_std` or a design variant) registered as `name`."""
    method = METHODS.get(name)
    if not isinstance(method, MJPPruner):
        names = [n for n, m in METHODS.items() if isinstance(m, MJPPruner)]
        raise InputError(f"method: unknown MJP method {name!r} (choose from {', '.join(names)})")
    return method


# The baselines import this module's types, so they are imported after them.
from mjpbench.methods.depgraph import DepGraphPruner  # noqa: E402
from mjpbench.methods.filter_l1 import FilterL1Pruner  # noqa: E402
from mjpbench.methods.finetune import FinetunedAnchor  # noqa: E402
from mjpbench.methods.input_refs import (  # noqa: E402
    FeatureMagnitudePruner, GeometricPruner, LidarDensityPruner, OraclePruner, RandomCellsPruner, RandomPruner,
)
from mjpbench.methods.magnitude import MagnitudePruner  # noqa: E402
from mjpbench.methods.slimming import SlimmingPruner  # noqa: E402
from mjpbench.methods.spvit import SPViTPruner  # noqa: E402

METHODS: dict[str, Pruner] = {
    p.name: p
    for p in (MJPPruner(), MJPStandardizedPruner(), SlimmingPruner(), FilterL1Pruner(), DepGraphPruner(), SPViTPruner(),
              MagnitudePruner(), RandomPruner(), RandomCellsPruner(), GeometricPruner(), LidarDensityPruner(),
              FeatureMagnitudePruner(), OraclePruner(), FinetunedAnchor())
}
METHODS.update({v.name: v for v in MJP_VARIANTS})


def get_method(name: str) -> Pruner:
    try:
        return METHODS[name]
    except KeyError:
        raise InputError(f"method: unknown method {name!r} (choose from {', '.join(METHODS)})") from None
