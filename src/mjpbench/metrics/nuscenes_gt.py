"""Ground truth in the detection-results format, read from nuScenes tables as the devkit does.

`nuscenes_gt_results` turns a nuScenes dataroot (real or synthetic, v1.0 table layout) into the
`{"meta", "results"}` object `mjpbench eval det` reads as GT.JSON, following the devkit's
`load_gt` and `add_center_dist`: boxes in the global frame, classes by
`category_to_detection_name` (other categories are left out), at most one attribute,
`num_pts` = LiDAR + radar points, velocity from `NuScenes.box_velocity` (centered difference of
the neighbouring annotations, NaN if none or too far apart in time) and `ego_translation` =
translation minus the LIDAR_TOP ego position. Only the tables are read, never sensor data.

Not reproduced: the devkit's bike-rack filter (which drops bicycles and motorcycles inside
`static_object.bicycle_rack` boxes at evaluation time).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mjpbench.data.classes import CATEGORY_TO_DETECTION
from mjpbench.errors import InputError

_TABLES = ("sample", "sample_annotation", "instance", "category", "attribute", "sample_data",
           "calibrated_sensor", "sensor", "ego_pose")
MAX_TIME_DIFF = 1.5  # s, the devkit's box_velocity default (doubled for centered differences)


def _load_tables(table_dir: Path) -> dict[str, list[dict]]:
    tables = {}
    for name in _TABLES:
        path = table_dir / f"{name}.json"
        try:
            tables[name] = json.loads(path.read_text())
        except OSError:
            raise InputError(f"{path}: missing nuScenes table") from None
        except json.JSONDecodeError as err:
            raise InputError(f"{path}: malformed JSON ({err.msg} at line {err.lineno})") from None
    return tables


def _velocity(ann: dict, anns: dict[str, dict], sample_time: dict[str, int]) -> list[float]:
    """xy velocity (m/s) of an annotation, as `NuScenes.box_velocity`."""
    has_prev, has_next = ann["prev"] != "", ann["next"] != ""
    if not has_prev and not has_next:
        return [float("nan")] * 2
    for key in ("prev", "next"):
        if ann[key] and ann[key] not in anns:
            raise InputError(f"sample_annotation.json: {key} '{ann[key]}' of annotation {ann['token']} does not exist")
    first = anns[ann["prev"]] if has_prev else ann
    last = anns[ann["next"]] if has_next else ann
    pos_diff = np.array(last["translation"]) - np.array(first["translation"])
    time_diff = 1e-6 * sample_time[last["sample_token"]] - 1e-6 * sample_time[first["sample_token"]]
    max_diff = MAX_TIME_DIFF * 2 if (has_prev and has_next) else MAX_TIME_DIFF
    if time_diff > max_diff:
        return [float("nan")] * 2
    return (pos_diff / time_diff)[:2].tolist()


def _lidar_ego_positions(t: dict[str, list[dict]]) -> dict[str, list[float]]:
    sensor_channel = {s["token"]: s["channel"] for s in t["sensor"]}
    channel_of_cs = {cs["token"]: sensor_channel[cs["sensor_token"]] for cs in t["calibrated_sensor"]}
    ego_xyz = {e["token"]: e["translation"] for e in t["ego_pose"]}
    return {
        sd["sample_token"]: ego_xyz[sd["ego_pose_token"]]
        for sd in t["sample_data"]
        if sd["is_key_frame"] and channel_of_cs[sd["calibrated_sensor_token"]] == "LIDAR_TOP"
    }


def lidar_ego_positions(dataroot: str | Path, version: str = "v1.0-trainval") -> dict[str, list[float]]:
    """sample token -> ego position (global x, y, z) at the sample's LIDAR_TOP keyframe, the pose
    the devkit's `add_center_dist` measures distances from."""
    return _lidar_ego_positions(_load_tables(Path(dataroot) / version))


def nuscenes_gt_results(
    dataroot: str | Path,
    version: str = "v1.0-trainval",
    sample_tokens: Sequence[str] | None = None,
) -> dict[str, Any]:
    """GT boxes of `sample_tokens` (default: every sample, in table order) in the results format.

    NaN velocities are written as None (JSON null).
    """
    table_dir = Path(dataroot) / version
    if not table_dir.is_dir():
        raise InputError(f"{table_dir}: no such nuScenes table folder")
    t = _load_tables(table_dir)
    samples = {s["token"]: s for s in t["sample"]}
    tokens = list(samples) if sample_tokens is None else list(sample_tokens)
    for token in tokens:
        if token not in samples:
            raise InputError(f"sample_tokens: '{token}' is not in {table_dir / 'sample.json'}")
    sample_time = {s["token"]: s["timestamp"] for s in t["sample"]}
    lidar_pose = _lidar_ego_positions(t)
    category = {c["token"]: c["name"] for c in t["category"]}
    instance_category = {i["token"]: category[i["category_token"]] for i in t["instance"]}
    attribute = {a["token"]: a["name"] for a in t["attribute"]}
    anns = {a["token"]: a for a in t["sample_annotation"]}
    by_sample: dict[str, list[dict]] = {token: [] for token in tokens}
    for ann in t["sample_annotation"]:  # table order, as the devkit's sample['anns']
        if ann["sample_token"] not in by_sample:
            continue
        name = CATEGORY_TO_DETECTION.get(instance_category[ann["instance_token"]])
        if name is None:
            continue
        if len(ann["attribute_tokens"]) > 1:
            raise InputError(f"{table_dir / 'sample_annotation.json'}: annotation {ann['token']} has more than one attribute")
        pose = lidar_pose.get(ann["sample_token"])
        if pose is None:
            raise InputError(f"{table_dir / 'sample_data.json'}: sample {ann['sample_token']} has no LIDAR_TOP keyframe")
        tr = ann["translation"]
        vel = _velocity(ann, anns, sample_time)
        by_sample[ann["sample_token"]].append({
            "sample_token": ann["sample_token"],
            "translation": tr,
            "size": ann["size"],
            "rotation": ann["rotation"],
            "velocity": [None if np.isnan(v) else v for v in vel],
            "ego_translation": [tr[0] - pose[0], tr[1] - pose[1], tr[2] - pose[2]],
            "num_pts": int(ann["num_lidar_pts"] + ann["num_radar_pts"]),
            "detection_name": name,
            "attribute_name": attribute[ann["attribute_tokens"][0]] if ann["attribute_tokens"] else "",
        })
    return {"meta": {"source": str(Path(dataroot)), "version": version}, "results": by_sample}
