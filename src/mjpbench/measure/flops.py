"""GFLOPs in the field's convention: one multiply-accumulate (MAC) = one FLOP.

Two independent counters give the same figure:

* `fvcore` (default): `FlopCountAnalysis` traces the model with `torch.jit.trace` on one concrete
  input and counts with per-op handles. Convolutions, matmul/mm/bmm/addmm/baddbmm/linear/einsum
  and attention are MACs; BatchNorm / LayerNorm / GroupNorm, bilinear upsampling and
  `grid_sample` use fvcore's own estimates (2, 5, 5, 4 and 4 per element).
* `torch`: `torch.utils.flop_counter.FlopCounterMode` at the dispatcher; it counts 2 FLOPs per
  MAC, so its total is halved. The norm / upsample / grid-sample estimates above are added to it
  as custom formulas (doubled, then halved with the rest) so both counters follow one convention.

Sparse convolution needs no special case: the pure-torch sparse conv gathers the input rows of
each kernel offset and multiplies them with that offset's (C_in, C_out) weight, so the counted
matmuls are exactly sum over offsets of (matched pairs x C_in x C_out).

Zero by convention (no multiply-accumulate): data movement (index, gather, scatter, index_add,
sort, unique, cat, ...), comparisons, and elementwise arithmetic / reductions (add, mul,
activations, softmax, exp, sum, max, ...). Elementwise work is small beside the MACs of convs
and matmuls and every MAC-counting tool leaves it out (fvcore, mmcv, thop); listing these ops
explicitly, rather than letting fvcore skip them silently, keeps `unsupported_ops` meaningful: any
op in neither table is reported, and the target is none.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from math import prod
from typing import Any

import torch
from torch import Tensor, nn

MODULE_NAMES: tuple[str, ...] = (
    "predictor",
    "index_multiplier",
    "camera_backbone",
    "view_transform",
    "voxel_encoder",
    "sparse_encoder",
    "fuser",
    "bev_encoder",
    "head",
)

# Ops with no multiply-accumulate (see module docstring), as TorchScript names; every name also
# stands for its in-place variant ("add" and "add_").
_ZERO_MAC_NAMES: tuple[str, ...] = tuple(
    name
    for name in (
        # data movement / indexing / bookkeeping
        "index_select index_add index_add_ index_put index_put_ index_copy index_fill scatter scatter_ "
        "scatter_add scatter_add_ scatter_reduce scatter_reduce_ masked_select masked_scatter masked_fill_ "
        "take take_along_dim repeat repeat_interleave expand_as flip sort argsort topk unique_dim _unique2 "
        "unique_consecutive searchsorted bucketize cumsum cumprod bincount where clone new_ones ones_like "
        "nonzero_numpy empty_like rand_like randn_like fill_ zero_ lift_fresh numel dim view_as reshape_as meshgrid pad "
        "unfold linspace tensor scalar_tensor item resolve_conj resolve_neg alias detach_ contiguous "
        "movedim swapaxes unflatten broadcast_tensors index_select_backward one_hot embedding "
        "_shape_as_tensor _reshape_from_tensor new_tensor tile stride is_nonzero full_like "
        # comparisons / logic
        "lt le ne logical_and logical_or logical_not logical_xor bitwise_and bitwise_or bitwise_xor "
        "__or__ __iand__ __ior__ __xor__ isfinite isnan isinf all any argmax argmin "
        # elementwise arithmetic, activations, reductions
        "add add_ sub sub_ rsub mul mul_ div div_ neg exp exp_ log log_ log1p sigmoid sigmoid_ tanh gelu "
        "softmax log_softmax _softmax sqrt rsqrt pow square abs sin cos atan2 reciprocal sign round ceil trunc "
        "clamp_min clamp_max maximum minimum hardtanh leaky_relu silu silu_ sum mean amax amin min "
        "max_pool1d max_pool2d max_pool3d avg_pool2d prod norm linalg_vector_norm linalg_inv inverse "
        "frac fmod true_divide floor_divide_ addcmul addcdiv lerp erf erfinv dropout_ feature_dropout "
        "clamp_min_ hardsigmoid relu6 elu softplus"
    ).split()
)


def _with_inplace(name: str) -> tuple[str, ...]:
    if name.startswith("__"):  # dunder ops (__or__, __iand__) have no trailing-underscore form
        return (name,)
    base = name[:-1] if name.endswith("_") else name
    return (base, base + "_")


ZERO_MAC_OPS: tuple[str, ...] = tuple(sorted({f"aten::{v}" for name in _ZERO_MAC_NAMES for v in _with_inplace(name)}))


def _shape(value: Any) -> list[int] | None:
    t = value.type()
    return list(t.sizes()) if hasattr(t, "sizes") and t.sizes() is not None else None


def _baddbmm_macs(inputs: list[Any], outputs: list[Any]) -> int:
    a, b = _shape(inputs[1]), _shape(inputs[2])
    assert a is not None and b is not None
    return prod(a) * b[-1]


def _sdpa_macs(inputs: list[Any], outputs: list[Any]) -> int:
    # q @ k^T then attn @ v: 2 * B*H*Lq*Lk*d (with Dv = d)
    q, k, v = (_shape(inputs[i]) for i in range(3))
    assert q is not None and k is not None and v is not None
    return prod(q[:-1]) * k[-2] * q[-1] + prod(q[:-1]) * k[-2] * v[-1]


def _mv_macs(inputs: list[Any], outputs: list[Any]) -> int:
    a = _shape(inputs[0])
    assert a is not None
    return prod(a)


EXTRA_FVCORE_HANDLES: dict[str, Callable[[list[Any], list[Any]], int]] = {
    "aten::baddbmm": _baddbmm_macs,
    "aten::scaled_dot_product_attention": _sdpa_macs,
    "aten::mv": _mv_macs,
    "aten::dot": _mv_macs,
}


@dataclass
class FlopReport:
    """MACs of one forward pass (or the mean over several): total and per top-level module."""

    total: float
    by_module: dict[str, float]
    counter: str
    unsupported_ops: dict[str, int] = field(default_factory=dict)

    @property
    def gflops(self) -> float:
        return self.total / 1e9


class TensorFunction(nn.Module):
    """Adapter for tracing: `fn(model, *tensors) -> tuple of tensors`, `model` a submodule.

    fvcore's jit trace accepts tensors only; the closure rebuilds whatever structured input the
    model needs from them, for one concrete sample.
    """

    def __init__(self, model: nn.Module, fn: Callable[..., tuple[Tensor, ...]]) -> None:
        super().__init__()
        self.model = model
        self._fn = fn

    def forward(self, *tensors: Tensor) -> tuple[Tensor, ...]:
        return self._fn(self.model, *tensors)


def _group_by_top_module(by_module: dict[str, float], prefix: str) -> dict[str, float]:
    out = {name: float(by_module.get(prefix + name, 0)) for name in MODULE_NAMES}
    root = float(by_module.get(prefix.rstrip("."), by_module.get("", 0)))
    out["other"] = root - sum(out.values())
    return out


def count_fvcore(model: nn.Module, fn: Callable[..., tuple[Tensor, ...]], inputs: Sequence[Tensor]) -> FlopReport:
    """MACs of `fn(model, *inputs)` with fvcore (per module keyed by `MODULE_NAMES`, + `other`)."""
    from fvcore.nn import FlopCountAnalysis

    wrapper = TensorFunction(model, fn)
    analysis = FlopCountAnalysis(wrapper, tuple(inputs))
    analysis.set_op_handle(**{name: None for name in ZERO_MAC_OPS})
    analysis.set_op_handle(**EXTRA_FVCORE_HANDLES)
    analysis.unsupported_ops_warnings(False).uncalled_modules_warnings(False).tracer_warnings("none")
    with torch.no_grad():
        total = float(analysis.total())
        by_module = {k: float(v) for k, v in analysis.by_module().items()}
        unsupported = dict(analysis.unsupported_ops())
    return FlopReport(total, _group_by_top_module(by_module, "model."), "fvcore", unsupported)


def _torch_custom_formulas() -> dict[Any, Callable[..., int]]:
    """fvcore's norm / upsample / grid-sample estimates in FlopCounterMode's 2-per-MAC units."""
    aten = torch.ops.aten

    def batch_norm(x_shape, w_shape=None, *args, out_shape=None, **kwargs) -> int:  # noqa: ANN001
        return 2 * prod(x_shape) * (2 if w_shape is not None else 1)

    def layer_norm(x_shape, normalized_shape=None, w_shape=None, *args, out_shape=None, **kwargs) -> int:  # noqa: ANN001
        return 2 * prod(x_shape) * (5 if w_shape is not None else 4)

    def group_norm(x_shape, w_shape=None, *args, out_shape=None, **kwargs) -> int:  # noqa: ANN001
        return 2 * prod(x_shape) * (5 if w_shape is not None else 4)

    def per_output(scale: int) -> Callable[..., int]:
        def f(*args, out_shape=None, **kwargs) -> int:  # noqa: ANN002, ANN003
            return 2 * scale * prod(out_shape)

        return f

    def sdpa_cpu(q_shape, k_shape, v_shape, *args, out_shape=None, **kwargs) -> int:  # noqa: ANN001
        return 2 * (prod(q_shape[:-1]) * k_shape[-2] * q_shape[-1] + prod(q_shape[:-1]) * k_shape[-2] * v_shape[-1])

    table: dict[Any, Callable[..., int]] = {
        aten._native_batch_norm_legit_no_training: batch_norm,
        aten.native_layer_norm: layer_norm,
        aten.native_group_norm: group_norm,
        aten.upsample_bilinear2d: per_output(4),
        aten.upsample_nearest2d: per_output(1),
        aten.grid_sampler_2d: per_output(4),
        aten._scaled_dot_product_flash_attention_for_cpu: sdpa_cpu,
    }
    return table


def count_torch(model: nn.Module, fn: Callable[..., tuple[Tensor, ...]], inputs: Sequence[Tensor]) -> FlopReport:
    """MACs of `fn(model, *inputs)` with `torch.utils.flop_counter` (FLOPs / 2)."""
    from torch.utils.flop_counter import FlopCounterMode

    wrapper = TensorFunction(model, fn)
    mode = FlopCounterMode(display=False, custom_mapping=_torch_custom_formulas())
    with torch.no_grad(), mode:
        wrapper(*inputs)
    counts = mode.get_flop_counts()
    by_module: dict[str, float] = {}
    for name, ops in counts.items():
        # FlopCounterMode names modules "Global" and "TensorFunction.model.<name>..."
        short = name.split(".", 1)[1] if "." in name else ""
        by_module[short] = sum(ops.values()) / 2
    total = mode.get_total_flops() / 2
    by_module[""] = total
    return FlopReport(float(total), _group_by_top_module(by_module, "model."), "torch")


def mean_report(reports: Sequence[FlopReport]) -> FlopReport:
    """Per-module mean of several reports of one counter (unsupported ops: summed counts)."""
    if not reports:
        raise ValueError("mean_report needs at least one report")
    n = len(reports)
    keys = reports[0].by_module.keys()
    unsupported: Counter[str] = Counter()
    for r in reports:
        unsupported.update(r.unsupported_ops)
    return FlopReport(
        total=sum(r.total for r in reports) / n,
        by_module={k: sum(r.by_module.get(k, 0.0) for r in reports) / n for k in keys},
        counter=reports[0].counter,
        unsupported_ops=dict(unsupported),
    )


def count_macs(model: nn.Module, fn: Callable[..., tuple[Tensor, ...]], inputs: Sequence[Tensor], counter: str = "fvcore") -> FlopReport:
    """Dispatch to `count_fvcore` or `count_torch`."""
    if counter == "fvcore":
        return count_fvcore(model, fn, inputs)
    if counter == "torch":
        return count_torch(model, fn, inputs)
    from mjpbench.errors import InputError

    raise InputError(f"counter: must be 'fvcore' or 'torch', got {counter!r}")


def count_parameters(model: nn.Module) -> dict[str, int]:
    """Parameters per top-level module (MODULE_NAMES) and in total."""
    out = {name: sum(p.numel() for p in getattr(model, name).parameters()) if hasattr(model, name) else 0 for name in MODULE_NAMES}
    out["total"] = sum(p.numel() for p in model.parameters())
    return out
