"""Reader for nuScenes v1.0 dataroots (real ones and those `nuscenes_writer` exports).

Implements the official 13-table layout directly (no devkit): a dataroot holds
`<version>/<table>.json` for the tables in `TABLES` and the keyframe files under `samples/`.
`read_dataroot` loads and indexes the tables; `load_sample` assembles one keyframe into a
`mjpbench.data.sample.Sample`:

* six cameras + LIDAR_TOP from the sample's keyframe `sample_data` records;
* each sensor's `calibrated_sensor` and its *own* `ego_pose` (a camera fires a few ms away from
  the LiDAR, so the ego moved); lidar->camera goes through the global frame exactly as the devkit
  does: cam <- ego(t_cam) <- global <- ego(t_lidar) <- lidar;
* annotations moved from the global frame into the LiDAR frame (ego pose at the LiDAR timestamp);
  velocity like devkit `box_velocity` from the prev/next annotations, NaN when neither exists.

Extensions read from synthetic dataroots (documented in the README the writer writes):
`sample_annotation.velocity` (global m/s; used only when prev/next are both empty) and the map
raster side folder `maps_raster/<sample_token>.npz`. Real dataroots have neither, so their
`Sample.bev_map` is None.

Example:
    >>> db = read_dataroot(Path("shared/nuscenes-sample"))  # doctest: +SKIP
    >>> sample = load_sample(db, 0)  # doctest: +SKIP
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from mjpbench.data.classes import CAMERAS, CATEGORY_TO_DETECTION, IGNORED_CLASS, LIDAR, MAP_LAYERS
from mjpbench.data.geometry import invert_transform, matrix_to_yaw, quaternion_to_matrix, transform_from_pose
from mjpbench.data.sample import Boxes, CameraView, MapRaster, Sample, Sweep
from mjpbench.errors import InputError
from mjpbench.presets import LIDAR_SWEEP_PERIOD_S

TABLES: tuple[str, ...] = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)

MAP_RASTER_DIR = "maps_raster"  # side folder of synthetic dataroots (see nuscenes_writer)
POINT_DIM = 5  # x, y, z, intensity, ring index: float32 each, 20 bytes per point
SYNTHETIC_LOGFILE = "mjpbench-synthetic"  # log.logfile of dataroots nuscenes_writer writes
MAX_VELOCITY_TIME_DIFF = 1.5  # seconds, devkit `box_velocity` default


Record = dict[str, Any]


@dataclass
class NuScenesDB:
    """The indexed tables of one dataroot. `len(db)` counts samples; iterating yields sample
    tokens in `sample.json` order, which is also the order of integer indices."""

    dataroot: Path
    version: str
    tables: dict[str, dict[str, Record]]  # table -> token -> record
    sample_tokens: list[str]
    # sample token -> channel -> keyframe sample_data token
    keyframes: dict[str, dict[str, str]] = dataclass_field(default_factory=dict)
    # sample token -> its annotation tokens, in table order
    annotations: dict[str, list[str]] = dataclass_field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.sample_tokens)

    def __iter__(self) -> Iterator[str]:
        return iter(self.sample_tokens)

    def table_path(self, table: str) -> str:
        """The table's file relative to the dataroot, as error messages name it."""
        return f"{self.version}/{table}.json"

    def get(self, table: str, token: str, referenced_by: str = "") -> Record:
        """The record of `table` with `token`; an InputError naming the table file otherwise."""
        try:
            return self.tables[table][token]
        except KeyError:
            where = f" (referenced by {referenced_by})" if referenced_by else ""
            raise InputError(f"{self.table_path(table)}: no record with token {token!r}{where}") from None

    def field(self, table: str, record: Record, name: str) -> Any:
        """`record[name]`; an InputError naming the table file, the record and the field otherwise."""
        try:
            return record[name]
        except KeyError:
            raise InputError(
                f"{self.table_path(table)}: record {record.get('token', '?')!r} is missing field {name!r}"
            ) from None

    def vector(self, table: str, record: Record, name: str, length: int) -> np.ndarray:
        """A numeric field of fixed length as float64."""
        value = self.field(table, record, name)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != (length,) or not np.all(np.isfinite(arr)):
            raise InputError(
                f"{self.table_path(table)}: record {record.get('token', '?')!r} field {name!r} must be "
                f"{length} finite numbers, got {value!r}"
            )
        return arr

    def sample_index(self, key: int | str) -> str:
        """Sample token for an integer index or a token; InputError when out of range or unknown."""
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if not 0 <= key < len(self.sample_tokens):
                raise InputError(f"index {key}: out of range, the dataroot has {len(self.sample_tokens)} samples")
            return self.sample_tokens[int(key)]
        if key not in self.tables["sample"]:
            raise InputError(f"sample {key!r}: not found in {self.table_path('sample')}")
        return str(key)


def detect_version(dataroot: Path) -> str:
    """The single `v1.0-*` folder of a dataroot; InputError if there is none or several."""
    found = sorted(p.name for p in dataroot.iterdir() if p.is_dir() and p.name.startswith("v1.0-"))
    if len(found) != 1:
        what = "no v1.0-* table folder" if not found else f"several table folders ({', '.join(found)}); pass a version"
        raise InputError(f"{dataroot}: {what}")
    return found[0]


def _load_table(path: Path, table: str) -> dict[str, Record]:
    if not path.is_file():
        raise InputError(f"{path}: missing table {table!r}")
    try:
        with path.open("rb") as fh:
            rows = json.load(fh)
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: malformed JSON ({err.msg} at line {err.lineno} column {err.colno})") from None
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not UTF-8 text ({err.reason})") from None
    if not isinstance(rows, list):
        raise InputError(f"{path}: expected a JSON list of records, got {type(rows).__name__}")
    by_token: dict[str, Record] = {}
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise InputError(f"{path}: record {i} is a {type(row).__name__}, expected an object")
        if "token" not in row:
            raise InputError(f"{path}: record {i} is missing field 'token'")
        by_token[str(row["token"])] = row
    return by_token


def read_dataroot(dataroot: Path | str, version: str | None = None) -> NuScenesDB:
    """Load and index the 13 tables of a nuScenes v1.0 dataroot.

    `version` names the table folder (e.g. "v1.0-mini"); None picks the only `v1.0-*` folder.
    Raises InputError naming the file or field for a missing dataroot, a missing or malformed
    table, or a keyframe record missing the fields the index needs.
    """
    root = Path(dataroot)
    if not root.is_dir():
        raise InputError(f"{root}: dataroot not found")
    if version is None:
        version = detect_version(root)
    elif not (root / version).is_dir():
        raise InputError(f"{root / version}: table folder not found")
    tables = {t: _load_table(root / version / f"{t}.json", t) for t in TABLES}
    db = NuScenesDB(dataroot=root, version=version, tables=tables, sample_tokens=list(tables["sample"]))

    # Keyframe index: sample_data -> calibrated_sensor -> sensor.channel. Sweeps are skipped.
    for sd in tables["sample_data"].values():
        if not db.field("sample_data", sd, "is_key_frame"):
            continue
        sample_token = db.field("sample_data", sd, "sample_token")
        cs = db.get("calibrated_sensor", db.field("sample_data", sd, "calibrated_sensor_token"), f"sample_data {sd['token']!r}")
        sensor = db.get("sensor", db.field("calibrated_sensor", cs, "sensor_token"), f"calibrated_sensor {cs['token']!r}")
        db.keyframes.setdefault(sample_token, {})[db.field("sensor", sensor, "channel")] = sd["token"]
    for ann in tables["sample_annotation"].values():
        db.annotations.setdefault(db.field("sample_annotation", ann, "sample_token"), []).append(ann["token"])
    return db


def _pose(db: NuScenesDB, table: str, record: Record) -> np.ndarray:
    return transform_from_pose(db.vector(table, record, "translation", 3), db.vector(table, record, "rotation", 4))


def _sensor_record(db: NuScenesDB, sample_token: str, channel: str) -> tuple[Record, np.ndarray, np.ndarray, Record]:
    """(sample_data, sensor_to_ego, ego_to_global, calibrated_sensor) of a sample's keyframe."""
    try:
        sd_token = db.keyframes[sample_token][channel]
    except KeyError:
        raise InputError(f"{db.table_path('sample_data')}: sample {sample_token!r} has no {channel} keyframe") from None
    sd = db.tables["sample_data"][sd_token]
    where = f"sample_data {sd_token!r}"
    cs = db.get("calibrated_sensor", db.field("sample_data", sd, "calibrated_sensor_token"), where)
    pose = db.get("ego_pose", db.field("sample_data", sd, "ego_pose_token"), where)
    return sd, _pose(db, "calibrated_sensor", cs), _pose(db, "ego_pose", pose), cs


def _data_path(db: NuScenesDB, sd: Record) -> Path:
    return db.dataroot / str(db.field("sample_data", sd, "filename"))


def read_points(path: Path) -> np.ndarray:
    """(N, 5) float32 points of a nuScenes `.pcd.bin`; InputError if missing or not N x 20 bytes."""
    if not path.is_file():
        raise InputError(f"{path}: missing LiDAR file")
    raw = path.read_bytes()
    if len(raw) % (4 * POINT_DIM) != 0:
        raise InputError(f"{path}: size {len(raw)} bytes is not a multiple of {4 * POINT_DIM} (5 float32 per point)")
    return np.frombuffer(raw, dtype="<f4").reshape(-1, POINT_DIM).astype(np.float32)


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB image; InputError if missing or unreadable."""
    if not path.is_file():
        raise InputError(f"{path}: missing image file")
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError) as err:
        raise InputError(f"{path}: unreadable image ({err})") from None


def read_map_raster(path: Path) -> MapRaster:
    """A map raster from the synthetic side folder (format in nuscenes_writer.README_TEXT)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = tuple(str(n) for n in npz["layer_names"])
            raster = MapRaster(
                layers=npz["layers"].astype(bool),
                x_min=float(npz["x_min"]),
                y_min=float(npz["y_min"]),
                resolution=float(npz["resolution"]),
            )
    except (OSError, KeyError, ValueError) as err:
        raise InputError(f"{path}: unreadable map raster ({err})") from None
    if names != MAP_LAYERS:
        raise InputError(f"{path}: layer_names {names} differ from {MAP_LAYERS}")
    return raster


def detection_name(db: NuScenesDB, annotation: Record) -> str:
    """Detection class of an annotation (devkit mapping), `IGNORED_CLASS` for other categories."""
    where = f"sample_annotation {annotation['token']!r}"
    instance = db.get("instance", db.field("sample_annotation", annotation, "instance_token"), where)
    category = db.get("category", db.field("instance", instance, "category_token"), f"instance {instance['token']!r}")
    return CATEGORY_TO_DETECTION.get(db.field("category", category, "name"), IGNORED_CLASS)


def category_name(db: NuScenesDB, annotation: Record) -> str:
    """General nuScenes category of an annotation (e.g. "vehicle.car")."""
    instance = db.get("instance", db.field("sample_annotation", annotation, "instance_token"))
    return str(db.field("category", db.get("category", db.field("instance", instance, "category_token")), "name"))


def _annotation_time(db: NuScenesDB, annotation: Record) -> float:
    sample = db.get("sample", db.field("sample_annotation", annotation, "sample_token"))
    return 1e-6 * float(db.field("sample", sample, "timestamp"))


def box_velocity_global(db: NuScenesDB, annotation: Record) -> np.ndarray:
    """(3,) global velocity like devkit `NuScenes.box_velocity`: finite difference over the
    neighbouring annotations (prev/next, or self where one is missing), NaN when neither exists or
    they are too far apart in time. Falls back to the synthetic `velocity` field when present."""
    prev_token = annotation.get("prev", "") or ""
    next_token = annotation.get("next", "") or ""
    if not prev_token and not next_token:
        stored = annotation.get("velocity")
        if stored is None:
            return np.full(3, np.nan)
        return db.vector("sample_annotation", annotation, "velocity", 3)
    first = db.get("sample_annotation", prev_token) if prev_token else annotation
    last = db.get("sample_annotation", next_token) if next_token else annotation
    dt = _annotation_time(db, last) - _annotation_time(db, first)
    max_dt = MAX_VELOCITY_TIME_DIFF * (2 if prev_token and next_token else 1)
    if dt > max_dt or dt <= 0:
        return np.full(3, np.nan)
    return (db.vector("sample_annotation", last, "translation", 3) - db.vector("sample_annotation", first, "translation", 3)) / dt


def annotations_of(db: NuScenesDB, sample_token: str) -> list[Record]:
    """The sample's annotations in table order."""
    return [db.tables["sample_annotation"][t] for t in db.annotations.get(sample_token, [])]


def _boxes(db: NuScenesDB, annotations: list[Record], global_to_lidar: np.ndarray) -> Boxes:
    if not annotations:
        return Boxes.empty()
    for record in db.tables["attribute"].values():
        db.field("attribute", record, "name")  # validated once, used per box below
    rot = global_to_lidar[:3, :3]
    centers, sizes, yaws, velocities, names, attributes, num_pts, tokens = [], [], [], [], [], [], [], []
    for ann in annotations:
        table = "sample_annotation"
        centers.append(rot @ db.vector(table, ann, "translation", 3) + global_to_lidar[:3, 3])
        sizes.append(db.vector(table, ann, "size", 3))
        yaws.append(matrix_to_yaw(rot @ quaternion_to_matrix(db.vector(table, ann, "rotation", 4))))
        velocities.append((rot @ box_velocity_global(db, ann))[:2])
        names.append(detection_name(db, ann))
        attr_tokens = db.field(table, ann, "attribute_tokens")
        # nuScenes keyframe annotations carry at most one attribute in practice; keep the first.
        attributes.append(db.get("attribute", attr_tokens[0], f"{table} {ann['token']!r}")["name"] if attr_tokens else "")
        num_pts.append(int(db.field(table, ann, "num_lidar_pts")))
        tokens.append(str(ann["token"]))
    return Boxes(
        center=np.array(centers),
        size=np.array(sizes),
        yaw=np.array(yaws),
        velocity=np.array(velocities),
        names=names,
        attributes=attributes,
        num_pts=np.array(num_pts, dtype=np.int64),
        tokens=tokens,
    )


def annotation_rotations(db: NuScenesDB, sample: Sample) -> np.ndarray:
    """(M, 3, 3) full box-to-LiDAR rotations of a loaded sample's boxes, in `sample.boxes` order.

    `Boxes.yaw` keeps only the heading; these keep the ego's pitch and roll as well, which devkit
    `points_in_box` uses (so `num_lidar_pts` is reproduced exactly with them).
    """
    global_to_lidar = invert_transform(sample.ego_to_global @ sample.lidar_to_ego)
    return np.array(
        [
            global_to_lidar[:3, :3] @ quaternion_to_matrix(db.vector("sample_annotation", db.get("sample_annotation", t), "rotation", 4))
            for t in sample.boxes.tokens
        ]
    ).reshape(-1, 3, 3)


def _is_synthetic(db: NuScenesDB, scene: Record) -> bool:
    # The writer marks its log; real logs name a vehicle's drive (e.g. n015-2018-07-24-...).
    log = db.tables["log"].get(scene.get("log_token", ""), {})
    return log.get("logfile") == SYNTHETIC_LOGFILE


# A wanted sweep is the one whose lag is nearest to j * stride * 50 ms, within half a period.
SWEEP_LAG_TOLERANCE_S = LIDAR_SWEEP_PERIOD_S / 2


def load_sweeps(db: NuScenesDB, keyframe_sd: Record, global_to_lidar: np.ndarray, sweeps: int, stride: int = 1) -> tuple[Sweep, ...]:
    """Up to `sweeps - 1` LiDAR sweeps before the keyframe along its `prev` chain, nearest first:
    the ones lagging j * stride * 50 ms (j = 1 ...), each with its own calibration and ego pose
    composed into where it lies in the keyframe's LiDAR frame (mmdet3d's LoadPointsFromMultiSweeps;
    chosen by lag, so a dataroot that holds only the chosen sweeps reads the same). Fewer where the
    chain ends (a scene's first keyframes), none for a lone keyframe."""
    t_key = int(db.field("sample_data", keyframe_sd, "timestamp"))
    wanted = [j * stride * LIDAR_SWEEP_PERIOD_S for j in range(1, sweeps)]
    found: list[Sweep] = []
    sd = keyframe_sd
    while wanted:
        prev = str(sd.get("prev", "") or "")
        if not prev:
            break
        sd = db.get("sample_data", prev, f"sample_data {sd['token']!r} (prev)")
        lag = (t_key - int(db.field("sample_data", sd, "timestamp"))) * 1e-6
        while wanted and lag > wanted[0] + SWEEP_LAG_TOLERANCE_S:
            wanted.pop(0)  # the chain skips a wanted lag: that sweep is missing
        if not wanted or abs(lag - wanted[0]) > SWEEP_LAG_TOLERANCE_S:
            continue
        wanted.pop(0)
        where = f"sample_data {sd['token']!r}"
        cs = db.get("calibrated_sensor", db.field("sample_data", sd, "calibrated_sensor_token"), where)
        pose = db.get("ego_pose", db.field("sample_data", sd, "ego_pose_token"), where)
        to_keyframe = global_to_lidar @ _pose(db, "ego_pose", pose) @ _pose(db, "calibrated_sensor", cs)
        found.append(Sweep(points=read_points(_data_path(db, sd)), sensor_to_lidar=to_keyframe, time_lag=lag,
                           token=str(sd["token"]), filename=str(sd["filename"])))
    return tuple(found)


def load_sample(db: NuScenesDB, sample_token_or_index: int | str, sweeps: int = 1, sweep_stride: int = 1) -> Sample:
    """Assemble one keyframe: images, points, calibration, LiDAR-frame boxes, map raster if any;
    with `sweeps` > 1, the earlier sweeps too (`load_sweeps`)."""
    token = db.sample_index(sample_token_or_index)
    sample = db.tables["sample"][token]
    lidar_sd, lidar_to_ego, lidar_ego_to_global, _ = _sensor_record(db, token, LIDAR)
    lidar_to_global = lidar_ego_to_global @ lidar_to_ego
    global_to_lidar = invert_transform(lidar_to_global)

    cameras = []
    for channel in CAMERAS:
        sd, cam_to_ego, ego_to_global, cs = _sensor_record(db, token, channel)
        intrinsic = np.asarray(db.field("calibrated_sensor", cs, "camera_intrinsic"), dtype=np.float64)
        if intrinsic.shape != (3, 3):
            raise InputError(f"{db.table_path('calibrated_sensor')}: record {cs['token']!r} field 'camera_intrinsic' must be 3x3")
        cameras.append(
            CameraView(
                name=channel,
                image=read_image(_data_path(db, sd)),
                intrinsic=intrinsic,
                # The devkit path: each sensor uses the ego pose at its own timestamp.
                lidar_to_camera=invert_transform(ego_to_global @ cam_to_ego) @ lidar_to_global,
                camera_to_ego=cam_to_ego,
                ego_to_global=ego_to_global,
                token=str(sd["token"]),
                filename=str(sd["filename"]),
                timestamp=int(db.field("sample_data", sd, "timestamp")),
            )
        )

    raster_path = db.dataroot / MAP_RASTER_DIR / f"{token}.npz"
    scene = db.tables["scene"].get(sample.get("scene_token", ""), {})
    return Sample(
        token=token,
        cameras=cameras,
        points=read_points(_data_path(db, lidar_sd)),
        lidar_to_ego=lidar_to_ego,
        ego_to_global=lidar_ego_to_global,
        boxes=_boxes(db, annotations_of(db, token), global_to_lidar),
        bev_map=read_map_raster(raster_path) if raster_path.is_file() else None,
        source="synthetic" if _is_synthetic(db, scene) else "nuscenes",
        scene=str(scene.get("name", "")),
        timestamp=int(db.field("sample", sample, "timestamp")),
        lidar_token=str(lidar_sd["token"]),
        lidar_filename=str(lidar_sd["filename"]),
        sweeps=load_sweeps(db, lidar_sd, global_to_lidar, sweeps, sweep_stride) if sweeps > 1 else None,
    )


def class_counts(db: NuScenesDB) -> dict[str, int]:
    """Annotations per detection class over the whole dataroot (tables only, no sensor files)."""
    return dict(sorted(Counter(detection_name(db, a) for a in db.tables["sample_annotation"].values()).items()))


def category_counts(db: NuScenesDB) -> dict[str, int]:
    """Annotations per general nuScenes category over the whole dataroot."""
    return dict(sorted(Counter(category_name(db, a) for a in db.tables["sample_annotation"].values()).items()))
