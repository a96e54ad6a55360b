"""95 % intervals for report cells: over seeds, and for differences paired by seed or by scene.

* A cell over n seeds: the Student t-interval mean ± t(0.975, n - 1) · s / √n while n < 10 (the
  bootstrap of so few values is too narrow); from 10 seeds on, the percentile bootstrap of the
  mean over seeds (rliable's default), B = 1000 with a fixed seed.
* A difference against a control, paired by seed: the same interval over the per-seed
  differences (Bouthillier et al.: vary data, init and order together, pair the arms by seed).
* With one seed only, the difference's interval is the paired scene bootstrap of the two runs
  (`mjpbench.metrics.bootstrap`): it shows the evaluation set's noise, not the training's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mjpbench.metrics.bootstrap import LEVEL, REPLICATES, SEED, percentile_interval

# t(0.975, df) for df = 1..8 (n = 2..9 seeds).
T_975: dict[int, float] = {
    1: 12.706204736174698, 2: 4.302652729749464, 3: 3.182446305284263, 4: 2.7764451051977934,
    5: 2.570581835636314, 6: 2.4469118511449692, 7: 2.3646242515927844, 8: 2.3060041352041662,
}
T_INTERVAL_BELOW = 10  # seeds; from here on the bootstrap over seeds


@dataclass(frozen=True)
class Spread:
    """A mean's 95 % interval: (low, high), and the half-width when it is symmetric (t)."""

    low: float
    high: float
    half: float | None
    basis: str  # "t" (over seeds), "bootstrap" (over seeds), "scenes" (paired scene bootstrap)

    @property
    def excludes_zero(self) -> bool:
        """For a difference: whether it is significant at this level."""
        return self.low > 0 or self.high < 0

    def scaled(self, factor: float) -> Spread:
        """The same interval in other units (e.g. fraction -> percent)."""
        return Spread(self.low * factor, self.high * factor, None if self.half is None else self.half * factor,
                      self.basis)


def seed_interval(values: Sequence[float]) -> Spread | None:
    """The 95 % interval of the mean of `values` (one per seed); None for fewer than two."""
    n = len(values)
    if n < 2:
        return None
    mean = math.fsum(values) / n
    if n < T_INTERVAL_BELOW:
        s = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))
        half = T_975[n - 1] * s / math.sqrt(n)
        return Spread(mean - half, mean + half, half, "t")
    draws = np.random.default_rng(SEED).integers(0, n, size=(REPLICATES, n))
    interval = percentile_interval(mean, np.asarray(values, float)[draws].mean(axis=1), LEVEL)
    return Spread(interval.low, interval.high, None, "bootstrap")


@dataclass(frozen=True)
class Delta:
    """A method's difference from the control, with its 95 % interval and what it is over."""

    estimate: float
    spread: Spread
    pairs: int  # seeds paired

    @property
    def significant(self) -> bool:
        return self.spread.excludes_zero

    def scaled(self, factor: float) -> Delta:
        return Delta(self.estimate * factor, self.spread.scaled(factor), self.pairs)


def paired_seed_delta(method: dict[int, float], control: dict[int, float]) -> Delta | None:
    """Mean over the seeds both hold of (method - control), with the interval of those
    differences; None with fewer than two common seeds."""
    seeds = sorted(set(method) & set(control))
    diffs = [method[s] - control[s] for s in seeds]
    spread = seed_interval(diffs)
    if spread is None:
        return None
    return Delta(math.fsum(diffs) / len(diffs), spread, len(seeds))


def scene_delta(method_metric: float, control_metric: float, method_reps: np.ndarray,
                control_reps: np.ndarray) -> Delta:
    """One seed's difference with its paired scene-bootstrap interval (same replicates)."""
    interval = percentile_interval(method_metric - control_metric, method_reps - control_reps, LEVEL)
    return Delta(interval.estimate, Spread(interval.low, interval.high, None, "scenes"), 1)
