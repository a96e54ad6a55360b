"""Unstructured magnitude pruning (extra baseline), with honest compute accounting.

One global threshold on |w| over the weights of every dense Conv2d / ConvTranspose2d / Linear
of the perception model (not the predictor, which does not run; not the head's prediction convs,
whose outputs are the task's; not the LiDAR sparse convs, a custom layer), zeroing the smallest
`knob` fraction; the zeros are kept through finetuning by zeroing their gradients (AdamW's
decoupled decay leaves a zero weight at zero and Adam's moments stay zero).

Zeros in dense kernels save no compute on any stock kernel, so the run's `gflops` stays the dense
count. `nonzero_macs` gives the *theoretical* count a perfect sparse kernel would need: every
pruned layer's MACs times the fraction of its weights that are non-zero. The row carries both
(`gflops` dense, `gflops_nonzero_theoretical`), and reports must mark the second as theoretical.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mjpbench.errors import InputError
from mjpbench.methods.channel_pruning import prediction_convs
from mjpbench.methods.registry import PrunedModel, RunContext
from mjpbench.model.batch import Batch
from mjpbench.model.mjp_model import MJPModel

LAYER_TYPES = (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)


def prunable_layers(model: MJPModel) -> dict[str, nn.Module]:
    """Name -> layer for every layer magnitude pruning may zero (module docstring)."""
    skip = {id(m) for m in prediction_convs(model.head)}
    out: dict[str, nn.Module] = {}
    for name, module in model.named_modules():
        if name.startswith(("predictor", "index_multiplier")) or id(module) in skip:
            continue
        if isinstance(module, LAYER_TYPES):
            out[name] = module
    return out


def magnitude_masks(model: MJPModel, fraction: float) -> dict[str, Tensor]:
    """Keep masks (True = keep) removing the `fraction` of smallest |w| over all prunable layers.

    Ties at the threshold are broken by order so exactly round(fraction · N) weights go.
    """
    if not (0.0 <= fraction < 1.0):
        raise InputError(f"knob: weight sparsity must be in [0, 1), got {fraction!r}")
    layers = prunable_layers(model)
    flat = torch.cat([m.weight.detach().abs().reshape(-1) for m in layers.values()])
    n_drop = int(round(fraction * flat.numel()))
    keep = torch.ones(flat.numel(), dtype=torch.bool, device=flat.device)
    if n_drop:
        keep[torch.sort(flat, stable=True).indices[:n_drop]] = False
    masks: dict[str, Tensor] = {}
    start = 0
    for name, m in layers.items():
        n = m.weight.numel()
        masks[name] = keep[start : start + n].reshape(m.weight.shape)
        start += n
    return masks


def apply_masks(model: MJPModel, masks: dict[str, Tensor]) -> None:
    layers = dict(model.named_modules())
    with torch.no_grad():
        for name, mask in masks.items():
            layers[name].weight.mul_(mask.to(layers[name].weight.dtype))


def _layer_macs(module: nn.Module, inputs: tuple[Tensor, ...], output: Tensor) -> int:
    if isinstance(module, nn.Linear):
        return int(output.numel() * module.in_features)
    if isinstance(module, nn.ConvTranspose2d):
        kh, kw = module.kernel_size
        return int(inputs[0].numel() * module.out_channels * kh * kw // module.groups)
    assert isinstance(module, nn.Conv2d)
    kh, kw = module.kernel_size
    return int(output.numel() * (module.in_channels // module.groups) * kh * kw)


@torch.no_grad()
def layer_macs(model: MJPModel, batches: Sequence[Batch]) -> dict[str, float]:
    """Mean MACs of each prunable layer over `batches` in the anchor forward (mode "off")."""
    totals: dict[str, float] = {}
    hooks = []
    for name, module in prunable_layers(model).items():
        def hook(mod: nn.Module, inp: tuple[Tensor, ...], out: Tensor, name: str = name) -> None:
            totals[name] = totals.get(name, 0.0) + _layer_macs(mod, inp, out)
        hooks.append(module.register_forward_hook(hook))
    was = model.training
    model.eval()
    try:
        for batch in batches:
            model(batch, mode="off")
    finally:
        for h in hooks:
            h.remove()
        model.train(was)
    return {k: v / max(len(batches), 1) for k, v in totals.items()}


def zero_macs(model: MJPModel, macs: dict[str, float]) -> float:
    """MACs a sparse kernel would skip: Σ layer MACs × the layer's zero-weight fraction."""
    layers = prunable_layers(model)
    return float(sum(macs[n] * float((layers[n].weight == 0).double().mean()) for n in macs))


class MagnitudePruner:
    """Registry entry (module docstring). Knob: the global fraction of weights zeroed."""

    name = "magnitude"
    summary = "extra: unstructured global magnitude pruning; dense MACs and theoretical non-zero MACs"
    kind = "model"
    knob_range = (0.0, 0.99)

    def apply_knob(self, model: MJPModel, knob: float, ctx: "RunContext | None" = None) -> PrunedModel:
        if knob > 0:
            apply_masks(model, magnitude_masks(model, knob))
        return PrunedModel(model.eval(), 0.0, "off", knob=knob)

    def build(self, ctx: RunContext) -> PrunedModel:
        from mjpbench.methods.finetune import finetune, finetune_budget, first_batch, trained_anchor

        knob = ctx.ratio if ctx.knob is None else float(ctx.knob)
        model = trained_anchor(ctx)
        if knob == 0.0:
            return PrunedModel(model.eval(), 0.0, "off", knob=0.0, info={"finetune_iters": 0, "theoretical_zero_gmacs": 0.0})
        masks = magnitude_masks(model, knob)
        apply_masks(model, masks)
        layers = dict(model.named_modules())

        def keep_zeros(_m: nn.Module) -> None:
            for name, mask in masks.items():
                grad = layers[name].weight.grad
                if grad is not None:
                    grad.mul_(mask.to(grad.dtype))

        iters = finetune_budget(ctx.preset)
        log = finetune(model, ctx, iters, after_backward=keep_zeros)
        apply_masks(model, masks)  # exact zeros whatever rounding the optimizer did
        saved = zero_macs(model, layer_macs(model, [first_batch(ctx)]))
        return PrunedModel(model.eval(), 0.0, "off", knob=knob,
                           info={"finetune_iters": iters, "weight_sparsity": knob, "theoretical_zero_gmacs": saved / 1e9,
                                 "finetune_seconds": log.seconds})
