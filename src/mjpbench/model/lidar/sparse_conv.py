"""Sparse 3D convolution in pure torch: gather-GEMM-reduce over cached kernel maps.

Why pure torch: spconv's CPU build raises on backward, and training must run on CPU. The compute
is the textbook one (Graham's SparseConvNet, spconv, MinkowskiEngine): a *kernel map* lists, for
every kernel offset k, the pairs (input site, output site) it connects; then

    out[o] = sum over pairs (i, o, k) of in_features[i] @ W_k

The plain form of that loop (`_gather_gemm_scatter`: per offset `index_select`, `mm`,
`index_add_`) is what MAC counters see: when fvcore traces or a dispatch mode counts
(`model.counting.is_counting`), it runs, and the counted matmuls are exactly
sum_k pairs_k * C_in * C_out multiply-accumulates. Otherwise the same sums run faster
(`_fast_forward`, `_SparseConvFunction`): per offset, gather its rows into a cache-sized buffer
and GEMM them into a product buffer; then sum the products onto their sites with one CSR
product (`KernelMap.reduction`, built once per map and shared by every layer and backward that
uses the map), or, for single-use strided maps, per offset while the products are hot.
`index_add_` sorts its index on every call and adds row by row, which dominated at our widths.

Kernel maps are built fully vectorised: submanifold neighbours through a dense int32 table of
grid cells (a sorted-key binary search for grids too large for it), strided outputs with
`torch.unique` over the valid pairs; they are cached in the tensor's `kernel_maps` dict under an
`indice_key` (spconv's name), so every layer of a stage reuses one map.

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

import itertools
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mjpbench.model.counting import is_counting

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
    _reductions: dict[tuple[str, torch.dtype], Tensor] = field(default_factory=dict, repr=False)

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

    def reduction(self, side: str, dtype: torch.dtype) -> Tensor:
        """CSR matrix (V_side, P) of ones that sums per-pair rows onto their output ("out") or
        input ("in") site; built once per map and shared by every layer that reuses the map.

        A submanifold map's input side is its output side mirrored (pair p of offset k, from a
        to b, is a pair of offset K - 1 - k from b to a), so it costs one gather, not a build.
        """
        key = (side, dtype)
        cached = self._reductions.get(key)
        if cached is not None:
            return cached
        if side == "in" and self.identity_offset is not None:
            by_out = self.reduction("out", dtype)
            crow, cols = by_out.crow_indices(), by_out.col_indices()
            mirror = _mirror_positions(self.bounds).to(device=cols.device, dtype=cols.dtype)
            # Mirroring turns a row's increasing offsets into decreasing ones: reverse each row so
            # that columns stay sorted within rows (CSR's invariant, and a fixed summation order).
            row_start, row_end = crow[:-1].long(), crow[1:].long()
            row = torch.repeat_interleave(torch.arange(int(row_start.shape[0]), device=crow.device), row_end - row_start)
            source = row_start[row] + row_end[row] - 1 - torch.arange(int(cols.shape[0]), device=crow.device)
            cached = _csr(crow, mirror[cols.long()[source].long()], by_out.values(), tuple(by_out.shape))
        else:
            sites = self.out_coords if side == "out" else self.in_coords
            cached = _site_reduction(self.out_idx if side == "out" else self.in_idx, int(sites.shape[0]), self.bounds, dtype)
        self._reductions[key] = cached
        return cached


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


def _offset_of_pairs(bounds: Sequence[int], device: torch.device) -> Tensor:
    n_offsets = len(bounds) - 1
    counts = torch.tensor([bounds[k + 1] - bounds[k] for k in range(n_offsets)], device=device)
    return torch.repeat_interleave(torch.arange(n_offsets, device=device), counts)


def _mirror_positions(bounds: Sequence[int]) -> Tensor:
    """For every pair position p of offset k, the position of the same rank in offset K - 1 - k."""
    n_offsets = len(bounds) - 1
    shift = torch.tensor([bounds[n_offsets - 1 - k] - bounds[k] for k in range(n_offsets)])
    return torch.arange(bounds[-1]) + shift[_offset_of_pairs(bounds, shift.device)]


def _site_reduction(site_of_pair: Tensor, n_sites: int, bounds: Sequence[int], dtype: torch.dtype) -> Tensor:
    """CSR (n_sites, P) with a one at (site_of_pair[p], p): a counting sort of the pairs by site.

    Each site meets at most one pair per offset and pairs come grouped by increasing offset, so a
    pair's place in its site's row is the number of earlier offsets that reach the site: a
    cumulative sum over a (n_sites, K) mark table, with no comparison sort.
    """
    device = site_of_pair.device
    n_offsets = len(bounds) - 1
    n_pairs = int(site_of_pair.shape[0])
    cell = site_of_pair * n_offsets + _offset_of_pairs(bounds, device)
    marks = torch.zeros(n_sites * n_offsets, dtype=torch.int32, device=device)
    marks.index_fill_(0, cell, 1)
    place = torch.cumsum(marks, 0, dtype=torch.int32).index_select(0, cell).long() - 1
    col = torch.empty(n_pairs, dtype=torch.long, device=device)
    col.scatter_(0, place, torch.arange(n_pairs, device=device))
    crow = torch.zeros(n_sites + 1, dtype=torch.long, device=device)
    torch.cumsum(torch.bincount(site_of_pair, minlength=n_sites), 0, out=crow[1:])
    # int32 indices where they fit: with int64 ones the CPU kernel converts them on every product.
    index_dtype = torch.int32 if n_pairs < 2**31 - 1 else torch.long
    return _csr(crow.to(index_dtype), col.to(index_dtype), torch.ones(n_pairs, dtype=dtype, device=device), (n_sites, n_pairs))


def _csr(crow: Tensor, col: Tensor, values: Tensor, size: tuple[int, ...]) -> Tensor:
    with warnings.catch_warnings():
        # torch flags CSR as beta once per process; the two ops used here (construction, CSR @ dense)
        # are covered by this module's tests.
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta state")
        return torch.sparse_csr_tensor(crow, col, values, size=size, check_invariants=False)


def _linear_keys(coords: Tensor, shape: Sequence[int], border: Sequence[int]) -> Tensor:
    """One int64 per site; `border` pads each axis so neighbours never wrap onto another row."""
    z, y, x = (int(s) + 2 * int(p) for s, p in zip(shape, border))
    b, cz, cy, cx = coords.unbind(1)
    return ((b * z + cz + border[0]) * y + cy + border[1]) * x + cx + border[2]


# Largest grid (cells, batch and border included) looked up through a dense int32 table: the
# small preset's first stage at batch 2 is 22.7 M cells (91 MB, allocated once per process);
# larger grids (the paper preset) use a sorted-key binary search instead.
DENSE_LOOKUP_MAX_CELLS = 1 << 25


class _DenseLookup:
    """A persistent int32 table over linearised grid cells, -1 everywhere except while in use.

    Writing the sites' indices into their cells and reading the cells of shifted keys finds
    neighbours with one gather per query instead of a binary search (13 searches of every site per
    submanifold map were a third of the encoder's forward). Afterwards only the written cells are
    reset, so the table is never cleared as a whole.
    """

    def __init__(self) -> None:
        self._tables: dict[torch.device, Tensor] = {}

    def lookup(self, keys: Tensor, queries: Tensor, n_cells: int) -> Tensor:
        """Index of the site at each query key (queries must lie in [0, n_cells)), or -1."""
        table = self._tables.get(keys.device)
        if table is None or table.numel() < n_cells:
            table = torch.full((n_cells,), -1, dtype=torch.int32, device=keys.device)
            self._tables[keys.device] = table
        table.index_copy_(0, keys, torch.arange(int(keys.shape[0]), dtype=torch.int32, device=keys.device))
        try:
            return table.index_select(0, queries)
        finally:
            table.index_fill_(0, keys, -1)


_DENSE_LOOKUP = _DenseLookup()


def _find_sites(keys: Tensor, queries: Tensor, n_cells: int) -> Tensor:
    """For every query key, the index of the site with that key, or -1 (keys are unique); int32
    from the dense table, int64 from the search."""
    if n_cells <= DENSE_LOOKUP_MAX_CELLS:
        return _DENSE_LOOKUP.lookup(keys, queries, n_cells)
    sorted_keys, sorted_to_site = torch.sort(keys)
    n_sites = int(keys.shape[0])
    pos = torch.searchsorted(sorted_keys, queries).clamp(max=max(n_sites - 1, 0))
    hit = sorted_keys.index_select(0, pos) == queries
    return torch.where(hit, sorted_to_site.index_select(0, pos), torch.full_like(pos, -1))


def build_submanifold_map(
    coords: Tensor, spatial_shape: Sequence[int], kernel_size: int | Sequence[int] = 3
) -> KernelMap:
    """Kernel map of a submanifold conv (output sites = input sites, odd kernel, 'same' padding).

    Output site i at c and offset k (displacement d = k - centre) read input c + d when active.
    The map is symmetric — pair (j -> i) at d is pair (i -> j) at -d — so only the offsets after
    the centre are looked up (all of them in one query) and the others are their mirrors.
    """
    ks = _triple(kernel_size)
    if any(k % 2 == 0 for k in ks):
        raise ValueError(f"submanifold conv needs odd kernel sizes, got {ks}")
    half = tuple(k // 2 for k in ks)
    device = coords.device
    keys = _linear_keys(coords, spatial_shape, half)
    pz, py, px = (int(s) + 2 * p for s, p in zip(spatial_shape, half))
    n_cells = (int(coords[:, 0].max()) + 1 if coords.shape[0] else 1) * pz * py * px
    n_offsets = ks[0] * ks[1] * ks[2]
    centre = n_offsets // 2
    upper = range(centre + 1, n_offsets)
    deltas = []
    for k in upper:
        dz, rem = divmod(k, ks[1] * ks[2])
        dy, dx = divmod(rem, ks[2])
        deltas.append(((dz - half[0]) * py + (dy - half[1])) * px + (dx - half[2]))
    queries = keys.unsqueeze(0) + torch.tensor(deltas, dtype=keys.dtype, device=device).unsqueeze(1)
    neighbours = _find_sites(keys, queries.view(-1), n_cells)
    found = (neighbours >= 0).view(len(deltas), -1)
    upper_offset, here = found.nonzero(as_tuple=True)  # grouped by offset, sites ascending
    there = neighbours.index_select(0, upper_offset * int(keys.shape[0]) + here).long()
    counts = found.sum(1).tolist()
    starts = [0, *itertools.accumulate(counts)]
    # Offset k < centre is the mirror of K - 1 - k: its pairs are the mirror's with in/out swapped.
    ins: list[Tensor] = []
    outs: list[Tensor] = []
    sizes: list[int] = []
    for k in range(n_offsets):
        if k == centre:
            sizes.append(0)
            continue
        j = (n_offsets - 1 - k if k < centre else k) - centre - 1
        seg_here, seg_there = here[starts[j] : starts[j + 1]], there[starts[j] : starts[j + 1]]
        ins.append(seg_here if k < centre else seg_there)
        outs.append(seg_there if k < centre else seg_here)
        sizes.append(counts[j])
    bounds = [0, *itertools.accumulate(sizes)]
    empty = torch.zeros(0, dtype=torch.long, device=device)
    return KernelMap(
        in_coords=coords,
        out_coords=coords,
        out_shape=tuple(int(s) for s in spatial_shape),  # type: ignore[arg-type]
        in_idx=torch.cat(ins) if ins else empty,
        out_idx=torch.cat(outs) if outs else empty,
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
    offset_of_pair, in_idx = valid.nonzero(as_tuple=True)  # row-major: grouped by offset
    # Output keys only for the valid pairs (a few per input), not for all K x V candidates.
    # (integer division is slow on CPU: per-axis offsets come from a K-entry table)
    per_axis = torch.tensor(list(itertools.product(range(kz), range(ky), range(kx))), device=device)
    axis_offset = per_axis.index_select(0, offset_of_pair).unbind(1)
    pair_batch = coords[:, 0].index_select(0, in_idx)
    out_z, out_y, out_x = (
        out_axes[a].view(-1).index_select(0, axis_offset[a] * n_sites + in_idx) for a in range(3)
    )
    keys = ((pair_batch * oz + out_z) * oy + out_y) * ox + out_x
    unique_keys, out_idx = torch.unique(keys, return_inverse=True)
    # Every pair knows its output's coordinates: scatter them rather than decode the keys (all
    # pairs of one output write the same row).
    out_coords = torch.empty((int(unique_keys.shape[0]), 4), dtype=coords.dtype, device=device)
    out_coords.index_copy_(0, out_idx, torch.stack([pair_batch, out_z, out_y, out_x], 1))
    bounds = [0, *itertools.accumulate(torch.bincount(offset_of_pair, minlength=kz * ky * kx).tolist())]
    return KernelMap(
        in_coords=coords,
        out_coords=out_coords,
        out_shape=out_shape,
        in_idx=in_idx,
        out_idx=out_idx,
        bounds=tuple(bounds),
        identity_offset=None,
        signature=("strided", tuple(kernel_size), tuple(stride), tuple(padding)),
    )


def _gather_gemm_scatter(features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    """The textbook loop in plain ops, one `mm` per offset: what MAC counters trace and count."""
    n_out = int(kmap.out_coords.shape[0])
    if kmap.identity_offset is not None:
        out = features @ weight[kmap.identity_offset]
    else:
        out = features.new_zeros((n_out, int(weight.shape[2])))
    for k, start, end in _offset_ranges(kmap):
        rows = features.index_select(0, kmap.in_idx[start:end])
        out.index_add_(0, kmap.out_idx[start:end], rows @ weight[k])
    return out


class _Scratch:
    """Reusable flat buffers for the per-offset gathered rows and the per-pair products.

    A fresh multi-megabyte tensor per offset and layer is a fresh mmap whose first touch
    page-faults (measured 3.4x slower than `index_select(out=)` into mapped memory). The buffers
    live only inside one forward or backward call (results are new tensors), so one buffer per
    slot, device and dtype serves every layer in turn.
    """

    def __init__(self) -> None:
        self._flat: dict[tuple[str, torch.device, torch.dtype], Tensor] = {}

    def get(self, slot: str, rows: int, cols: int, like: Tensor) -> Tensor:
        key = (slot, like.device, like.dtype)
        flat = self._flat.get(key)
        need = rows * cols
        if flat is None or flat.numel() < need:
            flat = torch.empty(need + need // 4 + 1, device=like.device, dtype=like.dtype)
            self._flat[key] = flat
        return flat[:need].view(rows, cols)


_SCRATCH = _Scratch()


def _offset_ranges(kmap: KernelMap) -> list[tuple[int, int, int]]:
    """(offset, start, end) of every offset that has pairs (the identity offset has none)."""
    return [(k, s, e) for k, (s, e) in enumerate(zip(kmap.bounds[:-1], kmap.bounds[1:])) if e > s]


def _max_pairs(kmap: KernelMap) -> int:
    return max((e - s for s, e in zip(kmap.bounds[:-1], kmap.bounds[1:])), default=0)


def _uses_csr(kmap: KernelMap) -> bool:
    """Whether products are summed by the map's CSR reductions or scattered offset by offset.

    A submanifold map serves every layer of its stage, forward and backward, so building its
    CSR once pays off; a strided map serves one layer, where building would cost more than the
    per-offset `index_add_` of each offset's products (still hot in cache) that it saves."""
    return kmap.identity_offset is not None


def _fast_forward(features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    """Per offset, gather its input rows into a cache-sized buffer and GEMM them into a product
    buffer; then sum the products onto their output sites: one atomic-free CSR product for
    shared (submanifold) maps, whose per-offset `index_add_`s dominated before, or per offset
    for single-use (strided) maps."""
    n_pairs = int(kmap.in_idx.shape[0])
    centre = kmap.identity_offset
    c_in, c_out = int(weight.shape[1]), int(weight.shape[2])
    if centre is not None:
        out = features @ weight[centre]
    else:
        out = features.new_zeros((int(kmap.out_coords.shape[0]), c_out))
    if n_pairs == 0:
        return out
    csr = _uses_csr(kmap)
    widest = _max_pairs(kmap)
    rows = _SCRATCH.get("rows", widest, c_in, features)
    products = _SCRATCH.get("products", n_pairs if csr else widest, c_out, features)
    for k, start, end in _offset_ranges(kmap):
        block = rows[: end - start]
        torch.index_select(features, 0, kmap.in_idx[start:end], out=block)
        dest = products[start:end] if csr else products[: end - start]
        torch.mm(block, weight[k], out=dest)
        if not csr:
            out.index_add_(0, kmap.out_idx[start:end], dest)
    if csr:
        out = torch.sparse.addmm(out, kmap.reduction("out", features.dtype), products)
    return out


def _fast_backward(
    features: Tensor, weight: Tensor, kmap: KernelMap, grad_out: Tensor, need_in: bool, need_w: bool
) -> tuple[Tensor | None, Tensor | None]:
    """One pass over the offsets: gather the offset's output gradients (and, for the weight
    gradient, its input rows again: cheaper than keeping every layer's gathered rows), then
    grad W_k = rows^T @ grad_k and the input-gradient products grad_k @ W_k^T, summed onto the
    input sites through the transposed map as in the forward (CSR by input site, or per offset)."""
    n_pairs = int(kmap.in_idx.shape[0])
    centre = kmap.identity_offset
    c_in, c_out = int(weight.shape[1]), int(weight.shape[2])
    grad_in = grad_w = None
    if need_in:
        grad_in = grad_out @ weight[centre].t() if centre is not None else features.new_zeros(features.shape)
    if need_w:
        grad_w = torch.zeros_like(weight)
        if centre is not None:
            torch.mm(features.t(), grad_out, out=grad_w[centre])
    if n_pairs == 0 or not (need_in or need_w):
        return grad_in, grad_w
    csr = _uses_csr(kmap)
    widest = _max_pairs(kmap)
    grad_rows = _SCRATCH.get("grad_rows", widest, c_out, features)
    rows = _SCRATCH.get("rows", widest, c_in, features) if grad_w is not None else None
    products = _SCRATCH.get("products", n_pairs if csr else widest, c_in, features) if grad_in is not None else None
    for k, start, end in _offset_ranges(kmap):
        g = grad_rows[: end - start]
        torch.index_select(grad_out, 0, kmap.out_idx[start:end], out=g)
        if grad_w is not None and rows is not None:
            r = rows[: end - start]
            torch.index_select(features, 0, kmap.in_idx[start:end], out=r)
            torch.mm(r.t(), g, out=grad_w[k])
        if grad_in is not None and products is not None:
            dest = products[start:end] if csr else products[: end - start]
            torch.mm(g, weight[k].t(), out=dest)
            if not csr:
                grad_in.index_add_(0, kmap.in_idx[start:end], dest)
    if grad_in is not None and products is not None and csr:
        grad_in = torch.sparse.addmm(grad_in, kmap.reduction("in", features.dtype), products)
    return grad_in, grad_w


class _SparseConvFunction(torch.autograd.Function):
    """Gather-GEMM-reduce forward with a hand-written backward (only inputs and weights saved)."""

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
        ctx.save_for_backward(features, weight)
        ctx.kmap = kmap  # type: ignore[attr-defined]
        return _fast_forward(features, weight, kmap)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad_out: Tensor
    ) -> tuple[Tensor | None, Tensor | None, None]:
        features, weight = ctx.saved_tensors  # type: ignore[attr-defined]
        need_in, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]  # type: ignore[attr-defined]
        grad_in, grad_w = _fast_backward(features, weight, ctx.kmap, grad_out.contiguous(), need_in, need_w)  # type: ignore[attr-defined]
        return grad_in, grad_w, None


def gather_gemm_scatter(features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    """(V_out, C_out) = sum over offsets k of scatter(out_idx_k, features[in_idx_k] @ weight[k]).

    Runs the fast path (`_fast_forward`, and `_SparseConvFunction`'s backward under autograd)
    unless a MAC counter watches, when it runs the plain per-offset loop that the counter sees.
    Both compute the same sums, in a different order (equal within float rounding).
    """
    if is_counting():
        return _gather_gemm_scatter(features, weight, kmap)
    needs_grad = torch.is_grad_enabled() and (features.requires_grad or weight.requires_grad)
    if needs_grad:
        out: Tensor = _SparseConvFunction.apply(features, weight, kmap)
        return out
    return _fast_forward(features, weight, kmap)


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
