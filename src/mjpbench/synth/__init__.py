"""The synthetic world: seeded procedural driving scenes rendered to six cameras and a LiDAR.

`generate_sample(preset, seed, index)` is the entry point; `build_world` gives the world itself
(layout, boxes, annotations) for inspection and tests; `realism` compares sweeps with the real
nuScenes sample's statistics.

`WORLD_VERSION` names the revision of the world's code: bump it whenever a change alters what
`generate_sample` returns for some (preset, seed, index), so caches keyed on it
(`mjpbench.data.dataset.cache_path`) never serve samples of an older world.
"""

from mjpbench.synth.generate import generate_sample
from mjpbench.synth.world import build_world

# 1: the first world (no near-sensor points). 2: one LiDAR point per firing, with ego-body returns
# and motion-compensated no-return placeholders (`mjpbench.synth.near_sensor`); the ego roof
# refitted to where the real sample's roof returns lie. 3: vehicles with a front unlike their back
# (light bars, a car's bonnet, a bus's windscreen, a trailer's drawbar), the construction vehicle an
# excavator rather than a yellow truck, backpacks on some pedestrians.
WORLD_VERSION = 3

__all__ = ["WORLD_VERSION", "build_world", "generate_sample"]
