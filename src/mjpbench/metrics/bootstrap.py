"""The paired scene bootstrap: intervals of a metric, and of a difference between two runs,
over resamplings of the held-out scenes.

The design is the image-level bootstrap of dfouhey/coco (`cocoeval.py`), with the scene as the
unit: each replicate draws the scenes with replacement, and the metric is recomputed from each
run's per-scene evidence (`DetectionEvidence`, `SegmentationEvidence`) with every scene counted
as often as it was drawn. The replicates come from one fixed RNG seed, so every run evaluated on
the same scenes sees the same replicates, and a difference between two runs is computed replicate
by replicate (paired). Intervals are the 2.5 and 97.5 percentiles of the replicates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mjpbench.errors import InputError

REPLICATES = 1000
SEED = 0  # the same replicates for every run, every report
LEVEL = 0.95


class Evidence(Protocol):
    task: str
    scenes: tuple[str, ...]

    def metrics(self, weights: np.ndarray | None = None) -> dict[str, float]: ...


def scene_weights(n_scenes: int, replicates: int = REPLICATES, seed: int = SEED) -> np.ndarray:
    """(replicates, n_scenes) draw counts: row b says how often replicate b draws each scene."""
    if n_scenes < 2:
        raise InputError(f"bootstrap: needs at least two held-out scenes, got {n_scenes}")
    if replicates < 1:
        raise InputError(f"bootstrap: replicates must be positive, got {replicates}")
    draws = np.random.default_rng(seed).integers(0, n_scenes, size=(replicates, n_scenes))
    weights = np.zeros((replicates, n_scenes), np.int64)
    np.add.at(weights, (np.repeat(np.arange(replicates), n_scenes), draws.reshape(-1)), 1)
    return weights


def replicate_metrics(evidence: Evidence, weights: np.ndarray) -> dict[str, np.ndarray]:
    """Each metric of `evidence` under every row of `weights`: name -> (replicates,)."""
    if weights.shape[1] != len(evidence.scenes):
        raise InputError(f"bootstrap: weights cover {weights.shape[1]} scenes, the evidence {len(evidence.scenes)}")
    values = [evidence.metrics(w) for w in weights]
    return {name: np.array([v[name] for v in values]) for name in values[0]}


@dataclass(frozen=True)
class Interval:
    """A point estimate and its interval; `significant` when the interval excludes 0 (for
    differences)."""

    estimate: float
    low: float
    high: float

    @property
    def significant(self) -> bool:
        return self.low > 0 or self.high < 0


def percentile_interval(estimate: float, replicates: np.ndarray, level: float = LEVEL) -> Interval:
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(replicates, [tail, 100 - tail])
    return Interval(float(estimate), float(low), float(high))


def same_scenes(a: Evidence, b: Evidence) -> bool:
    return a.task == b.task and tuple(a.scenes) == tuple(b.scenes)


def paired_difference(run: Evidence, reference: Evidence, metric: str, replicates: int = REPLICATES,
                      seed: int = SEED) -> Interval:
    """metric(run) - metric(reference) with its paired scene-bootstrap interval. Both must be
    evaluated on the same scenes, in the same order."""
    if not same_scenes(run, reference):
        raise InputError("bootstrap: the two runs were not evaluated on the same held-out scenes")
    weights = scene_weights(len(run.scenes), replicates, seed)
    diff = replicate_metrics(run, weights)[metric] - replicate_metrics(reference, weights)[metric]
    return percentile_interval(run.metrics()[metric] - reference.metrics()[metric], diff)
