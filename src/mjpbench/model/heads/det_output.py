"""Detections in the LiDAR frame -> nuScenes-style result records in the ego frame.

A record carries the nuScenes submission fields (translation, size w/l/h, rotation quaternion
w, x, y, z, velocity vx, vy, detection_name, detection_score, attribute_name), with positions in
the ego frame (LiDAR frame mapped through the sample's `lidar_to_ego`).

The attribute follows mmdet3d's `NuScenesDataset` rule: speed > 0.2 m/s makes vehicles
`vehicle.moving` and cycles `cycle.with_rider`; standing still makes pedestrians
`pedestrian.standing` and buses `vehicle.stopped`; otherwise the class default below.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from torch import Tensor

from mjpbench.data.classes import DETECTION_CLASSES

DEFAULT_ATTRIBUTE: dict[str, str] = {
    "car": "vehicle.parked",
    "pedestrian": "pedestrian.moving",
    "trailer": "vehicle.parked",
    "truck": "vehicle.parked",
    "bus": "vehicle.moving",
    "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked",
    "bicycle": "cycle.without_rider",
    "barrier": "",
    "traffic_cone": "",
}
_VEHICLES = ("car", "construction_vehicle", "bus", "truck", "trailer")
_CYCLES = ("bicycle", "motorcycle")


def default_attribute(name: str, velocity: tuple[float, float]) -> str:
    """The attribute mmdet3d assigns to a detection of class `name` moving at `velocity`."""
    if math.hypot(*velocity) > 0.2:
        if name in _VEHICLES:
            return "vehicle.moving"
        if name in _CYCLES:
            return "cycle.with_rider"
        return DEFAULT_ATTRIBUTE[name]
    if name == "pedestrian":
        return "pedestrian.standing"
    if name == "bus":
        return "vehicle.stopped"
    return DEFAULT_ATTRIBUTE[name]


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by `yaw` about +z."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def to_ego_records(boxes: Tensor, scores: Tensor, labels: Tensor, lidar_to_ego: np.ndarray | Tensor, sample_token: str = "") -> list[dict[str, Any]]:
    """One dict per detection (see module docstring); boxes (K, 9) in the LiDAR frame."""
    t = np.asarray(lidar_to_ego.cpu() if isinstance(lidar_to_ego, Tensor) else lidar_to_ego, dtype=np.float64)
    rot = t[:3, :3]
    b = boxes.detach().cpu().double().numpy().reshape(-1, 9)
    centres = b[:, :3] @ rot.T + t[:3, 3]
    # Headings and velocities are vectors: rotate them (the yaw change is the rotated heading's angle).
    heading = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6]), np.zeros(len(b))], axis=1) @ rot.T
    yaws = np.arctan2(heading[:, 1], heading[:, 0])
    vel = np.concatenate([b[:, 7:9], np.zeros((len(b), 1))], axis=1) @ rot.T
    records = []
    for i in range(len(b)):
        name = DETECTION_CLASSES[int(labels[i])]
        v = (float(vel[i, 0]), float(vel[i, 1]))
        records.append(
            {
                "sample_token": sample_token,
                "translation": tuple(float(x) for x in centres[i]),
                "size": tuple(float(x) for x in b[i, 3:6]),
                "rotation": yaw_quaternion(float(yaws[i])),
                "velocity": v,
                "detection_name": name,
                "detection_score": float(scores[i]),
                "attribute_name": default_attribute(name, v),
            }
        )
    return records
