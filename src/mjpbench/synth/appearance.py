"""Colours (camera) and reflectivities (LiDAR intensity, 0..255 like nuScenes) of the world's materials.

Numbers are chosen by eye against nuScenes images and against the real sample's intensity
distribution (median 12, 90th percentile 48, paint and retro-reflectors far above asphalt).
"""

from __future__ import annotations

import numpy as np

from mjpbench.synth import layout

# Ground materials, indexed by the ids in `mjpbench.synth.layout`.
GROUND_COLOR = np.zeros((6, 3))
GROUND_COLOR[layout.TERRAIN] = (0.33, 0.40, 0.22)
GROUND_COLOR[layout.ASPHALT] = (0.25, 0.25, 0.27)
GROUND_COLOR[layout.SIDEWALK] = (0.60, 0.58, 0.54)
GROUND_COLOR[layout.CARPARK] = (0.31, 0.31, 0.32)
GROUND_COLOR[layout.PAINT_WHITE] = (0.88, 0.88, 0.86)
GROUND_COLOR[layout.PAINT_YELLOW] = (0.85, 0.70, 0.18)

GROUND_REFLECTIVITY = np.zeros(6)
GROUND_REFLECTIVITY[layout.TERRAIN] = 9.0
GROUND_REFLECTIVITY[layout.ASPHALT] = 5.0
GROUND_REFLECTIVITY[layout.SIDEWALK] = 16.0
GROUND_REFLECTIVITY[layout.CARPARK] = 6.0
GROUND_REFLECTIVITY[layout.PAINT_WHITE] = 60.0
GROUND_REFLECTIVITY[layout.PAINT_YELLOW] = 50.0

# Box surface textures.
PLAIN, FACADE, FOLIAGE = range(3)

CAR_PAINT = np.array(
    [
        (0.85, 0.85, 0.85),
        (0.08, 0.08, 0.10),
        (0.55, 0.57, 0.60),
        (0.60, 0.08, 0.08),
        (0.10, 0.20, 0.50),
        (0.35, 0.35, 0.38),
        (0.75, 0.70, 0.55),
    ]
)
GLASS = (0.10, 0.13, 0.18)
TYRE = (0.05, 0.05, 0.05)
HEAD_LIGHT = (0.95, 0.95, 0.85)
TAIL_LIGHT = (0.80, 0.05, 0.05)
MACHINE_YELLOW = (0.90, 0.65, 0.10)
BACKPACK = (0.12, 0.12, 0.14)
CLOTHES = np.array(
    [(0.15, 0.15, 0.18), (0.20, 0.25, 0.45), (0.70, 0.10, 0.10), (0.85, 0.85, 0.80), (0.30, 0.40, 0.25), (0.55, 0.45, 0.35)]
)
HIGH_VIS = (0.95, 0.55, 0.05)
SKIN = (0.78, 0.58, 0.46)
BUILDING = np.array(
    [(0.78, 0.74, 0.66), (0.62, 0.62, 0.64), (0.88, 0.87, 0.84), (0.56, 0.32, 0.25), (0.45, 0.55, 0.62), (0.70, 0.66, 0.55)]
)
FOLIAGE_GREEN = np.array([(0.18, 0.32, 0.12), (0.25, 0.40, 0.15), (0.14, 0.26, 0.10)])
BARK = (0.30, 0.22, 0.15)
METAL = (0.45, 0.46, 0.48)
FAR_HAZE = np.array([(0.55, 0.60, 0.66), (0.48, 0.52, 0.56), (0.60, 0.62, 0.64)])

SKY_HORIZON = np.array([0.80, 0.85, 0.90])
SKY_ZENITH = np.array([0.35, 0.55, 0.85])
HAZE = np.array([0.75, 0.78, 0.82])
FOG_DISTANCE = 260.0  # metres at which a colour has faded 63 % into the haze
