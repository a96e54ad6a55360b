"""SECOND sparse encoder: preset shapes, a dense conv3d reference, and soft keep == hard skip."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from mjpbench.errors import InputError
from mjpbench.model.lidar import (
    MeanVFE,
    SparseBasicBlock,
    SparseBatchNorm,
    SparseConv3d,
    SparseEncoder,
    SparseFeatures,
    SubMConv3d,
    voxelize,
)
from mjpbench.model.lidar.sparse_conv import SparseReLU, SparseSequential
from mjpbench.presets import PAPER, SMALL, ModelConfig


# A tiny encoder on a (41, 16, 16) grid: z shrinks 41 -> 21 -> 11 -> 5 -> 2 as in the small preset.
TINY_SHAPE = (41, 16, 16)
TINY_CHANNELS = ((4, 4, 6), (6, 6, 8), (8, 8, 8), (8, 8))


def tiny_encoder(seed: int = 0) -> SparseEncoder:
    torch.manual_seed(seed)
    enc = SparseEncoder(5, TINY_SHAPE, base_channels=4, output_channels=6, encoder_channels=TINY_CHANNELS)
    # Non-trivial BatchNorm state so eval mode is more than the identity.
    gen = torch.Generator().manual_seed(seed + 1)
    for m in enc.modules():
        if isinstance(m, SparseBatchNorm):
            m.running_mean.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
    return enc


def tiny_input(n: int, seed: int = 0, batch_size: int = 2) -> SparseFeatures:
    gen = torch.Generator().manual_seed(seed)
    z, y, x = 40, *TINY_SHAPE[1:]  # the voxel grid is one cell lower than the encoder's
    flat = torch.randperm(batch_size * z * y * x, generator=gen)[:n]
    b, rest = flat // (z * y * x), flat % (z * y * x)
    coords = torch.stack([b, rest // (y * x), (rest // x) % y, rest % x], 1)
    return SparseFeatures(torch.randn(n, 5, generator=gen), coords, (z, y, x), batch_size)


# ---- dense reference: the same network as masked dense conv3d ------------------------------------


def _dense_forward(module: nn.Module, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Evaluate a sparse module densely: x (B, C, Z, Y, X), mask (B, 1, Z, Y, X) of active sites."""
    if isinstance(module, SubMConv3d):
        k = module.kernel_size
        return F.conv3d(x, module.dense_weight(), padding=tuple(s // 2 for s in k)) * mask, mask
    if isinstance(module, SparseConv3d):
        y = F.conv3d(x, module.dense_weight(), stride=module.stride, padding=module.padding)
        reach = F.conv3d(mask, torch.ones(1, 1, *module.kernel_size), stride=module.stride, padding=module.padding)
        new_mask = (reach > 0).to(x.dtype)
        return y * new_mask, new_mask
    if isinstance(module, SparseBatchNorm):
        shape = (1, -1, 1, 1, 1)
        y = (x - module.running_mean.view(shape)) / torch.sqrt(module.running_var.view(shape) + module.eps)
        return (y * module.weight.view(shape) + module.bias.view(shape)) * mask, mask
    if isinstance(module, SparseReLU):
        return F.relu(x), mask
    if isinstance(module, SparseBasicBlock):
        out, _ = _dense_forward(module.conv1, x, mask)
        out, _ = _dense_forward(module.bn1, out, mask)
        out = F.relu(out)
        out, _ = _dense_forward(module.conv2, out, mask)
        out, _ = _dense_forward(module.bn2, out, mask)
        return F.relu(out + x), mask
    if isinstance(module, SparseSequential):
        for child in module:
            x, mask = _dense_forward(child, x, mask)
        return x, mask
    raise TypeError(type(module))


def dense_reference(enc: SparseEncoder, sparse: SparseFeatures) -> torch.Tensor:
    on_grid = SparseFeatures(sparse.features, sparse.coords, enc.sparse_shape, sparse.batch_size)
    x = on_grid.dense()
    mask = on_grid.with_features(torch.ones(len(on_grid), 1)).dense()
    for part in (enc.conv_input, enc.encoder_layers, enc.conv_out):
        x, mask = _dense_forward(part, x, mask)
    b, c, d, h, w = x.shape
    return x.reshape(b, c * d, h, w)  # mmdet3d's (N, C * D, H, W)


def test_tiny_encoder_shapes():
    enc = tiny_encoder()
    assert enc.output_shape == (2, 2, 2)
    assert enc.out_channels == 12
    out = enc.eval()(tiny_input(200))
    assert out.shape == (2, 12, 2, 2)


def test_encoder_equals_dense_conv3d_reference_in_eval_mode():
    enc = tiny_encoder().eval()
    sparse = tiny_input(300, seed=1)
    with torch.no_grad():
        out = enc(sparse)
        ref = dense_reference(enc, sparse)
    assert out.abs().sum() > 0
    assert torch.allclose(out, ref, atol=1e-5)


def test_bev_layout_rows_are_y_columns_are_x():
    """One voxel far along +x, near y = 0: only BEV columns near x_max and rows near y_min light up."""
    enc = tiny_encoder().eval()
    for m in enc.modules():
        if isinstance(m, (SubMConv3d, SparseConv3d)):
            m.weight.data.abs_()  # positive weights: the voxel's footprint is all positive
        if isinstance(m, SparseBatchNorm):
            m.running_mean.zero_()
            m.bias.data.zero_()
    coords = torch.tensor([[0, 20, 0, 15]])  # z, y = 0, x = 15 (the last column)
    sparse = SparseFeatures(torch.ones(1, 5), coords, (40, 16, 16), 1)
    with torch.no_grad():
        out = enc(sparse)
    active = out.abs().sum(1)[0] > 0  # (H, W)
    assert active.nonzero().tolist() == [[0, 1]]


def test_small_preset_encoder_output_is_bev_size():
    enc = SparseEncoder.from_config(SMALL.model)
    assert enc.sparse_shape == (41, 512, 512)
    assert enc.output_shape == (2, 64, 64)
    assert enc.out_channels == 128
    gen = torch.Generator().manual_seed(0)
    points = synthetic_points(1500, gen)
    voxels = voxelize([points], SMALL.model.point_range, SMALL.model.voxel_size, SMALL.model.max_points_per_voxel)
    with torch.no_grad():
        out = enc.eval()(MeanVFE()(voxels))
    assert out.shape == (1, 128, 64, 64)
    assert torch.isfinite(out).all()


def test_paper_preset_encoder_geometry():
    enc = SparseEncoder.from_config(PAPER.model)
    assert enc.sparse_shape == (81, 1024, 1024)
    assert enc.output_shape == (4, 128, 128)
    assert enc.out_channels == 512
    # BEVFusion's layout: conv_input + 4 stages (2 basic blocks each, strided conv closing 1..3) + conv_out.
    convs = enc.sparse_convs()
    assert len(convs) == 1 + 3 * 5 + 4 + 1
    strided = [(c.in_channels, c.out_channels, c.padding) for c in convs if isinstance(c, SparseConv3d)]
    assert strided == [(16, 32, (1, 1, 1)), (32, 64, (1, 1, 1)), (64, 128, (0, 1, 1)), (128, 128, (0, 0, 0))]


def test_bad_configs_raise_input_error():
    from dataclasses import replace

    with pytest.raises(InputError, match="^model.bev_size:"):
        SparseEncoder.from_config(replace(SMALL.model, bev_size=(128, 128)))
    with pytest.raises(InputError, match="^model.sparse_channels:"):
        SparseEncoder.from_config(replace(SMALL.model, sparse_channels=((8, 8, 16), (16, 32))))
    with pytest.raises(InputError, match="residual block"):
        widths = ((8, 12, 16), (16, 16, 32), (32, 32, 64), (64, 64))
        SparseEncoder.from_config(replace(SMALL.model, sparse_channels=widths))
    assert isinstance(ModelConfig(), ModelConfig)


# ---- soft keep weights == hard removal -----------------------------------------------------------


def synthetic_points(n: int, gen: torch.Generator) -> torch.Tensor:
    """A ground plane with a few box-shaped objects, in the LiDAR frame (x, y, z, intensity, ring)."""
    ground = torch.rand(n, 5, generator=gen)
    ground[:, :2] = ground[:, :2] * 60 - 30
    ground[:, 2] = -1.8 + 0.05 * torch.randn(n, generator=gen)
    objects = []
    for cx, cy in ((5.0, 3.0), (-12.0, 8.0), (20.0, -6.0)):
        box = torch.rand(n // 6, 5, generator=gen)
        box[:, 0] = cx + box[:, 0] * 4.0
        box[:, 1] = cy + box[:, 1] * 1.8
        box[:, 2] = -1.8 + box[:, 2] * 1.6
        objects.append(box)
    points = torch.cat([ground, *objects])
    return points[torch.randperm(len(points), generator=gen)]


def _pair(mode: str, seed: int) -> tuple[SparseEncoder, SparseEncoder]:
    # float64 so that outputs and parameter gradients can be compared tightly after many layers.
    enc = tiny_encoder(seed).double()
    enc.train(mode == "train")
    return enc, copy.deepcopy(enc)


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_soft_keep_equals_hard_skip_tiny(mode):
    soft_enc, hard_enc = _pair(mode, seed=3)
    sparse = tiny_input(400, seed=4)
    sparse = sparse.with_features(sparse.features.double())
    keep = torch.rand(400, generator=torch.Generator().manual_seed(5)) > 0.5
    w = keep.double()
    soft_in = SparseFeatures(sparse.features * w[:, None], sparse.coords, sparse.spatial_shape, 2, weight=w)
    hard_in = SparseFeatures(sparse.features[keep], sparse.coords[keep], sparse.spatial_shape, 2)
    soft, hard = soft_enc(soft_in), hard_enc(hard_in)
    assert hard.abs().sum() > 0
    assert torch.allclose(soft, hard, atol=1e-5)
    (soft.square().sum()).backward()
    (hard.square().sum()).backward()
    for (name, p_soft), p_hard in zip(soft_enc.named_parameters(), hard_enc.parameters()):
        assert torch.allclose(p_soft.grad, p_hard.grad, atol=1e-8, rtol=1e-6), name
    if mode == "train":
        for b_soft, b_hard in zip(soft_enc.buffers(), hard_enc.buffers()):
            assert torch.allclose(b_soft.double(), b_hard.double(), atol=1e-10)


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_soft_keep_equals_hard_skip_small_preset_from_points(mode):
    # float64, so that "equal" can mean 1e-5 absolute through 21 layers of training-mode BN
    # (in float32 the two paths differ by float round-off, ~2e-6 relative).
    cfg = SMALL.model
    gen = torch.Generator().manual_seed(11)
    clouds = [synthetic_points(1200, gen).double(), synthetic_points(900, gen).double()]
    voxels = voxelize(clouds, cfg.point_range, cfg.voxel_size, cfg.max_points_per_voxel)
    keep = torch.rand(len(voxels), generator=gen) > 0.5
    torch.manual_seed(0)
    soft_enc = SparseEncoder.from_config(cfg).double().train(mode == "train")
    hard_enc = copy.deepcopy(soft_enc)
    vfe = MeanVFE()

    # Straight-through keep weights: binary forward, gradient to the soft scores.
    scores = torch.rand(len(voxels), generator=gen, dtype=torch.float64).requires_grad_(True)
    hard_keep = keep.double()
    weight = hard_keep + scores - scores.detach()
    soft = soft_enc(vfe(voxels, keep_weight=weight))
    hard = hard_enc(vfe(voxels.select(keep)))
    assert soft.shape == hard.shape == (2, 128, 64, 64)
    assert torch.allclose(soft, hard, atol=1e-5)
    soft.square().mean().backward()
    assert scores.grad is not None and int((scores.grad != 0).sum()) > 0


def test_all_ones_keep_weight_equals_no_pruning():
    enc = tiny_encoder(7).eval()
    sparse = tiny_input(300, seed=8)
    ones = SparseFeatures(sparse.features, sparse.coords, sparse.spatial_shape, 2, weight=torch.ones(300))
    with torch.no_grad():
        assert torch.allclose(enc(ones), enc(sparse), atol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_forward_backward_and_soft_path_match_cpu():
    cpu_enc = tiny_encoder(9).double().train()
    cuda_enc = copy.deepcopy(cpu_enc).cuda()
    sparse = tiny_input(400, seed=10)
    keep = torch.rand(400, generator=torch.Generator().manual_seed(11)) > 0.5
    w = keep.double()
    feats = sparse.features.double() * w[:, None]
    cpu_out = cpu_enc(SparseFeatures(feats, sparse.coords, sparse.spatial_shape, 2, weight=w))
    cuda_out = cuda_enc(SparseFeatures(feats.cuda(), sparse.coords.cuda(), sparse.spatial_shape, 2, weight=w.cuda()))
    assert torch.allclose(cuda_out.cpu(), cpu_out, atol=1e-8)
    cpu_out.square().sum().backward()
    cuda_out.square().sum().backward()
    for p_cpu, p_cuda in zip(cpu_enc.parameters(), cuda_enc.parameters()):
        assert torch.allclose(p_cuda.grad.cpu(), p_cpu.grad, atol=1e-8, rtol=1e-6)
    # Voxelization on the device gives the same voxels as on the CPU.
    gen = torch.Generator().manual_seed(12)
    points = synthetic_points(800, gen)
    cfg = SMALL.model
    on_cpu = voxelize([points], cfg.point_range, cfg.voxel_size, cfg.max_points_per_voxel)
    on_cuda = voxelize([points.cuda()], cfg.point_range, cfg.voxel_size, cfg.max_points_per_voxel)
    assert torch.equal(on_cuda.coords.cpu(), on_cpu.coords)
    assert torch.equal(on_cuda.features.cpu(), on_cpu.features)
    assert torch.equal(on_cuda.point_to_voxel.cpu(), on_cpu.point_to_voxel)


@pytest.mark.parametrize("grad", [False, True])
def test_torch_flop_counter_sees_exactly_the_pair_macs(grad):
    from torch.utils.flop_counter import FlopCounterMode

    enc = tiny_encoder().eval()
    sparse = tiny_input(300)
    with torch.set_grad_enabled(grad), FlopCounterMode(display=False) as counter:
        enc(sparse)
    # BN, ReLU and the VFE cost no counted FLOPs; every GEMM is a sparse-conv pair GEMM (2 FLOPs/MAC).
    assert enc.last_macs > 0
    assert counter.get_total_flops() == 2 * enc.last_macs
    assert enc.last_macs == sum(
        c.last_num_pairs * c.in_channels * c.out_channels for c in enc.sparse_convs()
    )
