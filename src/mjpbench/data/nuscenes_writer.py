"""Writer: export `Sample`s as a nuScenes v1.0 dataroot that `mjpbench.data.nuscenes` reads back.

Layout written (the official one, plus two documented extensions, see `README_TEXT`):

    <out>/<version>/{13 tables}.json
    <out>/samples/CAM_*/<sample>__<CAM>__<timestamp>.jpg      JPEG quality 95
    <out>/samples/LIDAR_TOP/<sample>__LIDAR_TOP__<timestamp>.pcd.bin
    <out>/maps_raster/<sample_token>.npz                       when the sample has a map raster
    <out>/README.md

The whole dataroot is first written into a hidden sibling folder `.<name>.tmp-<pid>` and renamed
into place at the end, so an interrupted write never leaves a folder at `out` that reads as
complete. Tokens are kept where the sample carries them and otherwise derived (md5) from the
sample token, so writing the same samples twice gives identical tables.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from mjpbench.data.classes import (
    ATTRIBUTES,
    CAMERAS,
    DETECTION_TO_CATEGORY,
    IGNORED_CLASS,
    LIDAR,
    MAP_LAYERS,
)
from mjpbench.data.geometry import invert_transform, matrix_to_quaternion, yaw_to_matrix
from mjpbench.data.nuscenes import MAP_RASTER_DIR, SYNTHETIC_LOGFILE, TABLES
from mjpbench.data.sample import Sample
from mjpbench.errors import InputError

JPEG_QUALITY = 95  # with 4:4:4 chroma: mean abs error ~2.5 grey levels on the (noisy) small-preset renders
# Category written for boxes without a detection class (the reader maps it back to IGNORED_CLASS).
IGNORED_CATEGORY = "movable_object.pushable_pullable"
DEFAULT_VISIBILITY = "4"  # synthetic objects have no visibility label; nuScenes' most common one

# The nuScenes v1.0 vocabularies (names and channels as released; tokens are ours, derived from
# the names, because readers join on tokens within one dataroot and never compare across them).
CATEGORIES: tuple[str, ...] = (
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.wheelchair",
    "human.pedestrian.stroller",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.construction_worker",
    "animal",
    "vehicle.car",
    "vehicle.motorcycle",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.truck",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.trailer",
    "movable_object.barrier",
    "movable_object.trafficcone",
    "movable_object.pushable_pullable",
    "movable_object.debris",
    "static_object.bicycle_rack",
)
SENSORS: tuple[tuple[str, str], ...] = tuple((c, "camera") for c in CAMERAS) + ((LIDAR, "lidar"),) + tuple(
    (r, "radar")
    for r in ("RADAR_FRONT", "RADAR_FRONT_LEFT", "RADAR_FRONT_RIGHT", "RADAR_BACK_LEFT", "RADAR_BACK_RIGHT")
)
VISIBILITY: tuple[tuple[str, str, str], ...] = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)

README_TEXT = """# Synthetic nuScenes-format dataroot (written by mjpbench)

This folder follows the nuScenes v1.0 layout: the 13 tables in `{version}/`, keyframe JPEGs in
`samples/CAM_*/` and LiDAR sweeps in `samples/LIDAR_TOP/*.pcd.bin` (float32 x 5 per point: x, y,
z, intensity, ring index, in the LiDAR frame). Every sample is a keyframe; there are no sweeps,
radar, CAN bus or map images. Annotation translations are gravity centres in the global frame,
`size` is [w, l, h], as in nuScenes.

Two extensions, both ignored by the nuScenes devkit:

* `sample_annotation.velocity`: [vx, vy, vz] in m/s in the global frame, or null when unknown.
  The synthetic objects of one sample have no prev/next annotations to difference, so the
  velocity is stored; mjpbench's reader uses it only when prev and next are both empty.
* `{raster_dir}/<sample_token>.npz`: the BEV map raster of each sample, in the LiDAR frame, with
  arrays `layers` (bool, shape (6, H, W), layer order `layer_names`), `layer_names`
  ({layers}), `x_min`, `y_min` (metres) and `resolution` (metres per cell). Cell (c, i, j)
  covers the square centred at x = x_min + (j + 0.5) * resolution, y = y_min + (i + 0.5) * resolution.

Visibility is not modelled: every annotation has visibility token "4". Boxes without a detection
class are written as `{ignored}`.
"""


def _token(*parts: object) -> str:
    """A 32-hex token derived from its parts, nuScenes' token shape."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def _pose_record(token: str, transform: np.ndarray) -> dict[str, Any]:
    return {
        "token": token,
        "translation": [float(v) for v in transform[:3, 3]],
        "rotation": [float(v) for v in matrix_to_quaternion(transform[:3, :3])],
    }


def _write_json(path: Path, rows: list[dict[str, Any]]) -> None:
    # allow_nan=False: NaN is not JSON, and a reader in another language would reject the file.
    path.write_text(json.dumps(rows, indent=0, allow_nan=False))


class _Tables:
    """Accumulates the 13 tables while samples stream in."""

    def __init__(self, version: str) -> None:
        self.version = version
        self.rows: dict[str, list[dict[str, Any]]] = {t: [] for t in TABLES}
        self.category_token = {name: _token("category", name) for name in CATEGORIES}
        self.attribute_token = {name: _token("attribute", name) for name in ATTRIBUTES}
        self.sensor_token = {channel: _token("sensor", channel) for channel, _ in SENSORS}
        self.rows["category"] = [{"token": self.category_token[n], "name": n, "description": ""} for n in CATEGORIES]
        self.rows["attribute"] = [{"token": self.attribute_token[n], "name": n, "description": ""} for n in ATTRIBUTES]
        self.rows["sensor"] = [{"token": self.sensor_token[c], "channel": c, "modality": m} for c, m in SENSORS]
        self.rows["visibility"] = [{"token": t, "level": lv, "description": d} for t, lv, d in VISIBILITY]
        self.log_token = _token("log", version)
        self.rows["log"] = [
            {"token": self.log_token, "logfile": SYNTHETIC_LOGFILE, "vehicle": "synthetic", "date_captured": "", "location": "synthetic"}
        ]
        self.rows["map"] = [{"token": _token("map", version), "category": "semantic_prior", "filename": "", "log_tokens": [self.log_token]}]
        self.scenes: dict[str, dict[str, Any]] = {}  # scene name -> record
        self.last_sample: dict[str, dict[str, Any]] = {}  # scene name -> its latest sample record
        self.sample_tokens: set[str] = set()


def _check_calibration(sample: Sample) -> None:
    # Only the calibrated_sensor and ego_pose records are stored, so a camera's lidar_to_camera must
    # be the chain the reader rebuilds from them, or the written dataroot would silently differ.
    lidar_to_global = sample.ego_to_global @ sample.lidar_to_ego
    for cam in sample.cameras:
        chain = invert_transform(cam.ego_to_global @ cam.camera_to_ego) @ lidar_to_global
        if not np.allclose(chain, cam.lidar_to_camera, atol=1e-6):
            raise ValueError(
                f"sample {sample.token!r} {cam.name}: lidar_to_camera differs from "
                "inv(ego_to_global @ camera_to_ego) @ ego_to_global(lidar) @ lidar_to_ego"
            )


def _add_sample(tables: _Tables, sample: Sample, index: int, staging: Path) -> None:
    token = sample.token or _token("sample", index)
    if token in tables.sample_tokens:
        raise ValueError(f"sample token {token!r} appears twice")
    tables.sample_tokens.add(token)
    _check_calibration(sample)
    rows = tables.rows

    scene_name = sample.scene or f"scene-{index:04d}"
    scene = tables.scenes.get(scene_name)
    if scene is None:
        scene = {
            "token": _token("scene", scene_name),
            "log_token": tables.log_token,
            "nbr_samples": 0,
            "first_sample_token": token,
            "last_sample_token": token,
            "name": scene_name,
            "description": "synthetic scene",
        }
        tables.scenes[scene_name] = scene
        rows["scene"].append(scene)
    record = {"token": token, "timestamp": int(sample.timestamp), "prev": "", "next": "", "scene_token": scene["token"]}
    previous = tables.last_sample.get(scene_name)
    if previous is not None:
        previous["next"] = token
        record["prev"] = previous["token"]
    tables.last_sample[scene_name] = record
    scene["nbr_samples"] += 1
    scene["last_sample_token"] = token
    rows["sample"].append(record)

    def add_sensor(channel: str, sd_token: str, timestamp: int, sensor_to_ego: np.ndarray, ego_to_global: np.ndarray,
                   filename: str, fileformat: str, intrinsic: list[list[float]], width: int, height: int,
                   key_frame: bool = True) -> dict:
        # One calibrated_sensor per sample_data keeps every sample's own calibration exact; the
        # ego_pose shares the sample_data token as in the nuScenes release.
        cs = _pose_record(_token("calibrated_sensor", sd_token), sensor_to_ego)
        cs["sensor_token"] = tables.sensor_token[channel]
        cs["camera_intrinsic"] = intrinsic
        rows["calibrated_sensor"].append(cs)
        pose = _pose_record(sd_token, ego_to_global)
        pose["timestamp"] = timestamp
        rows["ego_pose"].append(pose)
        rows["sample_data"].append(
            {
                "token": sd_token,
                "sample_token": token,
                "ego_pose_token": sd_token,
                "calibrated_sensor_token": cs["token"],
                "timestamp": timestamp,
                "fileformat": fileformat,
                "is_key_frame": key_frame,
                "height": height,
                "width": width,
                "filename": filename,
                "prev": "",
                "next": "",
            }
        )
        return rows["sample_data"][-1]

    for cam in sample.cameras:
        if cam.image.dtype != np.uint8 or cam.image.ndim != 3 or cam.image.shape[2] != 3:
            raise ValueError(f"sample {token!r} {cam.name}: image must be (H, W, 3) uint8, got {cam.image.dtype} {cam.image.shape}")
        filename = f"samples/{cam.name}/{token}__{cam.name}__{int(cam.timestamp)}.jpg"
        # 4:4:4 chroma: the default 4:2:0 halves colour resolution, which at the small preset
        # (256 px wide) visibly smears thin coloured markings and object edges.
        Image.fromarray(cam.image).save(staging / filename, quality=JPEG_QUALITY, subsampling=0)
        width, height = cam.size
        add_sensor(cam.name, cam.token or _token("sample_data", token, cam.name), int(cam.timestamp), cam.camera_to_ego,
                   cam.ego_to_global, filename, "jpg", [[float(v) for v in row] for row in cam.intrinsic], width, height)

    filename = f"samples/{LIDAR}/{token}__{LIDAR}__{int(sample.timestamp)}.pcd.bin"
    (staging / filename).write_bytes(np.ascontiguousarray(sample.points, dtype="<f4").tobytes())
    later = add_sensor(LIDAR, sample.lidar_token or _token("sample_data", token, LIDAR), int(sample.timestamp),
                       sample.lidar_to_ego, sample.ego_to_global, filename, "pcd", [], 0, 0)
    # Earlier sweeps as nuScenes keeps them: non-key sample_data chained by prev / next, each file
    # in its own sensor frame, its ego pose the one that puts the sensor where the sweep lies.
    lidar_to_global = sample.ego_to_global @ sample.lidar_to_ego
    for j, sweep in enumerate(sample.sweeps or ()):
        time_us = int(sample.timestamp) - int(round(sweep.time_lag * 1e6))
        sweep_file = sweep.filename or f"sweeps/{LIDAR}/{token}__{LIDAR}__{time_us}.pcd.bin"
        (staging / sweep_file).parent.mkdir(parents=True, exist_ok=True)
        (staging / sweep_file).write_bytes(np.ascontiguousarray(sweep.points, dtype="<f4").tobytes())
        ego_to_global = lidar_to_global @ sweep.sensor_to_lidar @ invert_transform(sample.lidar_to_ego)
        record = add_sensor(LIDAR, sweep.token or _token("sample_data", token, LIDAR, j), time_us, sample.lidar_to_ego,
                            ego_to_global, sweep_file, "pcd", [], 0, 0, key_frame=False)
        later["prev"], record["next"] = record["token"], later["token"]
        later = record

    rot = lidar_to_global[:3, :3]
    boxes = sample.boxes
    for i in range(len(boxes)):
        ann_token = boxes.tokens[i] if i < len(boxes.tokens) and boxes.tokens[i] else _token("sample_annotation", token, i)
        name = boxes.names[i]
        category = IGNORED_CATEGORY if name == IGNORED_CLASS else DETECTION_TO_CATEGORY.get(name)
        if category is None:
            raise ValueError(f"sample {token!r} box {i}: unknown class {name!r}")
        attribute = boxes.attributes[i]
        if attribute and attribute not in tables.attribute_token:
            raise ValueError(f"sample {token!r} box {i}: unknown attribute {attribute!r}")
        instance_token = _token("instance", ann_token)
        rows["instance"].append(
            {
                "token": instance_token,
                "category_token": tables.category_token[category],
                "nbr_annotations": 1,
                "first_annotation_token": ann_token,
                "last_annotation_token": ann_token,
            }
        )
        velocity = boxes.velocity[i]
        rows["sample_annotation"].append(
            {
                "token": ann_token,
                "sample_token": token,
                "instance_token": instance_token,
                "visibility_token": DEFAULT_VISIBILITY,
                "attribute_tokens": [tables.attribute_token[attribute]] if attribute else [],
                "translation": [float(v) for v in rot @ boxes.center[i] + lidar_to_global[:3, 3]],
                "size": [float(v) for v in boxes.size[i]],
                "rotation": [float(v) for v in matrix_to_quaternion(rot @ yaw_to_matrix(float(boxes.yaw[i])))],
                "prev": "",
                "next": "",
                "num_lidar_pts": int(boxes.num_pts[i]),
                "num_radar_pts": 0,
                "velocity": [float(v) for v in rot @ np.array([velocity[0], velocity[1], 0.0])]
                if np.all(np.isfinite(velocity))
                else None,
            }
        )

    if sample.bev_map is not None:
        m = sample.bev_map
        np.savez_compressed(
            staging / MAP_RASTER_DIR / f"{token}.npz",
            layers=m.layers.astype(bool),
            layer_names=np.array(MAP_LAYERS),
            x_min=np.float64(m.x_min),
            y_min=np.float64(m.y_min),
            resolution=np.float64(m.resolution),
        )


def write_dataroot(samples: Iterable[Sample], out: Path | str, version: str = "v1.0-synthetic", overwrite: bool = False) -> int:
    """Write `samples` as a nuScenes dataroot at `out`; returns the number of samples written.

    `samples` may be a generator: each sample's files are written as it arrives and only the
    tables are kept in memory. `out` must not exist unless `overwrite` (then it is replaced only
    once the new dataroot is complete). Raises InputError for an unusable `out`.
    """
    out = Path(out)
    if not version.startswith("v1.0-"):
        raise InputError(f"version {version!r}: must start with 'v1.0-'")
    if out.exists() and not overwrite:
        raise InputError(f"{out}: already exists (choose a new folder or overwrite)")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not out.parent.is_dir():
        raise InputError(f"{out.parent}: folder not found")

    staging = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    try:
        for sub in [*(f"samples/{c}" for c in CAMERAS), f"samples/{LIDAR}", MAP_RASTER_DIR, version]:
            (staging / sub).mkdir(parents=True)
        tables = _Tables(version)
        count = 0
        for index, sample in enumerate(samples):
            _add_sample(tables, sample, index, staging)
            count += 1
        for name in TABLES:
            _write_json(staging / version / f"{name}.json", tables.rows[name])
        (staging / "README.md").write_text(
            README_TEXT.format(version=version, raster_dir=MAP_RASTER_DIR, layers=", ".join(MAP_LAYERS), ignored=IGNORED_CATEGORY)
        )
        if out.exists():
            # Replace only now that the new dataroot is whole; the old one is removed after the swap.
            trash = out.parent / f".{out.name}.old-{os.getpid()}"
            os.replace(out, trash)
            os.replace(staging, out)
            shutil.rmtree(trash)
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return count
