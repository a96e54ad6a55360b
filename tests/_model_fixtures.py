"""Shared by the model tests: the `tiny` preset (the architecture at toy size, for tests) and
cached synthetic samples rendered for it, so whole-model tests stay fast on one CPU core."""

from __future__ import annotations

from functools import lru_cache

from mjpbench.data.sample import Sample
from mjpbench.presets import TINY

__all__ = ["TINY", "synthetic_sample"]


@lru_cache(maxsize=4)
def synthetic_sample(index: int = 0) -> Sample:
    from mjpbench.synth import generate_sample

    return generate_sample(TINY, seed=0, index=index)


def training_samples(cache, preset, n_train: int = 2, n_val: int = 1):
    """(train, val) lists of synthetic samples of `preset` rendered into `cache` (seed 0)."""
    from mjpbench.data.dataset import SceneDataset

    train = SceneDataset.synthetic(preset, 0, "train", n_train, cache_dir=cache)
    val = SceneDataset.synthetic(preset, 0, "val", n_val, cache_dir=cache)
    return [train[i] for i in range(n_train)], [val[i] for i in range(n_val)]
