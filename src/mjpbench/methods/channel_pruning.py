"""Torch-Pruning (DepGraph) on the dense parts of `MJPModel`: the shared machinery of the
`weight`, `filter` and `structural` baselines.

Coverage (what is pruned, and why not the rest):

* the dense tail `fuser -> bev_encoder -> head`, traced as one graph from the two BEV maps: the
  hidden channels of the ConvFuser, SECOND, SECONDFPN and head convs. The fuser's *input*
  channels stay (they are the branches' outputs) and so do the head's prediction convs (the
  last conv of each branch / the classifier: their channels are the task's outputs).
* the DeiT camera backbone (structural and filter), traced alone from the images: MLP hidden
  units, and for structural whole attention heads (`num_heads`/`head_dim` updated after the
  step; DeiT reshapes with -1). The embedding width stays: it is the token width LSS lifts.
* not pruned: the LiDAR branch (`voxel_encoder`, `sparse_encoder`) and `view_transform`. Their
  gather/scatter ops (sparse conv, splat) are what DepGraph treats as element-wise, so tracing
  them would couple unrelated channels; they are left out of every traced graph rather than
  wrapped, which is the same as making them opaque and ignored. The predictor does not run in
  the model methods (mode "off").

`prunable_fraction` reports the share of the anchor's MACs in the pruned parts, so a reader
sees how far a channel ratio can move the total.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
import torch_pruning as tp
from torch import Tensor, nn

from mjpbench.errors import InputError
from mjpbench.model.camera.deit import Attention, DeiT
from mjpbench.model.mjp_model import MJPModel

if TYPE_CHECKING:
    from mjpbench.methods.registry import PrunedModel, RunContext

PART_NAMES = ("fuser", "bev_encoder", "head", "camera_backbone")
METHODS = ("weight", "filter", "structural")


class DenseTail(nn.Module):
    """fuser -> bev_encoder -> head as one module (holding the model's own submodules)."""

    def __init__(self, model: MJPModel) -> None:
        super().__init__()
        self.fuser = model.fuser
        self.bev_encoder = model.bev_encoder
        self.head = model.head

    def forward(self, camera_bev: Tensor, lidar_bev: Tensor) -> tuple[Tensor, ...]:
        bev = self.bev_encoder(self.fuser(camera_bev, lidar_bev))
        preds = self.head(bev)
        flat = (preds,) if isinstance(preds, Tensor) else tuple(t for g in preds for t in g.values())
        return flat + (bev,)


def prediction_convs(head: nn.Module) -> list[nn.Module]:
    """The convs whose output channels are predictions: the last layer of each Sequential."""
    out: list[nn.Module] = []
    for module in head.modules():
        if isinstance(module, nn.Sequential) and len(module) and isinstance(module[-1], nn.Conv2d):
            if not isinstance(module[-1], nn.BatchNorm2d):
                out.append(module[-1])
    return out


def _tail_inputs(model: MJPModel) -> tuple[Tensor, Tensor]:
    """Random BEV maps of the branch shapes: only the graph matters for tracing."""
    cfg = model.cfg
    w, h = cfg.bev_size
    dev = next(model.parameters()).device
    gen = torch.Generator().manual_seed(0)
    cam = torch.randn(1, cfg.camera_bev_channels, h, w, generator=gen).to(dev)
    lidar = torch.randn(1, model.sparse_encoder.out_channels, h, w, generator=gen).to(dev)
    return cam, lidar


def _image_input(model: MJPModel) -> Tensor:
    w, h = model.camera_backbone.image_size
    gen = torch.Generator().manual_seed(0)
    return torch.randn(1, 3, h, w, generator=gen).to(next(model.parameters()).device)


def _importance(method: str) -> Any:
    if method == "weight":
        # Liu 2017: the BN scale alone, unnormalized, so one global threshold compares every layer
        # (the default BNScaleImportance normalizes per group, which makes "global" uniform).
        return tp.importance.MagnitudeImportance(p=1, normalizer=None, target_types=[nn.modules.batchnorm._BatchNorm])
    if method == "filter":
        # Li 2017: the L1 norm of each filter of the layer that owns the group.
        return tp.importance.MagnitudeImportance(p=1, normalizer=None, group_reduction="first")
    return tp.importance.GroupMagnitudeImportance(p=2)


def _tail_pruner(model: MJPModel, method: str, knob: float) -> tp.pruner.MetaPruner:
    tail = DenseTail(model)
    common: dict[str, Any] = dict(
        importance=_importance(method),
        pruning_ratio=knob,
        ignored_layers=prediction_convs(model.head),
        max_pruning_ratio=0.9,  # no layer is emptied
        forward_fn=lambda module, inputs: module(*inputs),
    )
    if method == "weight":
        return tp.pruner.BNScalePruner(tail, _tail_inputs(model), global_pruning=True, reg=1e-4, **common)
    if method == "structural":
        return tp.pruner.GroupNormPruner(tail, _tail_inputs(model), reg=1e-4, **common)
    return tp.pruner.MetaPruner(tail, _tail_inputs(model), **common)


def _camera_pruner(model: MJPModel, method: str, knob: float) -> tp.pruner.MetaPruner:
    deit: DeiT = model.camera_backbone
    attention = [m for m in deit.modules() if isinstance(m, Attention)]
    # The residual stream's width is the token width LSS consumes: ignoring its writers keeps it.
    ignored: list[nn.Module] = [deit.patch_embed.proj, deit.norm]
    ignored += [b.mlp.fc2 for b in deit.blocks] + [b.attn.proj for b in deit.blocks]
    heads: dict[str, Any] = {}
    if method == "structural":
        # At least one head per layer survives (Torch-Pruning would otherwise remove them all).
        fewest = min(a.num_heads for a in attention)
        heads = dict(num_heads={a.qkv: a.num_heads for a in attention}, prune_num_heads=True,
                     prune_head_dims=False, head_pruning_ratio=min(knob, (fewest - 1) / fewest))
    else:
        ignored += [a.qkv for a in attention]  # filter pruning: MLP hidden units only
    common: dict[str, Any] = dict(
        importance=_importance(method), pruning_ratio=knob, ignored_layers=ignored,
        output_transform=lambda out: out[0], unwrapped_parameters=[(deit.cls_token, 2), (deit.pos_embed, 2)], **heads,
    )
    if method == "structural":
        return tp.pruner.GroupNormPruner(deit, _image_input(model), reg=1e-4, **common)
    return tp.pruner.MetaPruner(deit, _image_input(model), **common)


def _pruned_dim(layer: nn.Module, handler: Any) -> int | None:
    """Which weight dimension a Torch-Pruning handler removes from `layer` (None: no weight)."""
    transposed = isinstance(layer, nn.ConvTranspose2d)  # weight is (in, out, kh, kw)
    if handler in (tp.prune_conv_out_channels, tp.prune_linear_out_channels):
        return 1 if transposed else 0
    if handler in (tp.prune_conv_in_channels, tp.prune_linear_in_channels):
        return 0 if transposed else 1
    if handler in (tp.prune_batchnorm_out_channels, tp.prune_layernorm_out_channels):
        return 0
    return None


@torch.no_grad()
def group_lasso_gradient(pruner: tp.pruner.MetaPruner, alpha: float = 2.0**4) -> None:
    """Add DepGraph's group-sparsity gradient: reg · α^((max − imp)/(max − imp_min)) · w on every
    weight slice of every group, imp being the group's L2 norm per channel (GroupNormPruner's rule).

    Written here because `GroupNormPruner.regularize` (torch_pruning 1.6.1) indexes a
    ConvTranspose2d's input channels on the wrong weight dimension (SECONDFPN's upsampling).
    """
    for group in pruner._groups:
        imp = pruner.estimate_importance(group)
        if imp is None or bool(torch.isnan(imp).any()):
            continue
        imp = imp.sqrt()
        spread = (imp.max() - imp.min()).clamp_min(1e-12)
        gamma = alpha ** ((imp.max() - imp) / spread)
        for item in group:
            dep, idxs = item.dep, item.idxs
            layer = dep.target.module
            dim = _pruned_dim(layer, dep.handler)
            weight = getattr(layer, "weight", None)
            if dim is None or weight is None or weight.grad is None or dim >= weight.dim():
                continue
            index = torch.as_tensor(idxs, dtype=torch.long, device=weight.device)
            scale = gamma.index_select(0, torch.as_tensor(item.root_idxs, dtype=torch.long, device=gamma.device))
            shape = [1] * weight.dim()
            shape[dim] = -1
            slab = weight.index_select(dim, index) * scale.view(shape).to(weight.dtype)
            weight.grad.index_add_(dim, index, pruner.reg * slab)


@dataclass
class ChannelPruning:
    """The pruners of one method at one channel ratio, ready for sparsity training and `step`."""

    model: MJPModel
    method: str
    knob: float
    pruners: list[tp.pruner.MetaPruner]

    def regularize(self, _model: nn.Module | None = None) -> None:
        """Sparsity gradients on each pruned part only: slimming's L1 on γ (Torch-Pruning's own
        `BNScalePruner.regularize`), or for structural our `group_lasso_gradient`."""
        for pruner in self.pruners:
            if isinstance(pruner, tp.pruner.GroupNormPruner):
                group_lasso_gradient(pruner)
            else:
                pruner.regularize(pruner.model)

    def step(self) -> None:
        """Remove the channels, then make every attention layer's head count match its weights."""
        for pruner in self.pruners:
            pruner.step()
        for pruner in self.pruners:
            for module in pruner.model.modules():
                if isinstance(module, Attention):
                    module.num_heads = int(pruner.num_heads.get(module.qkv, module.num_heads))
                    module.head_dim = module.qkv.out_features // (3 * module.num_heads)
                    # Whole heads go, head_dim stays: the softmax scale is unchanged.
                    module.scale = module.head_dim**-0.5


def plan(model: MJPModel, method: str, knob: float) -> ChannelPruning:
    """Pruners for `method` ("weight", "filter", "structural") at channel ratio `knob` in [0, 1)."""
    if method not in METHODS:
        raise InputError(f"method: channel pruning is one of {', '.join(METHODS)}, got {method!r}")
    if not (0.0 <= knob < 1.0):
        raise InputError(f"knob: channel ratio must be in [0, 1), got {knob!r}")
    was = model.training
    model.eval()
    pruners = [_tail_pruner(model, method, knob)]
    if method in ("filter", "structural"):
        pruners.append(_camera_pruner(model, method, knob))
    model.train(was)
    return ChannelPruning(model, method, knob, pruners)


def prune_now(model: MJPModel, method: str, knob: float) -> MJPModel:
    """One-shot: plan and step (no sparsity training). Knob search and tests use it."""
    plan(model, method, knob).step()
    return model


def prunable_fraction(by_module: dict[str, float]) -> float:
    """Share of the MACs (a FlopReport's `by_module`) in the parts channel pruning can touch."""
    total = sum(by_module.values())
    part = sum(v for k, v in by_module.items() if k.split(".")[0] in PART_NAMES)
    return part / total if total else 0.0



class ChannelPruner:
    """Shared `build` of the Torch-Pruning baselines: anchor -> (sparsity training) -> step -> finetune.

    The finetuning budget is MJP's stages 2–4 (`finetune_budget`); a method with a sparsity phase
    (`sparsity_fraction` > 0) spends that share of it on sparsity training with Torch-Pruning's
    `regularize` before the step, the rest on finetuning the pruned model. Knob: the channel
    ratio (`RunContext.knob`, default the run's ratio); knob 0 is the anchor itself.
    """

    name = ""
    summary = ""
    kind = "model"
    method = ""
    sparsity_fraction = 0.0
    knob_range = (0.0, 0.9)

    def apply_knob(self, model: MJPModel, knob: float, ctx: "RunContext | None" = None) -> "PrunedModel":
        """`model` pruned one-shot at `knob`, not finetuned (knob search measures this)."""
        from mjpbench.methods.registry import PrunedModel

        if knob > 0:
            prune_now(model, self.method, knob)
        return PrunedModel(model.eval(), 0.0, "off", knob=knob)

    def build(self, ctx: "RunContext") -> "PrunedModel":
        from mjpbench.methods.finetune import finetune, finetune_budget, trained_anchor
        from mjpbench.methods.registry import PrunedModel

        knob = ctx.ratio if ctx.knob is None else float(ctx.knob)
        model = trained_anchor(ctx)
        if knob == 0.0:
            return PrunedModel(model.eval(), 0.0, "off", knob=0.0, info={"finetune_iters": 0})
        budget = finetune_budget(ctx.preset)
        sparse_iters = int(round(budget * self.sparsity_fraction))
        pruning = plan(model, self.method, knob)
        sparsity = finetune(model, ctx, sparse_iters, after_backward=pruning.regularize, stage_label=2, seed_offset=1)
        pruning.step()
        tuned = finetune(model, ctx, budget - sparse_iters, stage_label=4, seed_offset=2)
        return PrunedModel(model.eval(), 0.0, "off", knob=knob,
                           info={"finetune_iters": budget - sparse_iters, "sparsity_iters": sparse_iters,
                                 "channel_ratio": knob, "finetune_seconds": sparsity.seconds + tuned.seconds})
