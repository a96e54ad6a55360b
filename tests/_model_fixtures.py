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
