"""DeiT camera backbone whose per-token keep mask really removes tokens.

The architecture is DeiT's (Touvron et al. 2021; timm `vision_transformer.py`): a conv patch
embedding (kernel = stride = patch), a CLS token, a learned position embedding sized for the
preset's token grid, `depth` pre-norm blocks (LayerNorm eps 1e-6, multi-head self-attention,
MLP ratio 4 with GELU) and a final LayerNorm. There is no distillation token and no dropout or
drop-path: stochastic layers would make the training (soft) and inference (hard) paths differ.

Keep masks `keep` (B*N, T) act on the patch tokens; the CLS token is always kept.

* hard (inference): kept tokens are gathered before the patch embedding (the conv is applied as
  a linear map to the kept patches only), so dropped tokens never enter the network. Images keep
  different counts, and two layouts handle the ragged batch (`hard_layout`):
  - "padded": each image's CLS + kept tokens padded to the longest image, a key mask hides the
    padding in attention; every op runs batched, padding rows are wasted work;
  - "packed": tokens of all images concatenated (S, C) so LayerNorm, QKV, projection and MLP
    touch only real rows, attention loops over the images;
  - "auto" (default): "padded" when every image kept the same count (always so for one image),
    where it needs no padding and no mask and runs as one batch; "packed" otherwise. On CPU
    (`benchmarks/deit_token_skip.py`, small preset, 1 thread, 6 cameras at 50 % dropped) the
    packed layout was as fast as padding for an even drop and faster for an uneven one
    (0.86 vs 1.03 of the unpruned time when cameras keep 7..89 of 96 tokens).
* soft (training): every token stays; attention is the DynamicViT policy-weighted softmax
  attn_ij = exp(a_ij) w_ij / sum_k exp(a_ik) w_ik with w_ij = m_j for j != i and w_ii = 1 (a token
  always attends to itself), and outputs are multiplied by m. For binary m a kept token's
  output equals the hard path's, because dropped keys get weight exactly 0.

The unpruned and hard paths use torch's fused `scaled_dot_product_attention`; the soft path needs
the explicit softmax, and `explicit_attention(model)` switches the others to it too, for FLOP
counters without a formula for the fused kernel. Attention reshapes with -1 and exposes `num_heads` / `head_dim`, so a structural pruner (Torch-
Pruning) can remove heads and update those attributes.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from mjpbench.errors import InputError

HardLayout = Literal["auto", "padded", "packed"]


def policy_softmax(logits: Tensor, policy: Tensor) -> Tensor:
    """Softmax over keys weighted by the per-key keep weight, the diagonal always counted.

    logits: (B, heads, L, L); policy: (B, L) weights in [0, 1].
    """
    length = logits.shape[-1]
    eye = torch.eye(length, dtype=logits.dtype, device=logits.device)
    weight = policy[:, None, None, :] * (1.0 - eye) + eye
    # Subtract the max over *counted* keys (what the hard path's softmax sees) so that kept rows
    # are numerically the hard result; the clamp only guards exp() of uncounted keys (weight 0).
    counted = logits.masked_fill(weight <= 0, float("-inf"))
    shift = counted.amax(dim=-1, keepdim=True).detach()
    scores = torch.exp((logits - shift).clamp(max=30.0)) * weight
    return scores / scores.sum(dim=-1, keepdim=True).clamp_min(torch.finfo(logits.dtype).tiny)


class Attention(nn.Module):
    """Multi-head self-attention with dense, policy-weighted and packed-ragged forms."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim**-0.5
        # Inference paths use torch's fused kernel (about 3x faster on CPU at paper scale); the
        # policy path and FLOP counting need the explicit matmuls (see `explicit_attention`).
        self.fused = True
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def _attend(self, qkv: Tensor, policy: Tensor | None, key_valid: Tensor | None) -> Tensor:
        """qkv (B, L, 3*C') -> (B, L, C'), reshaping with -1 so pruned heads need no edits."""
        batch, length, _ = qkv.shape
        q, k, v = qkv.reshape(batch, length, 3, self.num_heads, -1).permute(2, 0, 3, 1, 4).unbind(0)
        if policy is None and self.fused:
            mask = None if key_valid is None else key_valid[:, None, None, :]
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=self.scale)
            return out.transpose(1, 2).reshape(batch, length, -1)
        logits = (q * self.scale) @ k.transpose(-2, -1)
        if policy is not None:
            attn = policy_softmax(logits, policy)
        else:
            if key_valid is not None:
                logits = logits.masked_fill(~key_valid[:, None, None, :], float("-inf"))
            attn = logits.softmax(dim=-1)
        return (attn @ v).transpose(1, 2).reshape(batch, length, -1)

    def forward(
        self,
        x: Tensor,
        policy: Tensor | None = None,
        key_valid: Tensor | None = None,
        lengths: list[int] | None = None,
    ) -> Tensor:
        """x (B, L, C), with an optional soft `policy` (B, L) or padding mask `key_valid` (B, L);
        or packed x (S, C) of consecutive sequences with `lengths` (attention per sequence)."""
        qkv = self.qkv(x)
        if lengths is None:
            return self.proj(self._attend(qkv, policy, key_valid))
        parts = [self._attend(seq.unsqueeze(0), None, None).squeeze(0) for seq in qkv.split(lengths)]
        return self.proj(torch.cat(parts, dim=0))


@contextmanager
def explicit_attention(model: nn.Module) -> Iterator[nn.Module]:
    """Run every `Attention` in `model` with explicit matmul + softmax instead of the fused kernel.

    Same mathematics; use it under FLOP counters that do not know
    `aten::scaled_dot_product_attention` (fvcore), so attention MACs are counted as matmuls.
    """
    layers = [m for m in model.modules() if isinstance(m, Attention)]
    previous = [m.fused for m in layers]
    for m in layers:
        m.fused = False
    try:
        yield model
    finally:
        for m, value in zip(layers, previous):
            m.fused = value


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block; token-wise parts work on batched or packed tokens alike."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(
        self,
        x: Tensor,
        policy: Tensor | None = None,
        key_valid: Tensor | None = None,
        lengths: list[int] | None = None,
    ) -> Tensor:
        x = x + self.attn(self.norm1(x), policy, key_valid, lengths)
        return x + self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    """Conv patch embedding; `embed_selected` applies the same weights to chosen patches only."""

    def __init__(self, patch_size: int, dim: int, in_channels: int = 3) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_channels, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, images: Tensor) -> Tensor:
        """(B, 3, H, W) -> (B, T, C), tokens row-major over the (H/p, W/p) grid."""
        return self.proj(images).flatten(2).transpose(1, 2)

    def embed_selected(self, images: Tensor, flat_index: Tensor) -> Tensor:
        """(K, C) embeddings of the patches numbered flat_index = image * T + token.

        A kernel = stride conv is a linear map of each patch's pixels, so gathering the kept
        patches first and multiplying by the reshaped kernel skips the dropped ones entirely.
        """
        batch, channels, height, width = images.shape
        p = self.patch_size
        f_h, f_w = height // p, width // p
        patches = images.reshape(batch, channels, f_h, p, f_w, p).permute(0, 2, 4, 1, 3, 5)
        patches = patches.reshape(batch * f_h * f_w, channels * p * p)
        selected = patches.index_select(0, flat_index)
        return nn.functional.linear(selected, self.proj.weight.flatten(1), self.proj.bias)


class DeiT(nn.Module):
    """DeiT over B*N camera images with an optional per-token keep mask (see module docstring)."""

    def __init__(
        self,
        image_size: tuple[int, int],
        patch_size: int,
        dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        hard_layout: HardLayout = "auto",
    ) -> None:
        """image_size is (W, H) of the model input, as `SensorConfig.input_size`."""
        super().__init__()
        width, height = image_size
        if width % patch_size or height % patch_size:
            raise ValueError(f"image size {image_size} is not a multiple of patch {patch_size}")
        self.image_size = (width, height)
        self.patch_size = patch_size
        self.token_grid = (height // patch_size, width // patch_size)
        self.num_tokens = self.token_grid[0] * self.token_grid[1]
        self.dim = dim
        if hard_layout not in ("auto", "padded", "packed"):
            raise ValueError(f"hard_layout must be auto, padded or packed, got {hard_layout!r}")
        self.hard_layout: HardLayout = hard_layout
        self.patch_embed = PatchEmbed(patch_size, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + self.num_tokens, dim))
        self.blocks = nn.ModuleList(Block(dim, num_heads, mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self._init_weights()

    def _init_weights(self) -> None:
        # timm's ViT init: truncated normal 0.02 for embeddings and linear weights, zero biases.
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.trunc_normal_(self.cls_token, std=0.02)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def _check(self, images: Tensor, keep: Tensor | None) -> None:
        width, height = self.image_size
        if images.dim() != 4 or tuple(images.shape[1:]) != (3, height, width):
            raise InputError(f"images: expected (B*N, 3, {height}, {width}), got {tuple(images.shape)}")
        if keep is not None and tuple(keep.shape) != (images.shape[0], self.num_tokens):
            raise InputError(
                f"keep: expected ({images.shape[0]}, {self.num_tokens}) per-token mask, got {tuple(keep.shape)}"
            )

    def forward(
        self, images: Tensor, keep: Tensor | None = None, hard: bool = True
    ) -> tuple[Tensor, tuple[int, int]]:
        """(tokens (B*N, T, C) with dropped tokens = 0, token grid (fH, fW)).

        keep: None (no pruning), or (B*N, T) bool / float. hard=True removes tokens with
        keep <= 0.5 before the network; hard=False runs the soft, differentiable path.
        """
        self._check(images, keep)
        if keep is None:
            return self._forward_dense(images, None), self.token_grid
        if hard:
            return self._forward_hard(images, keep > 0.5), self.token_grid
        return self._forward_dense(images, keep.to(images.dtype)), self.token_grid

    def _forward_dense(self, images: Tensor, weights: Tensor | None) -> Tensor:
        x = self.patch_embed(images)
        cls = self.cls_token.expand(x.shape[0], -1, -1)
        x = torch.cat([cls, x], dim=1) + self.pos_embed
        policy = None
        if weights is not None:
            policy = torch.cat([weights.new_ones(weights.shape[0], 1), weights], dim=1)
        for block in self.blocks:
            x = block(x, policy)
        tokens = self.norm(x)[:, 1:]
        return tokens if weights is None else tokens * weights.unsqueeze(-1)

    def _forward_hard(self, images: Tensor, kept: Tensor) -> Tensor:
        # All layout bookkeeping is gathers (index_select) from a source with one zero row
        # appended, so "nothing here" is an index pointing at it: on CPU gathers are several
        # times cheaper than scatters (index_copy).
        images_n, tokens_n = kept.shape
        device = images.device
        flat_kept = torch.nonzero(kept.reshape(-1)).squeeze(1)  # image-major: image * T + token
        kept_n = flat_kept.numel()
        counts = kept.sum(dim=1)
        lengths = counts + 1  # CLS + kept tokens
        first_patch = torch.cumsum(counts, 0) - counts  # index of each image's first kept patch
        image_of_patch = flat_kept // tokens_n
        rank = torch.arange(kept_n, device=device) - first_patch.index_select(0, image_of_patch)

        patches = self.patch_embed.embed_selected(images, flat_kept)
        patches = patches + self.pos_embed[0].index_select(0, 1 + flat_kept % tokens_n)
        cls = (self.cls_token[0] + self.pos_embed[0, :1]).expand(images_n, -1)
        zero_row = images_n + kept_n
        source = torch.cat([cls, patches, patches.new_zeros(1, self.dim)], dim=0)

        max_len = int(lengths.max())
        total = int(lengths.sum())
        layout = self.hard_layout
        if layout == "auto":
            layout = "padded" if images_n * max_len == total else "packed"

        if layout == "padded":
            # Slot (i, p): CLS of image i at p = 0, its (p-1)-th kept patch below lengths[i].
            slot = torch.arange(max_len, device=device)[None, :]
            key_valid = slot < lengths[:, None]
            patch_slot = images_n + first_patch[:, None] + slot - 1
            index = torch.where(slot == 0, torch.arange(images_n, device=device)[:, None], patch_slot)
            index = torch.where(key_valid, index, zero_row)
            x = source.index_select(0, index.reshape(-1)).view(images_n, max_len, self.dim)
            mask = None if total == images_n * max_len else key_valid
            for block in self.blocks:
                x = block(x, None, mask)
            x = self.norm(x).reshape(images_n * max_len, self.dim)
            token_rows = image_of_patch * max_len + 1 + rank
        else:
            # Packed rows: image 0's CLS, its kept patches, image 1's CLS, ...
            starts = torch.cumsum(lengths, 0) - lengths
            token_rows = starts.index_select(0, image_of_patch) + 1 + rank
            index = torch.empty(total, dtype=torch.int64, device=device)
            index[starts] = torch.arange(images_n, device=device)
            index[token_rows] = images_n + torch.arange(kept_n, device=device)
            x = source.index_select(0, index)
            length_list = lengths.tolist()
            for block in self.blocks:
                x = block(x, None, None, length_list)
            x = self.norm(x)

        out_index = torch.full((images_n * tokens_n,), x.shape[0], dtype=torch.int64, device=device)
        out_index[flat_kept] = token_rows
        out = torch.cat([x, x.new_zeros(1, self.dim)], dim=0).index_select(0, out_index)
        return out.view(images_n, tokens_n, self.dim)
