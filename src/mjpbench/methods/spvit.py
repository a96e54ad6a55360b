"""SPViT-style soft token pruning inside DeiT (Kong et al. 2022), the paper's "learned" baseline.

Camera-only pruning: the LiDAR branch, the fuser and everything after run unchanged (mode "off").
`TokenPruningDeiT` wraps the anchor's DeiT (the same weights) and inserts a token selector before
a few blocks (SPViT prunes at 3 stages of 12: here blocks round(depth·k/4), k = 1..3):

* selector: per token an MLP on [token, mean of the kept tokens] (local + global, as the official
  SPViT / DynamicViT predictors) gives a keep logit.
* training: Gumbel keep decisions (logistic noise, straight-through: the forward value is binary,
  the gradient a sigmoid's), accumulated over stages; dropped tokens leave attention through the
  policy-weighted softmax DeiT already has (`policy_softmax`), and the tokens dropped at a stage are
  merged, weighted by their selector probability, into one *package token* appended to the
  sequence (SPViT's "package token"), so their information is not lost. Keep-ratio loss: MSE of
  each stage's kept fraction to its target ρ^k (ρ = 1 − knob).
* inference: real top-k, exactly round(ρ·n) of a stage's n tokens stay, the others are gathered
  out and packed into the stage's package token, so later blocks run on fewer tokens (counted by
  fvcore).

The LSS lift needs a feature at every token position: a token dropped at a stage contributes its
feature from that stage (through the final LayerNorm), so the camera BEV keeps its footprint and
the saving is DeiT's compute. Knob: the per-stage drop fraction 1 − ρ; knob 0 is the anchor itself.
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from mjpbench.errors import InputError
from mjpbench.methods.registry import PrunedModel, RunContext
from mjpbench.model.camera.deit import DeiT
from mjpbench.model.mjp_model import MJPModel, MJPOutput

RATIO_LOSS_WEIGHT = 2.0  # DynamicViT's λ for the keep-ratio MSE


def selector_layers(depth: int) -> list[int]:
    """Blocks before which tokens are selected: round(depth·k/4), k = 1..3, inside 1..depth-1."""
    return sorted({round(depth * k / 4) for k in (1, 2, 3)} & set(range(1, depth)))


class TokenSelector(nn.Module):
    """Keep logits (B, n) from tokens (B, n, C) and their keep weights (B, n)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        hidden = max(dim // 2, 4)
        self.local = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, hidden), nn.GELU())
        self.out = nn.Sequential(nn.Linear(2 * hidden, hidden // 2 or 1), nn.GELU(), nn.Linear(hidden // 2 or 1, 1))
        # Start by keeping everything: the ratio loss pulls the logits down to the target.
        nn.init.constant_(self.out[-1].bias, 3.0)

    def forward(self, tokens: Tensor, weights: Tensor) -> Tensor:
        local = self.local(tokens)
        denom = weights.sum(dim=1, keepdim=True).clamp_min(1e-6)
        glob = (local * weights.unsqueeze(-1)).sum(dim=1, keepdim=True) / denom.unsqueeze(-1)
        return self.out(torch.cat([local, glob.expand_as(local)], dim=-1)).squeeze(-1)


class TokenPruningDeiT(nn.Module):
    """`deit` with token selectors (module docstring); a drop-in `camera_backbone`."""

    def __init__(self, deit: DeiT, knob: float) -> None:
        super().__init__()
        if not (0.0 <= knob < 1.0):
            raise InputError(f"knob: token drop fraction per stage must be in [0, 1), got {knob!r}")
        self.deit = deit
        self.keep_ratio = 1.0 - knob
        self.stages = selector_layers(len(deit.blocks))
        self.selectors = nn.ModuleDict({str(i): TokenSelector(deit.dim) for i in self.stages})
        self.last_ratio_loss: Tensor | None = None
        self.last_kept: list[float] = []
        # What MJPModel and LSS read off the backbone.
        self.num_tokens = deit.num_tokens
        self.token_grid = deit.token_grid
        self.patch_size = deit.patch_size
        self.image_size = deit.image_size
        self.dim = deit.dim

    def forward(self, images: Tensor, keep: Tensor | None = None, hard: bool = True) -> tuple[Tensor, tuple[int, int]]:
        if keep is not None:  # input masks given: plain DeiT on them (no learned pruning on top)
            return self.deit(images, keep, hard)
        if self.training:
            return self._forward_train(images), self.token_grid
        return self._forward_eval(images), self.token_grid

    def _embed(self, images: Tensor) -> Tensor:
        d = self.deit
        x = d.patch_embed(images)
        return torch.cat([d.cls_token.expand(x.shape[0], -1, -1), x], dim=1) + d.pos_embed

    def _forward_train(self, images: Tensor) -> Tensor:
        d = self.deit
        x = self._embed(images)
        n_img, n_tok = x.shape[0], d.num_tokens
        keep = x.new_ones(n_img, n_tok)  # straight-through binary keep of each patch token
        out = x.new_zeros(n_img, n_tok, d.dim)
        losses = []
        kept: list[float] = []
        for i, block in enumerate(d.blocks):
            if i in self.stages:
                patches = x[:, 1 : 1 + n_tok]
                logits = self.selectors[str(i)](patches, keep)
                u = torch.rand_like(logits).clamp(1e-6, 1 - 1e-6)
                noisy = logits + torch.log(u) - torch.log1p(-u)
                soft = torch.sigmoid(noisy)
                decision = (noisy > 0).to(x.dtype) - soft.detach() + soft
                new_keep = keep * decision
                dropped = keep - new_keep  # tokens leaving at this stage
                out = out + dropped.unsqueeze(-1) * d.norm(patches)
                weight = dropped * torch.sigmoid(logits)
                package = (weight.unsqueeze(-1) * patches).sum(1, keepdim=True) / weight.sum(1).clamp_min(1e-6)[:, None, None]
                x = torch.cat([x, package], dim=1)
                keep = new_keep
                target = self.keep_ratio ** (len(losses) + 1)
                losses.append((keep.mean(dim=1) - target).pow(2).mean())
                kept.append(float(keep.detach().mean()))
            n_extra = x.shape[1] - 1 - n_tok
            policy = torch.cat([x.new_ones(n_img, 1), keep, x.new_ones(n_img, n_extra)], dim=1)
            x = block(x, policy if self.stages and i >= self.stages[0] else None)
        out = out + keep.unsqueeze(-1) * d.norm(x[:, 1 : 1 + n_tok])
        self.last_ratio_loss = torch.stack(losses).mean() if losses else x.new_zeros(())
        self.last_kept = kept
        return out

    def _forward_eval(self, images: Tensor) -> Tensor:
        d = self.deit
        x = self._embed(images)
        n_img, n_tok = x.shape[0], d.num_tokens
        # x rows: CLS, the kept patch tokens (positions `pos`), then the package tokens.
        pos = torch.arange(n_tok, device=x.device).expand(n_img, -1)
        n_pack = 0
        out = x.new_zeros(n_img, n_tok, d.dim)
        kept: list[float] = []
        for i, block in enumerate(d.blocks):
            if i in self.stages:
                n_cur = int(pos.shape[1])  # a Python int also under jit tracing (FLOP counting)
                n_keep = max(1, int(round(self.keep_ratio * n_cur)))
                if n_keep < n_cur:
                    patches = x[:, 1 : 1 + n_cur]
                    logits = self.selectors[str(i)](patches, x.new_ones(n_img, n_cur))
                    order = torch.sort(logits, dim=1, descending=True, stable=True).indices
                    top, rest = order[:, :n_keep], order[:, n_keep:]
                    gather = lambda t, idx: t.gather(1, idx.unsqueeze(-1).expand(-1, -1, t.shape[-1]))  # noqa: E731
                    dropped = gather(patches, rest)
                    out.scatter_(1, pos.gather(1, rest).unsqueeze(-1).expand(-1, -1, d.dim), d.norm(dropped))
                    weight = torch.sigmoid(logits.gather(1, rest))
                    package = (weight.unsqueeze(-1) * dropped).sum(1, keepdim=True) / weight.sum(1).clamp_min(1e-6)[:, None, None]
                    x = torch.cat([x[:, :1], gather(patches, top), x[:, 1 + n_cur :], package], dim=1)
                    pos = pos.gather(1, top)
                    n_pack += 1
                kept.append(int(pos.shape[1]) / n_tok)
            x = block(x)
        n_cur = int(pos.shape[1])
        out.scatter_(1, pos.unsqueeze(-1).expand(-1, -1, d.dim), d.norm(x[:, 1 : 1 + n_cur]))
        self.last_kept = kept
        return out


def ratio_loss(model: MJPModel, _output: MJPOutput) -> Tensor:
    """λ · the keep-ratio MSE of the last training forward (the finetuning loop's extra term)."""
    backbone = model.camera_backbone
    if not isinstance(backbone, TokenPruningDeiT) or backbone.last_ratio_loss is None:
        raise InputError("learned: the camera backbone has no token selectors")
    return RATIO_LOSS_WEIGHT * backbone.last_ratio_loss


class SPViTPruner:
    """Registry entry of the learned token-pruning baseline (module docstring)."""

    name = "learned"
    summary = "SPViT-style learned token pruning in DeiT: Gumbel selectors + package token, top-k at inference"
    kind = "model"
    knob_range = (0.0, 0.9)

    def apply_knob(self, model: MJPModel, knob: float, ctx: "RunContext | None" = None) -> PrunedModel:
        """Selectors inserted at `knob` (untrained: they start by ranking on their init), mode "off"."""
        if knob > 0:
            model.camera_backbone = TokenPruningDeiT(model.camera_backbone, knob)  # type: ignore[assignment]
        return PrunedModel(model.eval(), 0.0, "off", knob=knob)

    def build(self, ctx: RunContext) -> PrunedModel:
        from mjpbench.methods.finetune import finetune, finetune_budget, trained_anchor

        knob = ctx.ratio if ctx.knob is None else float(ctx.knob)
        model = trained_anchor(ctx)
        if knob == 0.0:
            return PrunedModel(model.eval(), 0.0, "off", knob=0.0, info={"finetune_iters": 0})
        self.apply_knob(model, knob)
        model.camera_backbone.to(ctx.device)
        iters = finetune_budget(ctx.preset)
        log = finetune(model, ctx, iters, extra_loss=ratio_loss)
        return PrunedModel(model.eval(), 0.0, "off", knob=knob, info={"finetune_iters": iters, "token_keep_per_stage": 1.0 - knob,
                                                                      "finetune_seconds": log.seconds})


def with_token_pruning(model: MJPModel, knob: float) -> MJPModel:
    """A copy of `model` with selectors at `knob` (tests and benchmarks)."""
    return SPViTPruner().apply_knob(copy.deepcopy(model), knob).model
