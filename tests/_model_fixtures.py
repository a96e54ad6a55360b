"""Shared by the model tests: a tiny preset (the small preset's grids, minimal widths) and
cached synthetic samples, so whole-model tests stay fast on one CPU core."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

from mjpbench.data.sample import Sample
from mjpbench.presets import SMALL, Preset

TINY: Preset = replace(
    SMALL,
    name="tiny",
    model=replace(
        SMALL.model,
        deit_dim=16,
        deit_depth=1,
        deit_heads=2,
        camera_bev_channels=8,
        sparse_base_channels=4,
        sparse_channels=((4, 4, 8), (8, 8, 8), (8, 8, 8), (8, 8)),
        fused_channels=16,
        second_channels=(16, 16),
        second_layers=(1, 1),
        fpn_channels=16,
        head_channels=8,
        seg_head_channels=8,
        predictor_blocks=(1, 1, 1, 1),
        predictor_widths=(8, 8, 8, 8),
    ),
)


@lru_cache(maxsize=4)
def synthetic_sample(index: int = 0) -> Sample:
    from mjpbench.synth import generate_sample

    return generate_sample(SMALL, seed=0, index=index)
