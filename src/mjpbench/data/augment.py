"""Training-time data aids of the field: global flip / rotation / scaling in the LiDAR frame with
every label and the camera geometry kept consistent, and class-balanced sampling (CBGS).

Global transform (BEVFusion's `GlobalRotScaleTrans` + `RandomFlip3D`, as its nuScenes configs set
them: rotation in [-22.5°, 22.5°], scale in [0.9, 1.1], flips along both BEV axes). One matrix A
maps the sample's LiDAR frame to the augmented one; points, box centres, sizes, headings and
velocities move with it, the map raster is read through A⁻¹, and every camera's
`lidar_to_camera` becomes `lidar_to_camera @ A⁻¹`, so an augmented point still projects to the
pixel the original point did: images stay untouched and the camera-to-BEV lift lands in the
augmented frame, as BEVFusion's `lidar_aug_matrix` does.

CBGS (Zhu et al. 2019, mmdet3d's `CBGSDataset`): each class's samples are resampled with
replacement so that every class holds about 1/C of the epoch's sample slots; rare classes
(bicycles, construction vehicles) are seen far more often.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from mjpbench.data.classes import DETECTION_CLASSES
from mjpbench.data.sample import Boxes, MapRaster, Sample


@dataclass(frozen=True)
class GlobalAugment:
    rotation: float = math.pi / 8  # radians, uniform in [-rotation, rotation]
    scale: tuple[float, float] = (0.9, 1.1)
    flip: bool = True  # each BEV axis flipped with probability 1/2


def draw_transform(rng: np.random.Generator, aug: GlobalAugment) -> np.ndarray:
    """A (4, 4) LiDAR -> augmented-LiDAR matrix: flips, then rotation about z, then scaling."""
    mirror_x, mirror_y = (rng.random(2) < 0.5) if aug.flip else (False, False)
    angle = rng.uniform(-aug.rotation, aug.rotation)
    s = rng.uniform(*aug.scale)
    flips = np.diag([-1.0 if mirror_x else 1.0, -1.0 if mirror_y else 1.0, 1.0])  # x -> -x, y -> -y
    c, si = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    out = np.eye(4)
    out[:3, :3] = s * rot @ flips
    return out


def transform_sample(sample: Sample, a: np.ndarray) -> Sample:
    """`sample` seen through the similarity `a` (rotation about z, BEV flips, uniform scale)."""
    linear = a[:3, :3]
    scale = float(np.cbrt(abs(np.linalg.det(linear))))
    points = _transform_points(sample.points, a)
    # A sweep's points stay as its file holds them; where its sensor lies moves with the frame.
    sweeps = None if sample.sweeps is None else tuple(replace(s, sensor_to_lidar=a @ s.sensor_to_lidar) for s in sample.sweeps)
    inverse = np.linalg.inv(a)
    cameras = [replace(cam, lidar_to_camera=cam.lidar_to_camera @ inverse) for cam in sample.cameras]
    bev_map = None if sample.bev_map is None else replace(sample.bev_map, lidar_to_map=_raster_frame(sample.bev_map) @ inverse)
    return replace(sample, points=points, sweeps=sweeps, cameras=cameras, boxes=_transform_boxes(sample.boxes, a, scale),
                   lidar_to_ego=sample.lidar_to_ego @ inverse, bev_map=bev_map)


def _transform_points(points: np.ndarray, a: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, :3] = (points[:, :3].astype(np.float64) @ a[:3, :3].T + a[:3, 3]).astype(np.float32)
    return out


def _raster_frame(raster: MapRaster) -> np.ndarray:
    return np.eye(4) if raster.lidar_to_map is None else raster.lidar_to_map


def _transform_boxes(boxes: Boxes, a: np.ndarray, scale: float) -> Boxes:
    linear = a[:3, :3] / scale  # the rotation-and-flips part
    heading = np.stack([np.cos(boxes.yaw), np.sin(boxes.yaw)], axis=1) @ linear[:2, :2].T
    return replace(
        boxes,
        center=boxes.center @ a[:3, :3].T + a[:3, 3],
        size=boxes.size * scale,
        yaw=np.arctan2(heading[:, 1], heading[:, 0]),
        velocity=boxes.velocity @ (scale * linear[:2, :2]).T,  # NaN (unknown) stays NaN
    )


def class_balanced_indices(class_sets: Sequence[set[str]], rng: np.random.Generator) -> list[int]:
    """One CBGS epoch: sample indices, each class's samples drawn with replacement in proportion
    (1/C) / (its share of all (sample, class) pairs); classes no sample holds are skipped."""
    by_class = {name: [i for i, names in enumerate(class_sets) if name in names] for name in DETECTION_CLASSES}
    by_class = {name: idx for name, idx in by_class.items() if idx}
    if not by_class:
        return list(range(len(class_sets)))
    total = sum(len(idx) for idx in by_class.values())
    fraction = 1.0 / len(by_class)
    out: list[int] = []
    for name in DETECTION_CLASSES:
        idx = by_class.get(name)
        if idx:
            ratio = fraction / (len(idx) / total)
            out += rng.choice(idx, int(len(idx) * ratio)).tolist()
    return out
