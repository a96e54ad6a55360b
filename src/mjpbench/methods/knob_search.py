"""Matched-compute comparison: search each baseline's knob so its GFLOPs land on MJP's.

Table III compares methods "at the same compute", so each method's own setting (channel ratio,
token drop, input drop ratio) is bisected until the GFLOPs (MACs, fvcore) of the pruned but not
yet finetuned model are within ±`tol` of the target (MJP's measured GFLOPs at the comparison
ratio). Finetuning does not change a model's MACs, so the search is cheap: one one-shot prune and
one FLOP count on a couple of samples per step. Bisection needs GFLOPs to fall as the knob rises;
a method whose dense GFLOPs do not move (unstructured magnitude pruning) is reported as
unmatched rather than forced.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mjpbench.data.sample import Sample
from mjpbench.errors import InputError
from mjpbench.methods.registry import KnobPruner, RunContext
from mjpbench.model.mjp_model import MJPModel
from mjpbench.store import MATCH_TOLERANCE

TOLERANCE = MATCH_TOLERANCE


@dataclass
class KnobMatch:
    """The knob found, its GFLOPs, the target, and every (knob, GFLOPs) evaluated."""

    knob: float
    gflops: float
    target: float
    matched: bool
    evaluations: list[tuple[float, float]] = field(default_factory=list)

    @property
    def relative_error(self) -> float:
        return self.gflops / self.target - 1.0


def bisect_knob(
    gflops_at: Callable[[float], float],
    target: float,
    lo: float,
    hi: float,
    tol: float = TOLERANCE,
    max_steps: int = 12,
) -> KnobMatch:
    """The knob in [lo, hi] whose GFLOPs are within ±tol of `target`, for GFLOPs non-increasing in
    the knob. If even `lo` is below target·(1 + tol), `lo` is returned (matched when within tol); if
    `hi` stays above, `hi` is returned unmatched. Otherwise bisection, stopping at the first knob
    within tolerance (or the closest seen after `max_steps`).

    Example:
        >>> bisect_knob(lambda k: 10.0 * (1 - k), 5.0, 0.0, 0.9).knob
        0.50625
    """
    if target <= 0:
        raise InputError(f"target: GFLOPs must be positive, got {target!r}")
    if not lo < hi:
        raise InputError(f"knob range: need lo < hi, got ({lo}, {hi})")
    evals: list[tuple[float, float]] = []

    def ev(k: float) -> float:
        g = float(gflops_at(k))
        evals.append((k, g))
        return g

    def within(g: float) -> bool:
        return abs(g / target - 1.0) <= tol

    g_lo = ev(lo)
    if g_lo <= target * (1 + tol):
        return KnobMatch(lo, g_lo, target, within(g_lo), evals)
    g_hi = ev(hi)
    if g_hi > target * (1 + tol) or g_hi == g_lo:
        return KnobMatch(hi, g_hi, target, within(g_hi), evals)
    a, b = lo, hi
    for _ in range(max_steps):
        mid = (a + b) / 2
        g = ev(mid)
        if within(g):
            return KnobMatch(mid, g, target, True, evals)
        if g > target:
            a = mid
        else:
            b = mid
    best_k, best_g = min(evals, key=lambda kg: abs(kg[1] / target - 1.0))
    return KnobMatch(best_k, best_g, target, within(best_g), evals)


def pruned_gflops(method: KnobPruner, anchor: MJPModel, knob: float, ctx: RunContext, samples: Sequence[Sample]) -> float:
    """GFLOPs (MACs) of `method` at `knob` applied to a copy of `anchor`, not finetuned."""
    from mjpbench.measure.run import measure_model

    pruned = method.apply_knob(copy.deepcopy(anchor), knob, ctx)
    ratio = pruned.ratio if pruned.mode != "off" else 0.0
    result = measure_model(ctx.preset, ctx.task, ratio, views=ctx.views, model=pruned.model, loaded=samples,
                           latency=False, device=str(ctx.device))
    return result.flops.gflops


def match_knob(
    method: KnobPruner,
    anchor: MJPModel,
    target_gflops: float,
    ctx: RunContext,
    samples: Sequence[Sample],
    tol: float = TOLERANCE,
) -> KnobMatch:
    """Bisect `method`'s knob over its `knob_range` to `target_gflops` (module docstring)."""
    lo, hi = method.knob_range
    return bisect_knob(lambda k: pruned_gflops(method, anchor, k, ctx, samples), target_gflops, lo, hi, tol)
