"""The paper's loss terms: L_total = L_task + α·L_cons + β·L_sparse + γ·L_penalty.

* L_cons = MSE(BEV_original, BEV_pruned) on the BEV encoder output (the original is a detached
  reference: the predictor must make the pruned BEV look like the anchor's, not the reverse).
* L_sparse = (realized drop fraction − r)², over input units (non-empty voxels, camera tokens),
  averaged over the two modalities. The realized fraction is taken from the straight-through keep
  weights, so its forward value is the binary mask's and its gradient the relaxation's. Under
  exact top-k selection it is zero by construction; it matters for threshold selection, where it
  calibrates the predictor so that sigmoid(score) ≥ 0.5 keeps ≈ (1 − r) of the units.
* L_penalty: the paper's λ·max(0, P_original − P_masked) uses the task *metric* P, which has no
  gradient. Our differentiable stand-in is λ·max(0, L_task(pruned) − L_task(original)): the task
  loss plays the role of −P, and the original (unpruned) loss is a detached reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from mjpbench.model.mjp_model import KeepMasks


@dataclass(frozen=True)
class LossWeights:
    alpha: float = 1.0  # consistency
    beta: float = 1.0  # sparsity
    gamma: float = 1.0  # task penalty
    lam: float = 1.0  # λ inside the penalty


def distillation_loss(preds_pruned: list[dict[str, Tensor]] | Tensor, preds_original: list[dict[str, Tensor]] | Tensor) -> Tensor:
    """DynamicViT's output distillation for sigmoid outputs (`MJPDesign.supervision` "distill"):
    the mean binary KL(teacher || student) between the unpruned model's class outputs (a detached
    reference) and the pruned model's; det: every task group's class heatmap logits, seg: the
    map-class logits. KL = BCE(student, p_teacher) - BCE(teacher, p_teacher), which stays exact
    where a probability saturates."""
    if isinstance(preds_pruned, Tensor):
        pairs = [(preds_pruned, preds_original)]
    else:
        pairs = [(s["heatmap"], t["heatmap"]) for s, t in zip(preds_pruned, preds_original)]  # type: ignore[index]
    terms = []
    for student, teacher in pairs:
        teacher = teacher.detach()
        target = teacher.sigmoid()
        kl = (F.binary_cross_entropy_with_logits(student, target, reduction="none")
              - F.binary_cross_entropy_with_logits(teacher, target, reduction="none"))
        terms.append(kl.mean())
    return torch.stack(terms).mean()


def consistency_loss(bev_pruned: Tensor, bev_original: Tensor) -> Tensor:
    return torch.mean((bev_pruned - bev_original.detach()) ** 2)


def sparsity_loss(keep: KeepMasks | None, ratio: float) -> Tensor:
    terms = []
    if keep is not None:
        for mask in (keep.voxels, keep.tokens):
            if mask is not None and mask.numel() and mask.dtype.is_floating_point:
                terms.append((1.0 - mask.mean() - ratio) ** 2)
    if not terms:
        return torch.zeros(())
    return torch.stack(terms).mean()


def penalty_loss(task_pruned: Tensor, task_original: Tensor, lam: float) -> Tensor:
    return lam * torch.relu(task_pruned - task_original.detach())


def weighted_consistency_loss(bev_pruned: Tensor, bev_original: Tensor, weight: Tensor) -> Tensor:
    """L_cons with a per-location weight (B, H, W) (`MJPDesign.supervision` "cons_fg"):
    sum(w·Δ²) / sum(w) over locations and channels, so a constant weight gives L_cons itself."""
    w = weight.unsqueeze(1).to(bev_pruned.dtype)
    squared = (bev_pruned - bev_original.detach()) ** 2
    return (w * squared).mean() / w.mean().clamp(min=1e-12)


def heatmap_loss(cell_scores: Tensor, target: Tensor) -> Tensor:
    """Ada3D's predictor target (`MJPDesign.supervision` "heatmap"): MSE between sigmoid(cell
    logits) (B, Z, H, W) and a foreground heatmap (B, H, W), the same target for every slab."""
    return torch.mean((torch.sigmoid(cell_scores) - target.unsqueeze(1).to(cell_scores.dtype)) ** 2)
