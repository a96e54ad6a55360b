"""Sparse conv: kernel maps vs brute force, outputs and gradients vs dense conv3d, caching, MACs, masked BN."""

from __future__ import annotations

import itertools

import pytest
import torch
import torch.nn.functional as F

from mjpbench.model.lidar import (
    SparseBatchNorm,
    SparseConv3d,
    SparseFeatures,
    SubMConv3d,
    build_strided_map,
    build_submanifold_map,
)


SHAPE = (5, 6, 7)  # (Z, Y, X)


def random_sites(n: int, shape=SHAPE, batch_size: int = 2, seed: int = 0) -> torch.Tensor:
    """n distinct random [b, z, y, x] sites."""
    gen = torch.Generator().manual_seed(seed)
    z, y, x = shape
    flat = torch.randperm(batch_size * z * y * x, generator=gen)[:n]
    b, rest = flat // (z * y * x), flat % (z * y * x)
    return torch.stack([b, rest // (y * x), (rest // x) % y, rest % x], 1)


def random_sparse(n: int, channels: int, shape=SHAPE, seed: int = 0) -> SparseFeatures:
    gen = torch.Generator().manual_seed(seed + 100)
    coords = random_sites(n, shape, seed=seed)
    return SparseFeatures(torch.randn(n, channels, generator=gen, dtype=torch.float64), coords, shape, 2)


def map_triples(kmap) -> set[tuple[int, int, int]]:
    """{(offset, input, output)} of a kernel map, identity offset expanded."""
    out = set()
    for k in range(kmap.num_offsets):
        s, e = kmap.bounds[k], kmap.bounds[k + 1]
        out |= {(k, i, o) for i, o in zip(kmap.in_idx[s:e].tolist(), kmap.out_idx[s:e].tolist())}
    if kmap.identity_offset is not None:
        out |= {(kmap.identity_offset, i, i) for i in range(len(kmap.in_coords))}
    return out


def test_submanifold_map_matches_brute_force():
    coords = random_sites(60)
    kmap = build_submanifold_map(coords, SHAPE, 3)
    where = {tuple(c): i for i, c in enumerate(coords.tolist())}
    expected = set()
    for o, (b, z, y, x) in enumerate(coords.tolist()):
        for k, (dz, dy, dx) in enumerate(itertools.product((-1, 0, 1), repeat=3)):
            i = where.get((b, z + dz, y + dy, x + dx))
            if i is not None:
                expected.add((k, i, o))
    assert map_triples(kmap) == expected
    assert kmap.out_coords is coords
    assert kmap.num_pairs == len(expected)
    assert sum(kmap.pair_counts) == len(expected) and kmap.pair_counts[13] == 60


@pytest.mark.parametrize(
    ("kernel", "stride", "padding"),
    [((3, 3, 3), (2, 2, 2), (1, 1, 1)), ((3, 3, 3), (2, 2, 2), (0, 1, 1)), ((3, 1, 1), (2, 1, 1), (0, 0, 0))],
)
def test_strided_map_matches_brute_force(kernel, stride, padding):
    coords = random_sites(50)
    kmap = build_strided_map(coords, SHAPE, kernel, stride, padding)
    out_shape = tuple((n + 2 * p - k) // s + 1 for n, k, s, p in zip(SHAPE, kernel, stride, padding))
    assert kmap.out_shape == out_shape
    reached: dict[tuple[int, ...], list[tuple[int, int]]] = {}
    for i, (b, *c) in enumerate(coords.tolist()):
        for k, koff in enumerate(itertools.product(*(range(n) for n in kernel))):
            num = [c[a] + padding[a] - koff[a] for a in range(3)]
            if all(v >= 0 and v % stride[a] == 0 and v // stride[a] < out_shape[a] for a, v in enumerate(num)):
                o = (b, *(v // stride[a] for a, v in enumerate(num)))
                reached.setdefault(o, []).append((k, i))
    sites = sorted(reached)  # output sites come sorted by (b, z, y, x)
    assert kmap.out_coords.tolist() == [list(s) for s in sites]
    expected = {(k, i, o) for o, s in enumerate(sites) for k, i in reached[s]}
    assert map_triples(kmap) == expected


def dense_of(x: SparseFeatures, features: torch.Tensor | None = None) -> torch.Tensor:
    return x.with_features(x.features if features is None else features).dense()


def gather_at(dense: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    b, z, y, x = coords.unbind(1)
    return dense[b, :, z, y, x]


def test_submanifold_conv_equals_dense_conv3d_at_active_sites():
    x = random_sparse(70, 3)
    conv = SubMConv3d(3, 4, 3).double()
    out = conv(x)
    ref = F.conv3d(dense_of(x), conv.dense_weight(), padding=1)
    assert out.coords is x.coords
    assert torch.allclose(out.features, gather_at(ref, x.coords), atol=1e-5)
    with_bias = SubMConv3d(3, 4, 3, bias=True).double()
    ref = F.conv3d(dense_of(x), with_bias.dense_weight(), with_bias.bias, padding=1)
    assert torch.allclose(with_bias(x).features, gather_at(ref, x.coords), atol=1e-5)


@pytest.mark.parametrize(
    ("kernel", "stride", "padding"),
    [(3, 2, 1), (3, 2, (0, 1, 1)), ((3, 1, 1), (2, 1, 1), 0)],
)
def test_strided_conv_equals_dense_conv3d_everywhere(kernel, stride, padding):
    x = random_sparse(70, 3)
    conv = SparseConv3d(3, 5, kernel, stride=stride, padding=padding).double()
    out = conv(x)
    ref = F.conv3d(dense_of(x), conv.dense_weight(), stride=conv.stride, padding=conv.padding)
    assert out.spatial_shape == tuple(ref.shape[2:])
    # No bias: outside the output sites the dense result is exactly zero, so compare whole grids.
    assert torch.allclose(out.dense(), ref, atol=1e-5)


@pytest.mark.parametrize("strided", [False, True])
def test_backward_matches_dense_conv3d_gradients(strided):
    x = random_sparse(60, 3, seed=1)
    conv = (SparseConv3d(3, 4, 3, stride=2, padding=1) if strided else SubMConv3d(3, 4, 3, bias=True)).double()
    feats = x.features.clone().requires_grad_(True)
    out = conv(x.with_features(feats))
    probe = torch.randn(out.features.shape, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    (out.features * probe).sum().backward()

    feats_ref = x.features.clone().requires_grad_(True)
    weight_ref = conv.dense_weight().detach().clone().requires_grad_(True)
    bias_ref = conv.bias.detach().clone().requires_grad_(True) if conv.bias is not None else None
    stride, padding = (2, 1) if strided else (1, 1)
    ref = F.conv3d(dense_of(x, feats_ref), weight_ref, bias_ref, stride=stride, padding=padding)
    (gather_at(ref, out.coords) * probe).sum().backward()
    assert torch.allclose(feats.grad, feats_ref.grad, atol=1e-6)
    kz, ky, kx = conv.kernel_size
    dense_grad = conv.weight.grad.view(kz, ky, kx, 3, 4).permute(4, 3, 0, 1, 2)
    assert torch.allclose(dense_grad, weight_ref.grad, atol=1e-6)
    if bias_ref is not None:
        assert torch.allclose(conv.bias.grad, bias_ref.grad, atol=1e-6)


def test_gradcheck_through_features_and_weights():
    x = random_sparse(25, 2, shape=(3, 4, 4), seed=2)
    gen = torch.Generator().manual_seed(8)
    w1 = torch.randn(27, 2, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    w2 = torch.randn(27, 2, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    feats = x.features.clone().requires_grad_(True)

    def two_layers(f, a, b):
        y = _functional_conv(x, f, a, sub=True)
        # Multiplying by an input column makes the second layer's input depend on f twice.
        return _functional_conv(y, y.features * f[:, :1], b, sub=False).features

    assert torch.autograd.gradcheck(two_layers, (feats, w1, w2))


def _functional_conv(x, feats, weight, sub):
    """A conv whose weight is an input (for gradcheck), through the same map and kernel."""
    from mjpbench.model.lidar.sparse_conv import gather_gemm_scatter

    if sub:
        kmap = build_submanifold_map(x.coords, x.spatial_shape, 3)
    else:
        kmap = build_strided_map(x.coords, x.spatial_shape, (3, 3, 3), (2, 2, 2), (1, 1, 1))
    out = gather_gemm_scatter(feats, weight, kmap)
    return SparseFeatures(out, kmap.out_coords, kmap.out_shape, x.batch_size)


def test_pairs_and_macs_of_a_hand_built_case():
    # Two neighbouring sites along x: each sees itself (centre) and the other (one offset each way).
    coords = torch.tensor([[0, 1, 1, 1], [0, 1, 1, 2]])
    x = SparseFeatures(torch.ones(2, 3), coords, (3, 3, 4), 1)
    conv = SubMConv3d(3, 5, 3)
    conv(x)
    assert conv.last_num_pairs == 4
    assert conv.last_macs == 4 * 3 * 5
    # Strided k3 s2 p1 on a (3, 3, 4) grid -> (2, 2, 2). Input c reaches o = (c + 1 - k) / 2 for
    # k in 0..2: z=1 -> {0, 1}, y=1 -> {0, 1}, x=1 -> {0, 1}, x=2 -> {1}; so the first site
    # reaches 8 outputs and the second 4: 12 pairs onto 8 output sites.
    down = SparseConv3d(3, 2, 3, stride=2, padding=1)
    out = down(x)
    assert out.spatial_shape == (2, 2, 2)
    assert len(out) == 8
    assert down.last_num_pairs == 12 and down.last_macs == 12 * 3 * 2


def test_fvcore_counts_exactly_the_pair_macs():
    fvcore = pytest.importorskip("fvcore.nn")
    x = random_sparse(80, 4)

    class Net(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.subm = SubMConv3d(4, 6, 3, indice_key="a")
            self.down = SparseConv3d(6, 8, 3, stride=2, padding=1)

        def forward(self, feats: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
            y = self.subm(SparseFeatures(feats, coords, SHAPE, 2))
            return self.down(y).features

    net = Net().double()
    counter = fvcore.FlopCountAnalysis(net, (x.features, x.coords))
    counter.unsupported_ops_warnings(False).uncalled_modules_warnings(False)
    total = counter.total()
    assert net.subm.last_macs > 0 and net.down.last_macs > 0
    assert total == net.subm.last_macs + net.down.last_macs


def test_kernel_maps_are_cached_per_indice_key():
    x = random_sparse(40, 2)
    a, b = SubMConv3d(2, 2, 3, indice_key="s1").double(), SubMConv3d(2, 2, 3, indice_key="s1").double()
    a(x)
    first = x.kernel_maps["s1"]
    y = b(a(x))
    assert x.kernel_maps["s1"] is first and y.kernel_maps is x.kernel_maps
    with pytest.raises(RuntimeError, match="different kind"):
        SparseConv3d(2, 2, 3, indice_key="s1").double()(x)
    with pytest.raises(RuntimeError, match="different sites"):
        b(SparseConv3d(2, 2, 3, indice_key="d1").double()(x))


def test_soft_weight_zero_site_is_the_same_as_removal():
    x = random_sparse(60, 3, seed=4)
    keep = torch.rand(60, generator=torch.Generator().manual_seed(9)) > 0.4
    w = keep.double()
    subm, down = SubMConv3d(3, 4, 3).double(), SparseConv3d(4, 2, 3, stride=2, padding=1).double()
    soft = down(subm(SparseFeatures(x.features * w[:, None], x.coords, SHAPE, 2, weight=w)))
    hard = down(subm(SparseFeatures(x.features[keep], x.coords[keep], SHAPE, 2)))
    # Output sites reached only by dropped inputs exist in the soft path with weight 0 and zero features.
    assert set(map(tuple, hard.coords.tolist())) == {
        tuple(c) for c, wt in zip(soft.coords.tolist(), soft.weight.tolist()) if wt == 1.0
    }
    assert torch.allclose(soft.dense(), hard.dense(), atol=1e-10)


def test_batchnorm_training_stats_are_weighted_by_site_weights():
    gen = torch.Generator().manual_seed(0)
    feats = torch.randn(50, 3, generator=gen) * 2 + 1
    keep = torch.arange(50) % 3 != 0
    coords = random_sites(50)
    bn_soft, bn_hard = SparseBatchNorm(3, momentum=0.3), SparseBatchNorm(3, momentum=0.3)
    for bn in (bn_soft, bn_hard):
        torch.nn.init.uniform_(bn.weight, 0.5, 1.5)
        torch.nn.init.uniform_(bn.bias, -1.0, 1.0)
    bn_hard.load_state_dict(bn_soft.state_dict())
    w = keep.float()
    soft = bn_soft(SparseFeatures(feats * w[:, None], coords, SHAPE, 2, weight=w))
    hard = bn_hard(SparseFeatures(feats[keep], coords[keep], SHAPE, 2))
    assert torch.allclose(soft.features[keep], hard.features, atol=1e-5)
    assert torch.equal(soft.features[~keep], torch.zeros(int((~keep).sum()), 3))
    assert torch.allclose(bn_soft.running_mean, bn_hard.running_mean, atol=1e-6)
    assert torch.allclose(bn_soft.running_var, bn_hard.running_var, atol=1e-6)
    # The hard path is torch's BatchNorm1d on the kept rows.
    kept = feats[keep]
    expected_mean = 0.3 * kept.mean(0)
    assert torch.allclose(bn_hard.running_mean, expected_mean, atol=1e-6)
    assert torch.allclose(bn_hard.running_var, 0.7 + 0.3 * kept.var(0, unbiased=True), atol=1e-5)
    bn_soft.eval()
    soft_eval = bn_soft(SparseFeatures(feats * w[:, None], coords, SHAPE, 2, weight=w))
    normalised = (feats - bn_soft.running_mean) / torch.sqrt(bn_soft.running_var + bn_soft.eps)
    eval_ref = normalised * bn_soft.weight + bn_soft.bias
    assert torch.allclose(soft_eval.features, eval_ref * w[:, None], atol=1e-5)


def test_dense_places_features_at_batch_z_y_x():
    coords = torch.tensor([[0, 1, 2, 3], [1, 0, 0, 4]])
    x = SparseFeatures(torch.tensor([[1.0, 2.0], [3.0, 4.0]]), coords, (2, 3, 5), 2)
    d = x.dense()
    assert d.shape == (2, 2, 2, 3, 5)
    assert d[0, :, 1, 2, 3].tolist() == [1.0, 2.0]
    assert d[1, :, 0, 0, 4].tolist() == [3.0, 4.0]
    assert float(d.abs().sum()) == 10.0


def test_channel_mismatch_and_even_kernel_raise():
    x = random_sparse(10, 3)
    with pytest.raises(ValueError, match="input channels"):
        SubMConv3d(4, 2)(x)
    with pytest.raises(ValueError, match="odd"):
        SubMConv3d(3, 2, 2)


# --- the fast path (per-offset GEMMs into a product buffer, CSR reductions) -----------------------


def _plain_reference(features, weight, kmap):
    """Today's textbook loop (index_select / mm / index_add_) differentiated by autograd."""
    from mjpbench.model.lidar.sparse_conv import _gather_gemm_scatter

    return _gather_gemm_scatter(features, weight, kmap)


@pytest.mark.parametrize("strided", [False, True])
def test_fast_path_matches_the_plain_loop_in_float32_forward_and_backward(strided):
    from mjpbench.model.lidar.sparse_conv import _SparseConvFunction

    shape = (9, 20, 20)
    x = random_sparse(900, 16, shape=shape, seed=4)
    coords = x.coords
    kmap = (
        build_strided_map(coords, shape, (3, 3, 3), (2, 2, 2), (1, 1, 1))
        if strided
        else build_submanifold_map(coords, shape, 3)
    )
    gen = torch.Generator().manual_seed(9)
    feats = x.features.float()
    weight = torch.randn(27, 16, 24, generator=gen)
    probe = torch.randn(int(kmap.out_coords.shape[0]), 24, generator=gen)

    f1, w1 = feats.clone().requires_grad_(True), weight.clone().requires_grad_(True)
    (_SparseConvFunction.apply(f1, w1, kmap) * probe).sum().backward()
    f2, w2 = feats.clone().requires_grad_(True), weight.clone().requires_grad_(True)
    reference = _plain_reference(f2, w2, kmap)
    (reference * probe).sum().backward()

    with torch.no_grad():
        fast = _SparseConvFunction.apply(feats, weight, kmap)
    torch.testing.assert_close(fast, reference.detach(), rtol=1e-5, atol=1e-5)
    for got, want in ((f1.grad, f2.grad), (w1.grad, w2.grad)):
        assert float((got - want).abs().max() / want.abs().max()) < 1e-5


def test_dense_lookup_and_binary_search_build_the_same_map(monkeypatch):
    import mjpbench.model.lidar.sparse_conv as sc

    coords = random_sites(150, shape=(6, 9, 11), seed=3)
    dense = build_submanifold_map(coords, (6, 9, 11), 3)
    monkeypatch.setattr(sc, "DENSE_LOOKUP_MAX_CELLS", 0)
    searched = build_submanifold_map(coords, (6, 9, 11), 3)
    assert dense.bounds == searched.bounds
    assert torch.equal(dense.in_idx, searched.in_idx) and torch.equal(dense.out_idx, searched.out_idx)


def test_dense_lookup_table_is_left_empty_after_a_build():
    import mjpbench.model.lidar.sparse_conv as sc

    build_submanifold_map(random_sites(80, seed=6), SHAPE, 3)
    for table in sc._DENSE_LOOKUP._tables.values():
        assert bool((table == -1).all())


@pytest.mark.parametrize("side", ["out", "in"])
def test_reductions_sum_each_pair_onto_its_site(side):
    coords = random_sites(70, seed=7)
    for kmap in (build_submanifold_map(coords, SHAPE, 3), build_strided_map(coords, SHAPE, (3, 3, 3), (2, 2, 2), (1, 1, 1))):
        sites = kmap.out_idx if side == "out" else kmap.in_idx
        n_sites = int((kmap.out_coords if side == "out" else kmap.in_coords).shape[0])
        expected = torch.zeros(n_sites, int(sites.shape[0]), dtype=torch.float64)
        expected[sites, torch.arange(int(sites.shape[0]))] = 1.0
        got = kmap.reduction(side, torch.float64).to_dense()
        assert torch.equal(got, expected)
        # rows list their pairs in increasing offset (the summation order is fixed)
        csr = kmap.reduction(side, torch.float64)
        crow, col = csr.crow_indices().tolist(), csr.col_indices().tolist()
        offset_of = torch.bucketize(torch.tensor(col), torch.tensor(kmap.bounds[1:]), right=True).tolist()
        for r in range(n_sites):
            row_offsets = offset_of[crow[r] : crow[r + 1]]
            assert row_offsets == sorted(row_offsets)
