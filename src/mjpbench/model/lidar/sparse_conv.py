"""Sparse 3D convolution in pure torch: gather-GEMM-scatter over cached kernel maps.

Why pure torch: spconv's CPU build raises on backward, and training must run on CPU. The compute
is the textbook one (Graham's SparseConvNet, spconv, MinkowskiEngine): a *kernel map* lists, for
every kernel offset k, the pairs (input site, output site) it connects; then

    out.index_add_(0, out_idx_k, in_features[in_idx_k] @ W_k)      for every offset k

The GEMMs are plain `torch.mm` on gathered rows, so a matmul FLOP counter (fvcore) sees exactly
sum_k pairs_k * C_in * C_out multiply-accumulates, and autograd differentiates features and
weights through index_select / mm / index_add.

Kernel maps are built with a sorted hash of linearised coordinates and `torch.searchsorted`
(submanifold) or `torch.unique` (strided), fully vectorised, and cached in the tensor's
`kernel_maps` dict under an `indice_key` (spconv's name), so every layer of a stage reuses one map.

Weight layout: (K, C_in, C_out) with K = kz * ky * kx offsets in row-major (z, y, x) order;
`dense_weight` turns it into `torch.nn.functional.conv3d`'s (C_out, C_in, kz, ky, kx), and a
layer is then exactly the dense convolution evaluated at the active sites.

Soft keep weights (training with input pruning): `SparseFeatures.weight` (V,) in [0, 1] gates
every site. Invariant kept by every layer here: features at a site of weight 0 are exactly zero,
so such a site contributes nothing to any convolution — the same as if it had been removed.
Submanifold outputs keep the input weights; a strided conv's output site gets the max weight of
the inputs that reach it (a site reached only by weight-0 inputs does not exist in the hard path);
BatchNorm's training statistics are weighted by site weight.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

Triple = tuple[int, int, int]


def _triple(value: int | Sequence[int]) -> Triple:
    if isinstance(value, int):
        return (value, value, value)
    out = tuple(int(v) for v in value)
    if len(out) != 3:
        raise ValueError(f"expected an int or 3 ints, got {value!r}")
    return out  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class KernelMap:
    """Which input site feeds which output site through which kernel offset.

    Attributes:
        in_coords: the (V_in, 4) coords the map was built on (identity-checked on reuse).
        out_coords: (V_out, 4) int64 [b, z, y, x] output sites; `in_coords` itself for subm.
        out_shape: output grid (Z, Y, X).
        in_idx, out_idx: (P,) int64 pairs of all offsets except `identity_offset`, grouped by
            offset in increasing k: offset k owns rows `bounds[k]:bounds[k + 1]`.
        bounds: K + 1 Python ints (so the per-layer loop needs no device sync).
        identity_offset: for submanifold maps the centre offset, whose pairs are (i, i) for every
            site and are applied as one dense GEMM without gather or scatter; None otherwise.
        signature: (kind, kernel, stride, padding) the map was built for (checked on reuse).
    """

    in_coords: Tensor
    out_coords: Tensor
    out_shape: Triple
    in_idx: Tensor
    out_idx: Tensor
    bounds: tuple[int, ...]
    identity_offset: int | None
    signature: tuple[object, ...] = ()

    @property
    def num_offsets(self) -> int:
        return len(self.bounds) - 1

    @property
    def pair_counts(self) -> list[int]:
        """Pairs per kernel offset, identity offset included (V pairs)."""
        counts = [self.bounds[k + 1] - self.bounds[k] for k in range(self.num_offsets)]
        if self.identity_offset is not None:
            counts[self.identity_offset] = int(self.in_coords.shape[0])
        return counts

    @property
    def num_pairs(self) -> int:
        """All (input, output, offset) pairs: each costs C_in * C_out multiply-accumulates."""
        return sum(self.pair_counts)


@dataclass(eq=False)
class SparseFeatures:
    """Features on the active sites of a 3D grid (spconv's SparseConvTensor).

    Attributes:
        features: (V, C) float.
        coords: (V, 4) int64 [batch, z, y, x], unique rows.
        spatial_shape: grid size (Z, Y, X).
        batch_size: B.
        weight: optional (V,) soft keep weight per site (training with input pruning); features
            at weight-0 sites must be zero. None means every site is fully kept.
        kernel_maps: cache of kernel maps by indice key, shared by every tensor derived from this
            one in a forward pass.
    """

    features: Tensor
    coords: Tensor
    spatial_shape: Triple
    batch_size: int
    weight: Tensor | None = None
    kernel_maps: dict[str, KernelMap] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    def with_features(self, features: Tensor) -> SparseFeatures:
        """Same sites (and cache), new features."""
        return replace(self, features=features)

    def dense(self) -> Tensor:
        """(B, C, Z, Y, X) dense grid, zero at inactive sites."""
        z, y, x = self.spatial_shape
        channels = int(self.features.shape[1])
        b, cz, cy, cx = self.coords.unbind(1)
        flat = ((b * z + cz) * y + cy) * x + cx
        grid = self.features.new_zeros((self.batch_size * z * y * x, channels))
        grid.index_copy_(0, flat, self.features)
        return grid.view(self.batch_size, z, y, x, channels).permute(0, 4, 1, 2, 3)


def _linear_keys(coords: Tensor, shape: Sequence[int], border: Sequence[int]) -> Tensor:
    """One int64 per site; `border` pads each axis so neighbours never wrap onto another row."""
    z, y, x = (int(s) + 2 * int(p) for s, p in zip(shape, border))
    b, cz, cy, cx = coords.unbind(1)
    return ((b * z + cz + border[0]) * y + cy + border[1]) * x + cx + border[2]


def build_submanifold_map(
    coords: Tensor, spatial_shape: Sequence[int], kernel_size: int | Sequence[int] = 3
) -> KernelMap:
    """Kernel map of a submanifold conv (output sites = input sites, odd kernel, 'same' padding).

    Output site i at c and offset k (displacement d = k - centre) read input c + d when active.
    The map is symmetric — pair (j -> i) at d is pair (i -> j) at -d — so only half of the
    offsets are looked up and the other half are their mirrors.
    """
    ks = _triple(kernel_size)
    if any(k % 2 == 0 for k in ks):
        raise ValueError(f"submanifold conv needs odd kernel sizes, got {ks}")
    half = tuple(k // 2 for k in ks)
    device = coords.device
    n_sites = int(coords.shape[0])
    keys = _linear_keys(coords, spatial_shape, half)
    sorted_keys, sorted_to_site = torch.sort(keys)
    _, py, px = (int(s) + 2 * p for s, p in zip(spatial_shape, half))
    n_offsets = ks[0] * ks[1] * ks[2]
    centre = n_offsets // 2
    site = torch.arange(n_sites, device=device)
    per_offset_in: list[Tensor | None] = [None] * n_offsets
    per_offset_out: list[Tensor | None] = [None] * n_offsets
    for k in range(centre + 1, n_offsets):
        dz, rem = divmod(k, ks[1] * ks[2])
        dy, dx = divmod(rem, ks[2])
        delta = ((dz - half[0]) * py + (dy - half[1])) * px + (dx - half[2])
        query = keys + delta
        pos = torch.searchsorted(sorted_keys, query).clamp(max=max(n_sites - 1, 0))
        found = sorted_keys[pos] == query
        neighbour = sorted_to_site[pos[found]]
        here = site[found]
        per_offset_in[k], per_offset_out[k] = neighbour, here
        mirror = n_offsets - 1 - k
        per_offset_in[mirror], per_offset_out[mirror] = here, neighbour
    empty = torch.zeros(0, dtype=torch.long, device=device)
    ins = [t if t is not None else empty for t in per_offset_in]
    outs = [t if t is not None else empty for t in per_offset_out]
    sizes = [int(t.shape[0]) for t in ins]
    bounds = [0]
    for s in sizes:
        bounds.append(bounds[-1] + s)
    return KernelMap(
        in_coords=coords,
        out_coords=coords,
        out_shape=tuple(int(s) for s in spatial_shape),  # type: ignore[arg-type]
        in_idx=torch.cat(ins),
        out_idx=torch.cat(outs),
        bounds=tuple(bounds),
        identity_offset=centre,
        signature=("subm", ks),
    )


def strided_output_shape(spatial_shape: Sequence[int], kernel_size: Triple, stride: Triple, padding: Triple) -> Triple:
    """Output grid of a strided sparse conv: `(n + 2p - k) // s + 1` per axis, like conv3d."""
    out = tuple((int(n) + 2 * p - k) // s + 1 for n, k, s, p in zip(spatial_shape, kernel_size, stride, padding))
    if any(o < 1 for o in out):
        raise ValueError(f"sparse conv output shape {out} is empty for input {tuple(spatial_shape)}")
    return out  # type: ignore[return-value]


def build_strided_map(
    coords: Tensor, spatial_shape: Sequence[int], kernel_size: Triple, stride: Triple, padding: Triple
) -> KernelMap:
    """Kernel map of a regular (strided) sparse conv: output sites = every site some input reaches.

    Dense conv3d reads input o * s - p + k for output o, so an input at c reaches output
    o = (c + p - k) / s wherever that is an integer inside the output grid. The candidate outputs
    of all inputs and offsets are deduplicated with `torch.unique`, which also sorts the output
    sites by (batch, z, y, x) — a deterministic order.
    """
    out_shape = strided_output_shape(spatial_shape, kernel_size, stride, padding)
    device = coords.device
    n_sites = int(coords.shape[0])
    valid_axes: list[Tensor] = []
    out_axes: list[Tensor] = []
    for axis in range(3):
        k = torch.arange(kernel_size[axis], device=device).view(-1, 1)
        num = coords[:, axis + 1].view(1, -1) + padding[axis] - k  # (k_axis, V)
        valid_axes.append((num >= 0) & (num % stride[axis] == 0) & (num < out_shape[axis] * stride[axis]))
        out_axes.append(torch.div(num, stride[axis], rounding_mode="floor"))
    kz, ky, kx = kernel_size
    valid = (
        valid_axes[0].view(kz, 1, 1, n_sites)
        & valid_axes[1].view(1, ky, 1, n_sites)
        & valid_axes[2].view(1, 1, kx, n_sites)
    ).reshape(-1, n_sites)
    oz, oy, ox = out_shape
    batch = coords[:, 0].view(1, 1, 1, n_sites)
    keys = (
        ((batch * oz + out_axes[0].view(kz, 1, 1, n_sites)) * oy + out_axes[1].view(1, ky, 1, n_sites)) * ox
        + out_axes[2].view(1, 1, kx, n_sites)
    ).reshape(-1, n_sites)
    offset_of_pair, in_idx = valid.nonzero(as_tuple=True)  # row-major: grouped by offset
    unique_keys, out_idx = torch.unique(keys[offset_of_pair, in_idx], return_inverse=True)
    per_offset = valid.sum(1).tolist()
    bounds = [0]
    for s in per_offset:
        bounds.append(bounds[-1] + int(s))
    x = unique_keys % ox
    rest = torch.div(unique_keys, ox, rounding_mode="floor")
    y = rest % oy
    rest = torch.div(rest, oy, rounding_mode="floor")
    z = rest % oz
    b = torch.div(rest, oz, rounding_mode="floor")
    return KernelMap(
        in_coords=coords,
        out_coords=torch.stack([b, z, y, x], 1),
        out_shape=out_shape,
        in_idx=in_idx,
        out_idx=out_idx,
        bounds=tuple(bounds),
        identity_offset=None,
        signature=("strided", tuple(kernel_size), tuple(stride), tuple(padding)),
    )


def _gather_gemm_scatter(features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    n_out = int(kmap.out_coords.shape[0])
    if kmap.identity_offset is not None:
        out = features @ weight[kmap.identity_offset]
    else:
        out = features.new_zeros((n_out, int(weight.shape[2])))
    # One GEMM per offset on that offset's gathered rows, scattered straight into the output
    # (measured faster than one gather + one concatenated scatter: no extra copy of all products).
    for k, (start, end) in enumerate(zip(kmap.bounds[:-1], kmap.bounds[1:])):
        if end > start:
            rows = features.index_select(0, kmap.in_idx[start:end])
            out.index_add_(0, kmap.out_idx[start:end], rows @ weight[k])
    return out


class _SparseConvFunction(torch.autograd.Function):
    """The same gather-GEMM-scatter with a hand-written backward.

    Autograd through the plain loop allocates a zero (V, C_in) gradient per offset for every
    `index_select` and sums them; here the input gradient is one buffer that every offset's
    transposed GEMM scatters into (the transposed kernel map), and the weight gradient of offset
    k is rows_k^T @ grad_out_k. Only the input features and the weights are saved.
    """

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
        ctx.save_for_backward(features, weight)
        ctx.kmap = kmap  # type: ignore[attr-defined]
        return _gather_gemm_scatter(features, weight, kmap)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad_out: Tensor
    ) -> tuple[Tensor | None, Tensor | None, None]:
        features, weight = ctx.saved_tensors  # type: ignore[attr-defined]
        kmap: KernelMap = ctx.kmap  # type: ignore[attr-defined]
        need_in, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]  # type: ignore[attr-defined]
        grad_out = grad_out.contiguous()
        grad_in = grad_w = None
        centre = kmap.identity_offset
        if need_in:
            if centre is not None:
                grad_in = grad_out @ weight[centre].t()
            else:
                grad_in = features.new_zeros(features.shape)
        if need_w:
            grad_w = torch.zeros_like(weight)
            if centre is not None:
                grad_w[centre] = features.t() @ grad_out
        for k, (start, end) in enumerate(zip(kmap.bounds[:-1], kmap.bounds[1:])):
            if end == start:
                continue
            in_idx = kmap.in_idx[start:end]
            grad_rows = grad_out.index_select(0, kmap.out_idx[start:end])
            if grad_in is not None:
                grad_in.index_add_(0, in_idx, grad_rows @ weight[k].t())
            if grad_w is not None:
                grad_w[k] = features.index_select(0, in_idx).t() @ grad_rows
        return grad_in, grad_w, None


def gather_gemm_scatter(features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    """(V_out, C_out) = sum over offsets k of scatter(out_idx_k, features[in_idx_k] @ weight[k]).

    Under autograd this runs as `_SparseConvFunction` (lean backward); when traced (fvcore) or
    without gradients it runs the plain ops, so a tracer sees every `mm`.
    """
    needs_grad = torch.is_grad_enabled() and (features.requires_grad or weight.requires_grad)
    if needs_grad and not torch.jit.is_tracing():
        out: Tensor = _SparseConvFunction.apply(features, weight, kmap)
        return out
    return _gather_gemm_scatter(features, weight, kmap)


class _SparseConvBase(nn.Module):
    """Weights, init and bookkeeping shared by submanifold and strided sparse convs."""

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: Triple, bias: bool, indice_key: str | None
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.indice_key = indice_key
        n_offsets = kernel_size[0] * kernel_size[1] * kernel_size[2]
        self.weight = nn.Parameter(torch.empty(n_offsets, in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        # Pairs and multiply-accumulates of the most recent forward (for FLOP accounting).
        self.last_num_pairs = 0
        self.last_macs = 0
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # nn.Conv3d's default init, with fan_in = C_in * K.
        fan_in = self.weight.shape[0] * self.weight.shape[1]
        bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def dense_weight(self) -> Tensor:
        """The weight as conv3d's (C_out, C_in, kz, ky, kx)."""
        kz, ky, kx = self.kernel_size
        return self.weight.view(kz, ky, kx, self.in_channels, self.out_channels).permute(4, 3, 0, 1, 2)

    def _signature(self) -> tuple[object, ...]:
        raise NotImplementedError

    def _cached_map(self, x: SparseFeatures, build: Callable[[], KernelMap]) -> KernelMap:
        key = self.indice_key
        if key is not None:
            cached = x.kernel_maps.get(key)
            if cached is not None:
                # Like spconv, a key names one map; reusing it elsewhere would silently convolve
                # with the wrong neighbours, so refuse.
                if cached.in_coords is not x.coords:
                    raise RuntimeError(f"indice_key {key!r} reused on different sites: give each stage its own key")
                if cached.signature != self._signature():
                    raise RuntimeError(
                        f"indice_key {key!r} reused by a different kind of conv: "
                        f"{cached.signature} vs {self._signature()}"
                    )
                return cached
        kmap = build()
        if key is not None:
            x.kernel_maps[key] = kmap
        return kmap

    def _convolve(self, x: SparseFeatures, kmap: KernelMap) -> Tensor:
        if x.features.shape[1] != self.in_channels:
            raise ValueError(f"expected {self.in_channels} input channels, got {x.features.shape[1]}")
        out = gather_gemm_scatter(x.features, self.weight, kmap)
        if self.bias is not None:
            out = out + self.bias
        self.last_num_pairs = kmap.num_pairs
        self.last_macs = kmap.num_pairs * self.in_channels * self.out_channels
        return out

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"indice_key={self.indice_key!r}"
        )


class SubMConv3d(_SparseConvBase):
    """Submanifold sparse conv: outputs only at the input's active sites (stride 1, same padding)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        bias: bool = False,
        indice_key: str | None = None,
    ) -> None:
        super().__init__(in_channels, out_channels, _triple(kernel_size), bias, indice_key)
        if any(k % 2 == 0 for k in self.kernel_size):
            raise ValueError(f"submanifold conv needs odd kernel sizes, got {self.kernel_size}")

    def _signature(self) -> tuple[object, ...]:
        return ("subm", self.kernel_size)

    def forward(self, x: SparseFeatures) -> SparseFeatures:
        kmap = self._cached_map(x, lambda: build_submanifold_map(x.coords, x.spatial_shape, self.kernel_size))
        out = self._convolve(x, kmap)
        if x.weight is not None:
            out = out * x.weight.unsqueeze(1)
        return x.with_features(out)


class SparseConv3d(_SparseConvBase):
    """Regular sparse conv (spconv's SparseConv3d): an output at every site an active input reaches."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        stride: int | Sequence[int] = 2,
        padding: int | Sequence[int] = 1,
        bias: bool = False,
        indice_key: str | None = None,
    ) -> None:
        super().__init__(in_channels, out_channels, _triple(kernel_size), bias, indice_key)
        self.stride = _triple(stride)
        self.padding = _triple(padding)

    def _signature(self) -> tuple[object, ...]:
        return ("strided", self.kernel_size, self.stride, self.padding)

    def output_shape(self, spatial_shape: Sequence[int]) -> Triple:
        return strided_output_shape(spatial_shape, self.kernel_size, self.stride, self.padding)

    def forward(self, x: SparseFeatures) -> SparseFeatures:
        kmap = self._cached_map(
            x, lambda: build_strided_map(x.coords, x.spatial_shape, self.kernel_size, self.stride, self.padding)
        )
        out = self._convolve(x, kmap)
        weight = None
        if x.weight is not None:
            # A site exists in the hard path iff some kept input reaches it: max of the weights.
            weight = x.weight.new_zeros(int(kmap.out_coords.shape[0]))
            weight = weight.scatter_reduce(0, kmap.out_idx, x.weight[kmap.in_idx], reduce="amax", include_self=False)
            out = out * weight.unsqueeze(1)
        return SparseFeatures(
            features=out,
            coords=kmap.out_coords,
            spatial_shape=kmap.out_shape,
            batch_size=x.batch_size,
            weight=weight,
            kernel_maps=x.kernel_maps,
        )

    def extra_repr(self) -> str:
        return super().extra_repr() + f", stride={self.stride}, padding={self.padding}"


class SparseBatchNorm(nn.BatchNorm1d):
    """BatchNorm over active sites; in training, statistics are weighted by the site weights.

    With binary weights the weighted mean and variance equal those over the kept sites only, and
    the running statistics get the same update as in the hard path (unbiased variance, like
    `torch.nn.BatchNorm1d`). Outputs are multiplied by the site weight so that dropped sites stay
    exactly zero (the BN shift would otherwise revive them).
    """

    def forward(self, x: SparseFeatures) -> SparseFeatures:  # type: ignore[override]
        feats = x.features
        if feats.shape[0] == 0:
            return x
        use_batch_stats = self.training or self.running_mean is None
        if x.weight is None or not use_batch_stats:
            out = super().forward(feats)
        else:
            out = self._weighted_train_forward(feats, x.weight)
        if x.weight is not None:
            out = out * x.weight.unsqueeze(1)
        return x.with_features(out)

    def _weighted_train_forward(self, feats: Tensor, site_weight: Tensor) -> Tensor:
        w = site_weight.unsqueeze(1).to(feats.dtype)
        total = w.sum()
        count = float(total.detach())
        if count == 0.0:
            return torch.zeros_like(feats)  # nothing kept: the hard path has no sites and no update
        mean = (feats * w).sum(0) / total
        centred = feats - mean
        var = (centred.square() * w).sum(0) / total
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            if count <= 1.0:
                raise ValueError("Expected more than 1 kept site per channel when training")
            with torch.no_grad():
                self.num_batches_tracked.add_(1)  # type: ignore[union-attr]
                factor = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
                self.running_mean.mul_(1 - factor).add_(mean.detach(), alpha=factor)
                self.running_var.mul_(1 - factor).add_(var.detach() * (count / (count - 1.0)), alpha=factor)
        out = centred * torch.rsqrt(var + self.eps)
        if self.affine:
            out = out * self.weight + self.bias
        return out


class SparseReLU(nn.Module):
    """ReLU on the features (relu(0) = 0 keeps dropped sites at zero)."""

    def forward(self, x: SparseFeatures) -> SparseFeatures:
        return x.with_features(F.relu(x.features))


class SparseSequential(nn.Sequential):
    """nn.Sequential over SparseFeatures."""

    def forward(self, x: SparseFeatures) -> SparseFeatures:  # type: ignore[override]
        for module in self:
            x = module(x)
        return x
