"""Model-pruning baselines on the tiny preset, without training (one-shot `apply_knob`): zero
setting is the anchor, GFLOPs fall as the knob rises, the pruned model runs forward and backward,
Torch-Pruning keeps attention heads consistent, the L1 and global-γ criteria pick the right
channels, SPViT keeps exactly round(ρ·n) tokens, magnitude counts dense and non-zero MACs."""

from __future__ import annotations

import copy

import pytest
import torch
from _model_fixtures import TINY, synthetic_sample
from torch import nn

from mjpbench.measure.run import measure_model
from mjpbench.methods import METHODS
from mjpbench.methods import channel_pruning as cp
from mjpbench.methods import magnitude as mag
from mjpbench.methods.spvit import TokenPruningDeiT, ratio_loss, selector_layers
from mjpbench.model.batch import collate
from mjpbench.model.camera.deit import Attention
from mjpbench.model.mjp_model import MJPModel

MODEL_METHODS = ("weight", "filter", "structural", "learned", "magnitude")


@pytest.fixture(scope="module")
def anchor():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = MJPModel(TINY, "det").eval()
    # A trained anchor's BN scales differ; a fresh one's are all 1 (ties for slimming's threshold).
    gen = torch.Generator().manual_seed(1)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.weight.data = 0.1 + torch.rand(m.weight.shape, generator=gen)
    return model


@pytest.fixture(scope="module")
def batch():
    return collate([synthetic_sample(0)], TINY, with_targets=True)


def _apply(name, anchor, knob):
    return METHODS[name].apply_knob(copy.deepcopy(anchor), knob, None).model


def _gflops(model):
    return measure_model(TINY, "det", 0.0, model=model, loaded=[synthetic_sample(0)], latency=False, counter="torch").flops.gflops


def test_model_methods_are_registered_as_model_kind():
    for name in MODEL_METHODS:
        assert METHODS[name].kind == "model" and METHODS[name].summary
    assert list(METHODS)[0] == "mjp"


@pytest.mark.parametrize("name", MODEL_METHODS)
def test_zero_setting_leaves_outputs_unchanged(anchor, batch, name):
    with torch.no_grad():
        ref = anchor(batch, mode="off").tensors()
        out = _apply(name, anchor, 0.0)(batch, mode="off").tensors()
    assert all(torch.equal(a, b) for a, b in zip(ref, out))


@pytest.mark.parametrize("method", cp.METHODS)
def test_torch_pruning_at_ratio_zero_changes_nothing(anchor, batch, method):
    model = copy.deepcopy(anchor)
    cp.prune_now(model, method, 0.0)
    with torch.no_grad():
        ref = anchor(batch, mode="off").tensors()
        out = model(batch, mode="off").tensors()
    assert all(torch.equal(a, b) for a, b in zip(ref, out))


def test_gflops_fall_as_the_knob_rises(anchor):
    base = _gflops(anchor)
    for name in ("weight", "filter", "structural", "learned"):
        low, high = _gflops(_apply(name, anchor, 0.3)), _gflops(_apply(name, anchor, 0.6))
        assert base > low > high, name


@pytest.mark.parametrize("name", ["weight", "filter", "structural", "learned", "magnitude"])
def test_pruned_model_runs_forward_and_backward(anchor, batch, name):
    model = _apply(name, anchor, 0.5).train()
    out = model(batch, mode="off")
    loss = model.loss(out, batch)["loss"]
    if name == "learned":
        loss = loss + ratio_loss(model, out)
    loss.backward()
    grads = [p.grad for n, p in model.named_parameters() if not n.startswith("predictor.")]
    assert any(g is not None for g in grads)
    assert all(torch.isfinite(g).all() for g in grads if g is not None)
    with torch.no_grad():
        model.eval()
        assert model.predict(model(batch, mode="off"))[0][0].shape[-1] == 9


def test_structural_removes_heads_consistently(anchor, batch):
    model = _apply("structural", anchor, 0.5)
    attn = [m for m in model.camera_backbone.modules() if isinstance(m, Attention)]
    assert [a.num_heads for a in attn] == [1, 1]  # tiny: 2 heads, half go
    for a in attn:
        assert a.num_heads * a.head_dim * 3 == a.qkv.out_features
        assert a.proj.in_features == a.num_heads * a.head_dim
        assert a.proj.out_features == model.camera_backbone.dim == TINY.model.deit_dim  # embedding kept
    with torch.no_grad():
        tokens, _ = model.camera_backbone(batch.images.flatten(0, 1))
    assert tokens.shape[-1] == TINY.model.deit_dim
    # The head's prediction convs keep their channels; the fuser keeps its inputs.
    assert [m.out_channels for m in cp.prediction_convs(model.head)] == [m.out_channels for m in cp.prediction_convs(anchor.head)]
    assert model.fuser.net[0].in_channels == anchor.fuser.net[0].in_channels


def test_filter_pruning_removes_the_smallest_l1_filters(anchor):
    model = copy.deepcopy(anchor)
    conv = model.fuser.net[0]
    before = conv.out_channels  # Torch-Pruning edits the module in place
    with torch.no_grad():
        scale = torch.arange(1, conv.out_channels + 1, dtype=torch.float32)[torch.randperm(conv.out_channels, generator=torch.Generator().manual_seed(3))]
        conv.weight.copy_(conv.weight.sign() * scale[:, None, None, None])  # L1 ∝ scale, all distinct
    cp.prune_now(model, "filter", 0.25)
    kept = model.fuser.net[0].weight.abs().sum(dim=(1, 2, 3))
    expected = torch.sort(scale, descending=True).values[: model.fuser.net[0].out_channels]
    n_in = conv.weight[0].numel()
    assert torch.allclose(torch.sort(kept, descending=True).values, expected * n_in)
    assert model.fuser.net[0].out_channels == before - round(0.25 * before)


def test_slimming_uses_one_global_gamma_threshold(anchor):
    model = copy.deepcopy(anchor)
    tail = cp.DenseTail(model)
    before = {n: m.weight.detach().clone() for n, m in tail.named_modules() if isinstance(m, nn.BatchNorm2d)}
    cp.prune_now(model, "weight", 0.4)
    after = {n: m.weight.detach() for n, m in cp.DenseTail(model).named_modules() if isinstance(m, nn.BatchNorm2d)}
    ratios = {n: 1 - len(after[n]) / len(before[n]) for n in before}
    assert len({round(r, 3) for r in ratios.values()}) > 1  # not the same fraction per layer: global
    removed = sum(len(before[n]) - len(after[n]) for n in before)
    assert removed > 0
    # Per-layer ratios stay within the 90 % cap (no layer is emptied).
    assert all(len(after[n]) >= 1 for n in after)


def test_spvit_keeps_exactly_round_rho_n_tokens_per_stage(anchor, batch):
    model = _apply("learned", anchor, 0.5)
    backbone = model.camera_backbone
    assert isinstance(backbone, TokenPruningDeiT)
    assert selector_layers(12) == [3, 6, 9] and selector_layers(2) == [1]
    with torch.no_grad():
        model(batch, mode="off")
    n = backbone.num_tokens
    assert backbone.last_kept == [round(0.5 * n) / n]
    model.train()
    out = model(batch, mode="off")
    loss = ratio_loss(model, out)
    loss.backward()
    selector = backbone.selectors[str(backbone.stages[0])]
    assert selector.out[-1].bias.grad is not None and selector.out[-1].bias.grad.abs().sum() > 0


def test_magnitude_zeroes_exactly_the_fraction_and_counts_both_macs(anchor, batch):
    dense = _gflops(anchor)
    macs = mag.layer_macs(anchor, [batch])
    previous = 0.0
    for knob in (0.25, 0.5, 0.75):
        model = _apply("magnitude", anchor, knob)
        layers = mag.prunable_layers(model)
        zeros = sum(int((m.weight == 0).sum()) for m in layers.values())
        total = sum(m.weight.numel() for m in layers.values())
        assert zeros == round(knob * total)
        assert _gflops(model) == pytest.approx(dense)  # zeros save no dense compute
        saved = mag.zero_macs(model, macs)
        assert previous < saved < sum(macs.values())
        previous = saved


def test_layer_macs_hand_computed():
    torch.manual_seed(0)
    conv = nn.Conv2d(3, 4, 3, padding=1)
    out = conv(torch.zeros(1, 3, 5, 6))
    assert mag._layer_macs(conv, (torch.zeros(1, 3, 5, 6),), out) == 4 * 5 * 6 * 3 * 9
    lin = nn.Linear(7, 2)
    assert mag._layer_macs(lin, (torch.zeros(5, 7),), lin(torch.zeros(5, 7))) == 5 * 2 * 7
    up = nn.ConvTranspose2d(4, 2, 2, stride=2)
    x = torch.zeros(1, 4, 3, 3)
    assert mag._layer_macs(up, (x,), up(x)) == 4 * 9 * 2 * 4


def test_prunable_fraction_counts_only_the_pruned_parts():
    assert cp.prunable_fraction({"fuser": 1.0, "bev_encoder": 2.0, "sparse_encoder": 5.0, "other": 2.0}) == pytest.approx(0.3)


def test_group_lasso_gradient_scales_every_slice_of_a_channel_alike_transposed_conv_included():
    tp = pytest.importorskip("torch_pruning")
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.BatchNorm2d(4), nn.ReLU(), nn.ConvTranspose2d(4, 2, 2, stride=2))
    pruner = tp.pruner.GroupNormPruner(net, torch.randn(1, 3, 6, 6), importance=tp.importance.GroupMagnitudeImportance(p=2),
                                       pruning_ratio=0.5, ignored_layers=[net[3]], reg=0.1)
    for p in net.parameters():
        p.grad = torch.zeros_like(p)
    cp.group_lasso_gradient(pruner)
    conv, bn, up = net[0], net[1], net[3]
    # Per channel c: grad = reg * gamma_c * w on the conv's output c, the BN's c and the
    # transposed conv's *input* c (its dim 0); so grad / w agrees across all three.
    per_conv = (conv.weight.grad / conv.weight.detach()).flatten(1)
    per_up = (up.weight.grad / up.weight.detach()).flatten(1)
    gamma = per_conv[:, 0] / 0.1
    assert torch.allclose(per_conv, per_conv[:, :1].expand_as(per_conv), rtol=1e-4)
    assert torch.allclose(per_up, per_conv[:, :1].expand_as(per_up), rtol=1e-4)
    assert torch.allclose(bn.weight.grad / bn.weight.detach(), per_conv[:, 0], rtol=1e-4)
    assert float(gamma.min()) == pytest.approx(1.0) and float(gamma.max()) == pytest.approx(16.0)  # the strongest channel gets 1, the weakest α
