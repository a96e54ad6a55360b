"""Keep masks from per-unit scores: exact-ratio top-k, the paper's 0.5 threshold, and estimators.

A *unit* is one input element that pruning can remove: a non-empty LiDAR voxel or a camera patch
token. The pruning ratio r is the fraction of units removed per sample and per modality
(DESIGN.md §2), so selection always happens inside a *group* (one sample of one modality):

* `groups=None`: the leading dimension indexes samples and everything after it is one group, e.g.
  token scores (B, N, T) give B groups of N*T tokens; a 1-D tensor is a single group.
* `groups` given (same shape as `scores`, int64 ids): units with equal id form a group, e.g. voxel
  scores (V,) with `groups = voxel_coords[:, 0]` (the batch index).

Top-k keeps exactly `round_half_up((1 - r) * n)` units of a group of n, ranking by score with ties
broken by the lower flat index (a stable sort), so the result is deterministic and the kept set
shrinks monotonically as r grows. Threshold mode keeps `sigmoid(score) >= 0.5`, i.e. `score >= 0`
for logits; there the ratio is whatever the predictor learned and must be reported as realized.

Training uses `straight_through_keep`: the forward value is the same binary mask the inference
path uses (so what is trained is what runs), the backward pass is the gradient of a sigmoid
relaxation centred on the top-k boundary. Its Gumbel variant perturbs the scores with logistic
noise (the difference of two Gumbel samples) before both the top-k and the relaxation.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from mjpbench.errors import InputError

KeepMode = Literal["topk", "threshold"]


def check_ratio(ratio: float) -> float:
    """`ratio` as a float if it is a number in [0, 1); an `InputError("ratio: ...")` otherwise."""
    try:
        value = float(ratio)
    except (TypeError, ValueError):
        raise InputError(f"ratio: must be a number in [0, 1), got {ratio!r}") from None
    if not (0.0 <= value < 1.0):  # also rejects NaN
        raise InputError(f"ratio: must be in [0, 1), got {ratio!r}")
    return value


def keep_count(n: int | Tensor, ratio: float) -> int | Tensor:
    """How many of n units top-k keeps at drop ratio r: round_half_up((1 - r) * n).

    Half-up rather than Python's banker's rounding so the count never depends on the parity of n.
    Works elementwise on an integer tensor of group sizes.
    """
    ratio = check_ratio(ratio)
    if isinstance(n, Tensor):
        return torch.floor((1.0 - ratio) * n.to(torch.float64) + 0.5).to(torch.int64)
    return int(math.floor((1.0 - ratio) * n + 0.5))


def _check_mode(mode: str) -> None:
    if mode not in ("topk", "threshold"):
        raise InputError(f"mode: must be 'topk' or 'threshold', got {mode!r}")


def _flat_groups(scores: Tensor, groups: Tensor | None) -> tuple[Tensor, Tensor]:
    """(flat scores, flat int64 group ids starting at 0 and dense)."""
    flat = scores.reshape(-1)
    if groups is None:
        if scores.dim() <= 1:
            ids = torch.zeros(flat.numel(), dtype=torch.int64, device=scores.device)
        else:
            per = flat.numel() // max(scores.shape[0], 1)
            ids = torch.arange(scores.shape[0], device=scores.device).repeat_interleave(per)
        return flat, ids
    if groups.shape != scores.shape:
        raise ValueError(f"groups has shape {tuple(groups.shape)}, scores {tuple(scores.shape)}")
    # Dense ids so bincount sizes stay small whatever ids the caller uses (batch indices usually).
    _, ids = torch.unique(groups.reshape(-1).to(torch.int64), return_inverse=True)
    return flat, ids


def _topk_ranks(flat: Tensor, ids: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per unit: rank inside its group (0 = best), and per group: size and start in sorted order.

    Returns (rank (n,), order (n,), group_start (G,)), where `order` lists unit indices grouped by
    id and, inside a group, by descending score with ties by ascending index.
    """
    # Two stable sorts: by score descending, then by group; stability keeps the score order (and,
    # for equal scores, the index order) inside each group.
    by_score = torch.sort(flat.detach(), descending=True, stable=True).indices
    by_group = torch.sort(ids[by_score], stable=True).indices
    order = by_score[by_group]
    sizes = torch.bincount(ids, minlength=int(ids.max()) + 1 if ids.numel() else 0)
    start = torch.cumsum(sizes, 0) - sizes
    rank = torch.empty_like(ids)
    rank[order] = torch.arange(ids.numel(), device=ids.device) - start[ids[order]]
    return rank, order, start


def select_keep(
    scores: Tensor,
    ratio: float,
    mode: KeepMode = "topk",
    groups: Tensor | None = None,
) -> Tensor:
    """Boolean keep mask with the shape of `scores` (True = keep the unit).

    Example:
        >>> select_keep(torch.tensor([[0.1, 0.9, 0.5, 0.5]]), 0.5).tolist()
        [[False, True, True, False]]
    """
    ratio = check_ratio(ratio)
    _check_mode(mode)
    if mode == "threshold":
        # sigmoid(s) >= 0.5  <=>  s >= 0; comparing logits avoids sigmoid rounding at the edge.
        return scores >= 0
    if scores.numel() == 0:
        return torch.zeros_like(scores, dtype=torch.bool)
    flat, ids = _flat_groups(scores, groups)
    rank, _, _ = _topk_ranks(flat, ids)
    sizes = torch.bincount(ids)
    keep = rank < keep_count(sizes, ratio)[ids]
    return keep.reshape(scores.shape)


def realized_drop(keep: Tensor) -> float:
    """Fraction of units dropped (False) in `keep`; 0.0 for an empty mask."""
    if keep.numel() == 0:
        return 0.0
    return float(1.0 - keep.to(torch.float64).mean())


def realized_drop_by_group(keep: Tensor, groups: Tensor | None = None) -> Tensor:
    """Dropped fraction per group (float64, one entry per group in ascending id order)."""
    flat, ids = _flat_groups(keep.to(torch.float64), groups)
    sizes = torch.bincount(ids).to(torch.float64)
    kept = torch.bincount(ids, weights=flat)
    return 1.0 - kept / sizes


def logistic_noise(like: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Standard logistic noise shaped like `like` (the difference of two standard Gumbels)."""
    return _logistic_noise(like.shape, like, generator)


def _logistic_noise(shape: torch.Size, like: Tensor, generator: torch.Generator | None) -> Tensor:
    # Difference of two standard Gumbels = standard logistic: log(u) - log(1 - u).
    u = torch.rand(shape, generator=generator, device=like.device, dtype=like.dtype)
    u = u.clamp(1e-6, 1.0 - 1e-6)
    return torch.log(u) - torch.log1p(-u)


def straight_through_keep(
    scores: Tensor,
    ratio: float,
    temperature: float = 1.0,
    mode: KeepMode = "topk",
    groups: Tensor | None = None,
    gumbel: bool = False,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Float keep weights: exactly the binary mask of `select_keep` forward, sigmoid gradient back.

    The relaxation is `sigmoid((s - theta) / temperature)` with theta the per-group top-k boundary
    (midpoint of the k-th and (k+1)-th best scores; threshold mode: theta = 0). With `gumbel=True`
    (use it in training only) logistic noise is added to the scores first, so units near the
    boundary are explored; the forward mask is then the top-k of the perturbed scores.
    """
    ratio = check_ratio(ratio)
    _check_mode(mode)
    if temperature <= 0:
        raise InputError(f"temperature: must be > 0, got {temperature!r}")
    noisy = scores + _logistic_noise(scores.shape, scores, generator) if gumbel else scores
    if mode == "threshold":
        hard = (noisy >= 0).to(scores.dtype)
        soft = torch.sigmoid(noisy / temperature)
    else:
        hard = select_keep(noisy.detach(), ratio, "topk", groups).to(scores.dtype)
        theta = _topk_boundary(noisy.detach(), ratio, groups, temperature)
        soft = torch.sigmoid((noisy - theta) / temperature)
    # (soft - soft) is exactly 0 in floating point, so the forward value is exactly `hard`.
    return soft - soft.detach() + hard


def _topk_boundary(scores: Tensor, ratio: float, groups: Tensor | None, temperature: float) -> Tensor:
    """Per unit, the score threshold between kept and dropped units of its group."""
    if scores.numel() == 0:
        return torch.zeros_like(scores)
    flat, ids = _flat_groups(scores, groups)
    _, order, start = _topk_ranks(flat, ids)
    sizes = torch.bincount(ids)
    k = keep_count(sizes, ratio)
    sorted_scores = flat[order]
    last_kept = sorted_scores[(start + k - 1).clamp(min=0)]
    first_dropped = sorted_scores[(start + k).clamp(max=flat.numel() - 1)]
    theta = 0.5 * (last_kept + first_dropped)
    # A group that keeps all (k = n) or none (k = 0) has only one side: put the boundary one
    # temperature beyond it so the relaxation is still informative.
    theta = torch.where(k >= sizes, last_kept - temperature, theta)
    theta = torch.where(k <= 0, sorted_scores[start] + temperature, theta)
    return theta[ids].reshape(scores.shape)
