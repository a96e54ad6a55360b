"""The synthetic world: seeded procedural driving scenes rendered to six cameras and a LiDAR.

`generate_sample(preset, seed, index)` is the entry point; `build_world` gives the world itself
(layout, boxes, annotations) for inspection and tests; `realism` compares sweeps with the real
nuScenes sample's statistics.
"""

from mjpbench.synth.generate import generate_sample
from mjpbench.synth.world import build_world

__all__ = ["build_world", "generate_sample"]
