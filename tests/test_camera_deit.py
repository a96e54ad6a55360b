"""DeiT with token keep masks: hard removal == soft policy path, no-mask == all-ones, gradients."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from mjpbench.errors import InputError
from mjpbench.model.camera.deit import Attention, DeiT, explicit_attention, policy_softmax

# A tiny config: 64x32 input, patch 16 -> a 2x4 grid of 8 tokens per image.
IMAGE = (64, 32)


def _model(hard_layout: str = "auto") -> DeiT:
    torch.manual_seed(0)
    return DeiT(IMAGE, patch_size=16, dim=32, depth=2, num_heads=2, hard_layout=hard_layout).eval()  # type: ignore[arg-type]


def _inputs() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    images = torch.randn(4, 3, 32, 64, generator=g)
    keep = torch.tensor(
        [
            [1, 0, 1, 1, 0, 0, 1, 0],
            [0, 0, 0, 0, 0, 0, 0, 0],  # everything dropped: only the CLS token runs
            [1, 1, 1, 1, 1, 1, 1, 1],
            [0, 0, 0, 1, 0, 0, 0, 0],
        ],
        dtype=torch.bool,
    )
    return images, keep


def test_token_grid_and_output_shape() -> None:
    model = _model()
    images, _ = _inputs()
    tokens, grid = model(images)
    assert grid == (2, 4) and model.num_tokens == 8
    assert tokens.shape == (4, 8, 32)


@pytest.mark.parametrize("hard_layout", ["padded", "packed", "auto"])
def test_hard_equals_soft_for_binary_masks(hard_layout: str) -> None:
    model = _model(hard_layout)
    images, keep = _inputs()
    with torch.no_grad():
        hard, _ = model(images, keep, hard=True)
        soft, _ = model(images, keep.float(), hard=False)
    assert torch.allclose(hard[keep], soft[keep], atol=1e-5)
    assert bool((hard[~keep] == 0).all()) and bool((soft[~keep] == 0).all())


def test_padded_and_packed_layouts_agree() -> None:
    images, keep = _inputs()
    with torch.no_grad():
        padded, _ = _model("padded")(images, keep)
        packed, _ = _model("packed")(images, keep)
        uniform = keep.clone()
        uniform[:] = keep[0]  # equal counts: no padding, no loop
        same_a, _ = _model("padded")(images, uniform)
        same_b, _ = _model("packed")(images, uniform)
    assert torch.allclose(padded, packed, atol=1e-5)
    assert torch.allclose(same_a, same_b, atol=1e-5)


def test_no_mask_equals_all_ones_in_both_paths() -> None:
    model = _model()
    images, _ = _inputs()
    ones = torch.ones(4, 8)
    with torch.no_grad():
        plain, _ = model(images)
        hard, _ = model(images, ones.bool(), hard=True)
        soft, _ = model(images, ones, hard=False)
    assert torch.allclose(plain, hard, atol=1e-5)
    assert torch.allclose(plain, soft, atol=1e-5)


def test_dropped_patches_never_reach_kept_outputs() -> None:
    # Changing the pixels of a dropped patch must not change anything: the hard path never reads it.
    model = _model()
    images, keep = _inputs()
    changed = images.clone()
    changed[0, :, 0:16, 16:32] = 100.0  # image 0, token (0, 1) is dropped
    with torch.no_grad():
        before, _ = model(images, keep)
        after, _ = model(changed, keep)
        dense_before, _ = model(images)
        dense_after, _ = model(changed)
    assert torch.equal(before, after)
    assert not torch.allclose(dense_before[0], dense_after[0])  # unpruned, it does matter


def test_gradients_reach_the_keep_weights() -> None:
    model = _model()
    images, keep = _inputs()
    weights = keep.float().requires_grad_(True)
    tokens, _ = model(images, weights, hard=False)
    (tokens * torch.randn_like(tokens)).sum().backward()
    assert weights.grad is not None
    # Kept and dropped tokens both get a gradient (dropped ones through their would-be key weight).
    assert bool((weights.grad[0] != 0).all())


def test_hard_path_compute_falls_with_kept_tokens() -> None:
    model = _model()
    images, _ = _inputs()
    half = torch.zeros(4, 8, dtype=torch.bool)
    half[:, ::2] = True

    def flops(keep: torch.Tensor | None) -> int:
        # Explicit attention so the counter sees the attention matmuls too.
        with explicit_attention(model), FlopCounterMode(display=False) as counter, torch.no_grad():
            model(images, keep)
        return counter.get_total_flops()

    full, pruned = flops(None), flops(half)
    # Patch embedding scales with 4/8 patches, QKV / MLP with 5/9 rows (CLS + 4 of 8), attention
    # with (5/9)^2.
    assert 0.3 * full < pruned < (5 / 9) * full


def test_explicit_attention_is_the_same_computation_as_fused() -> None:
    model = _model()
    images, keep = _inputs()
    with torch.no_grad():
        fused, _ = model(images, keep)
        with explicit_attention(model):
            assert not any(m.fused for m in model.modules() if isinstance(m, Attention))
            explicit, _ = model(images, keep)
    assert all(m.fused for m in model.modules() if isinstance(m, Attention))  # restored
    assert torch.allclose(fused, explicit, atol=1e-5)


def test_policy_softmax_counts_self_and_ignores_zero_weight_keys() -> None:
    logits = torch.tensor([[[[0.0, 1.0, 2.0], [0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]]])
    policy = torch.tensor([[1.0, 1.0, 0.0]])
    attn = policy_softmax(logits, policy)[0, 0]
    kept = torch.softmax(torch.tensor([0.0, 1.0]), 0)
    assert torch.allclose(attn[0], torch.cat([kept, torch.zeros(1)]))
    assert torch.allclose(attn[2], torch.softmax(logits[0, 0, 2], 0))  # self always counted


def test_attention_survives_head_removal_through_reshape_minus_one() -> None:
    # What a structural pruner does: slice QKV/proj to one head and update num_heads/head_dim.
    torch.manual_seed(2)
    attn = Attention(32, 2).eval()
    x = torch.randn(1, 5, 32)
    rows = torch.cat([torch.arange(0, 16) + offset for offset in (0, 32, 64)])
    pruned = Attention(32, 2)
    pruned.qkv = torch.nn.Linear(32, 48)
    pruned.qkv.weight.data, pruned.qkv.bias.data = attn.qkv.weight.data[rows], attn.qkv.bias.data[rows]
    pruned.proj = torch.nn.Linear(16, 32)
    pruned.proj.weight.data, pruned.proj.bias.data = attn.proj.weight.data[:, :16], attn.proj.bias.data
    pruned.num_heads, pruned.head_dim = 1, 16
    q, k, v = (x @ attn.qkv.weight.T + attn.qkv.bias).view(1, 5, 3, 2, 16)[:, :, :, 0].unbind(2)
    expected = torch.softmax(q @ k.transpose(-2, -1) / 4.0, -1) @ v @ attn.proj.weight[:, :16].T + attn.proj.bias
    with torch.no_grad():
        assert torch.allclose(pruned(x), expected, atol=1e-5)


def test_bad_image_or_mask_shape_is_an_input_error() -> None:
    model = _model()
    with pytest.raises(InputError, match=r"^images: "):
        model(torch.zeros(2, 3, 32, 48))
    with pytest.raises(InputError, match=r"^keep: "):
        model(torch.zeros(2, 3, 32, 64), torch.ones(2, 7))


def test_torch_pruning_removes_heads_and_every_path_still_agrees() -> None:
    # The structural-pruning baseline prunes heads with Torch-Pruning; the pruned model must still
    # run its dense, hard and soft paths, and hard must still equal soft.
    tp = pytest.importorskip("torch_pruning")
    model = DeiT(IMAGE, patch_size=16, dim=32, depth=2, num_heads=4).eval()
    images, keep = _inputs()
    attention = [m for m in model.modules() if isinstance(m, Attention)]
    ignored = [model.patch_embed.proj, model.norm] + [b.mlp.fc2 for b in model.blocks] + [b.attn.proj for b in model.blocks]
    pruner = tp.pruner.MetaPruner(
        model,
        images,
        importance=tp.importance.MagnitudeImportance(p=2),
        output_transform=lambda out: out[0],
        num_heads={a.qkv: a.num_heads for a in attention},
        prune_num_heads=True,
        prune_head_dims=False,
        head_pruning_ratio=0.5,
        pruning_ratio=0.5,
        ignored_layers=ignored,
        unwrapped_parameters=[(model.cls_token, 2), (model.pos_embed, 2)],
    )
    pruner.step()
    for a in attention:
        a.num_heads = pruner.num_heads[a.qkv]
        a.head_dim = a.qkv.out_features // (3 * a.num_heads)
    assert [(a.num_heads, a.head_dim) for a in attention] == [(2, 8), (2, 8)]
    with torch.no_grad():
        dense, _ = model(images)
        hard, _ = model(images, keep, hard=True)
        soft, _ = model(images, keep.float(), hard=False)
    assert dense.shape == hard.shape == (4, 8, 32)
    assert torch.allclose(hard[keep], soft[keep], atol=1e-5)
