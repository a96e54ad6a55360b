"""File formats of `mjpbench eval`: nuScenes detection-results JSON and segmentation `.npz`.

Detection results (the nuScenes submission format)::

    {"meta": {...}, "results": {sample_token: [box, ...], ...}}

Each box has `sample_token` (equal to its key), `translation` [x, y, z], `size` [w, l, h] (> 0),
`rotation` [w, x, y, z], `velocity` [vx, vy] (NaN or null where unknown), `detection_name`,
`detection_score` (predictions: finite and >= 0, since the devkit's curves treat confidence 0 as
"recall not reached"; optional in ground truth, where it defaults to -1) and
`attribute_name` ("" for none); optionally `ego_translation` [x, y, z] (when `translation` is not
in the sample's ego frame) and `num_pts` (ground truth: LiDAR + radar points; 0 drops the box).
`meta` is optional. Every problem is an `InputError` naming the file and the first bad entry,
e.g. `results["tok"][3].detection_score`.

Segmentation archives hold `pred` (N, 6, H, W) float probabilities and `gt` (N, 6, H, W) booleans
in `MAP_LAYERS` order; they are read a few samples at a time.
"""

from __future__ import annotations

import itertools
import json
import math
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mjpbench.data.classes import ATTRIBUTES, DETECTION_CLASSES
from mjpbench.errors import InputError
from mjpbench.fileio import atomic_write_text, json_ready, read_json  # noqa: F401 - re-exported
from mjpbench.metrics.detection.boxes import NO_ATTRIBUTE, UNKNOWN_NUM_PTS, DetectionBoxes
from mjpbench.metrics.detection.utils import quaternion_yaw, yaw_to_quaternion
from mjpbench.metrics.segmentation import SegmentationMeter

_CLASS_INDEX = {name: i for i, name in enumerate(DETECTION_CLASSES)}
_ATTR_INDEX = {name: i for i, name in enumerate(ATTRIBUTES)}
_ATTR_INDEX[""] = NO_ATTRIBUTE


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _vector(box: dict, key: str, n: int, where: str, nan_ok: bool = False) -> list[float]:
    """A list of n numbers from box[key]; NaN (or null) only where `nan_ok`."""
    if key not in box:
        raise InputError(f"{where}: missing field '{key}'")
    v = box[key]
    if not isinstance(v, list) or len(v) != n:
        raise InputError(f"{where}.{key}: expected a list of {n} numbers, got {json.dumps(v)[:60]}")
    out = []
    for x in v:
        if x is None and nan_ok:
            out.append(math.nan)
            continue
        if not _is_number(x):
            raise InputError(f"{where}.{key}: expected numbers, got {json.dumps(x)[:40]}")
        x = float(x)
        if not math.isfinite(x) and not (nan_ok and math.isnan(x)):
            raise InputError(f"{where}.{key}: values must be finite, got {x}")
        out.append(x)
    return out


def parse_detection_results(data: Any, source: str, is_gt: bool) -> DetectionBoxes:
    """Validate a decoded results object and turn it into `DetectionBoxes` (rows in file order).

    `source` names the file in error messages.
    """
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a JSON object with 'results', got {type(data).__name__}")
    if "results" not in data:
        raise InputError(f"{source}: missing field 'results'")
    results = data["results"]
    if not isinstance(results, dict):
        raise InputError(f"{source}: 'results' must map sample tokens to lists of boxes")
    if "meta" in data and not isinstance(data["meta"], dict):
        raise InputError(f"{source}: 'meta' must be an object")

    fast = _parse_fast(results, is_gt)
    if fast is not None:
        return fast
    return _parse_checked(results, source, is_gt)


_NUMBER_TYPES = {int, float}


def _numeric_rows(boxes: list[dict], key: str, n: int, allow_none: bool = False) -> np.ndarray | None:
    """(len(boxes), n) float array of box[key], or None if any entry is not a list of n numbers
    (JSON booleans excluded; None only where allowed, read as NaN)."""
    rows = [b[key] for b in boxes]
    if any(type(r) is not list for r in rows) or set(map(len, rows)) - {n}:
        return None
    allowed = _NUMBER_TYPES | {type(None)} if allow_none else _NUMBER_TYPES
    if not set(map(type, itertools.chain.from_iterable(rows))) <= allowed:
        return None
    return np.array(rows, dtype=np.float64).reshape(len(rows), n)


def _parse_fast(results: dict, is_gt: bool) -> DetectionBoxes | None:
    """Columnar parse of a valid file with whole-column checks; None when any check fails, so
    that `_parse_checked` can name the first bad entry. Accepts exactly what `_parse_checked`
    accepts and returns the same boxes."""
    try:
        return _parse_columns(results, is_gt)
    except (KeyError, TypeError, ValueError):  # a missing field or a wrong type somewhere
        return None


def _parse_columns(results: dict, is_gt: bool) -> DetectionBoxes | None:
    """The columns of `results`, or None on the first failed check."""
    tokens = list(results)
    if any(type(results[t]) is not list for t in tokens):
        return None
    boxes = [b for t in tokens for b in results[t]]
    if any(type(b) is not dict for b in boxes):
        return None
    counts = [len(results[t]) for t in tokens]
    sample = np.repeat(np.arange(len(tokens), dtype=np.int64), counts)
    if any(b["sample_token"] != t for t in tokens for b in results[t]):
        return None
    names = [b["detection_name"] for b in boxes]
    attrs = [b["attribute_name"] for b in boxes]
    if not is_gt:
        scores = [b["detection_score"] for b in boxes]
    else:
        scores = [b.get("detection_score", -1.0) for b in boxes]
    m = len(boxes)
    translation = _numeric_rows(boxes, "translation", 3)
    size = _numeric_rows(boxes, "size", 3)
    rotation = _numeric_rows(boxes, "rotation", 4)
    velocity = _numeric_rows(boxes, "velocity", 2, allow_none=True)
    if translation is None or size is None or rotation is None or velocity is None:
        return None
    if not (np.isfinite(translation).all() and np.isfinite(size).all() and np.isfinite(rotation).all()):
        return None
    if (size <= 0).any() or (~rotation.any(axis=1)).any() or np.isinf(velocity).any():
        return None
    if not set(map(type, scores)) <= _NUMBER_TYPES:
        return None
    score = np.array(scores, dtype=np.float64).reshape(m)
    if not np.isfinite(score).all() or (not is_gt and (score < 0).any()):
        return None
    if not (set(map(type, names)) <= {str} and set(map(type, attrs)) <= {str}):
        return None
    if not (set(names) <= _CLASS_INDEX.keys() and set(attrs) <= _ATTR_INDEX.keys()):
        return None
    ego = translation.copy()
    has_ego = [i for i, b in enumerate(boxes) if "ego_translation" in b]
    if has_ego:
        ego_rows = _numeric_rows([boxes[i] for i in has_ego], "ego_translation", 3)
        if ego_rows is None or not np.isfinite(ego_rows).all():
            return None
        ego[has_ego] = ego_rows
    pts = [b.get("num_pts", UNKNOWN_NUM_PTS) for b in boxes]
    if not set(map(type, pts)) <= {int}:
        return None
    num_pts = np.array(pts, dtype=np.int64).reshape(m)
    if (num_pts < -1).any():
        return None
    return DetectionBoxes(
        sample_tokens=tuple(tokens),
        sample=sample,
        translation=translation,
        size=size,
        yaw=quaternion_yaw(rotation),
        velocity=velocity,
        label=np.array([_CLASS_INDEX[n] for n in names], np.int64).reshape(m),
        score=score,
        attribute=np.array([_ATTR_INDEX[a] for a in attrs], np.int64).reshape(m),
        ego_translation=ego,
        num_pts=num_pts,
    )


def _parse_checked(results: dict, source: str, is_gt: bool) -> DetectionBoxes:
    """Box-by-box parse that raises on the first bad entry (the reference for `_parse_fast`)."""
    tokens = list(results)
    sample, translation, size, rotation, velocity = [], [], [], [], []
    label, score, attribute, ego, num_pts = [], [], [], [], []
    for s_idx, token in enumerate(tokens):
        boxes = results[token]
        if not isinstance(boxes, list):
            raise InputError(f'{source}: results["{token}"]: expected a list of boxes')
        for b_idx, box in enumerate(boxes):
            where = f'{source}: results["{token}"][{b_idx}]'
            if not isinstance(box, dict):
                raise InputError(f"{where}: expected an object")
            if box.get("sample_token") != token:
                if "sample_token" not in box:
                    raise InputError(f"{where}: missing field 'sample_token'")
                raise InputError(f"{where}.sample_token: '{box['sample_token']}' differs from its key '{token}'")
            t = _vector(box, "translation", 3, where)
            sz = _vector(box, "size", 3, where)
            if min(sz) <= 0:
                raise InputError(f"{where}.size: w, l, h must be > 0, got {sz}")
            q = _vector(box, "rotation", 4, where)
            if not any(q):
                raise InputError(f"{where}.rotation: the quaternion must be non-zero")
            vel = _vector(box, "velocity", 2, where, nan_ok=True)
            name = box.get("detection_name")
            if not isinstance(name, str) or name not in _CLASS_INDEX:
                if "detection_name" not in box:
                    raise InputError(f"{where}: missing field 'detection_name'")
                raise InputError(f"{where}.detection_name: unknown class {json.dumps(name)}")
            if "detection_score" in box:
                sc = box["detection_score"]
                if not _is_number(sc) or not math.isfinite(float(sc)):
                    raise InputError(f"{where}.detection_score: must be a finite number, got {json.dumps(sc)}")
                sc = float(sc)
                if not is_gt and sc < 0:
                    raise InputError(f"{where}.detection_score: must be >= 0, got {sc}")
            elif is_gt:
                sc = -1.0
            else:
                raise InputError(f"{where}: missing field 'detection_score'")
            if "attribute_name" not in box:
                raise InputError(f"{where}: missing field 'attribute_name'")
            attr = box["attribute_name"]
            if not isinstance(attr, str) or attr not in _ATTR_INDEX:
                raise InputError(f"{where}.attribute_name: unknown attribute {json.dumps(attr)}")
            if "ego_translation" in box:
                ego.append(_vector(box, "ego_translation", 3, where))
            else:
                ego.append(t)
            if "num_pts" in box:
                n = box["num_pts"]
                if not isinstance(n, int) or isinstance(n, bool) or n < -1:
                    raise InputError(f"{where}.num_pts: must be an integer >= -1, got {json.dumps(n)}")
            else:
                n = UNKNOWN_NUM_PTS
            sample.append(s_idx)
            translation.append(t)
            size.append(sz)
            rotation.append(q)
            velocity.append(vel)
            label.append(_CLASS_INDEX[name])
            score.append(sc)
            attribute.append(_ATTR_INDEX[attr])
            num_pts.append(n)
    m = len(sample)
    return DetectionBoxes(
        sample_tokens=tuple(tokens),
        sample=np.array(sample, np.int64),
        translation=np.array(translation, np.float64).reshape(m, 3),
        size=np.array(size, np.float64).reshape(m, 3),
        yaw=quaternion_yaw(np.array(rotation, np.float64).reshape(m, 4)),
        velocity=np.array(velocity, np.float64).reshape(m, 2),
        label=np.array(label, np.int64),
        score=np.array(score, np.float64),
        attribute=np.array(attribute, np.int64),
        ego_translation=np.array(ego, np.float64).reshape(m, 3),
        num_pts=np.array(num_pts, np.int64),
    )


def read_detection_results(path: str | Path, is_gt: bool) -> DetectionBoxes:
    """Read and validate a detection-results JSON file."""
    return parse_detection_results(read_json(path), str(path), is_gt=is_gt)


def detection_results_dict(boxes: DetectionBoxes, meta: dict | None = None, include_ego: bool = True) -> dict:
    """`boxes` in the results format (NaN velocities as null); inverse of `parse_detection_results`
    up to the yaw <-> quaternion round trip."""
    results: dict[str, list[dict]] = {token: [] for token in boxes.sample_tokens}
    quats = yaw_to_quaternion(boxes.yaw)
    for i in range(len(boxes)):
        box = {
            "sample_token": boxes.sample_tokens[boxes.sample[i]],
            "translation": boxes.translation[i].tolist(),
            "size": boxes.size[i].tolist(),
            "rotation": quats[i].tolist(),
            "velocity": [None if math.isnan(v) else v for v in boxes.velocity[i].tolist()],
            "detection_name": DETECTION_CLASSES[boxes.label[i]],
            "detection_score": float(boxes.score[i]),
            "attribute_name": "" if boxes.attribute[i] == NO_ATTRIBUTE else ATTRIBUTES[boxes.attribute[i]],
        }
        if include_ego:
            box["ego_translation"] = boxes.ego_translation[i].tolist()
        if boxes.num_pts[i] != UNKNOWN_NUM_PTS:
            box["num_pts"] = int(boxes.num_pts[i])
        results[box["sample_token"]].append(box)
    return {"meta": meta or {}, "results": results}


def write_detection_results(path: str | Path, boxes: DetectionBoxes, meta: dict | None = None) -> None:
    """Write `boxes` as a results JSON file, atomically."""
    atomic_write_text(path, json.dumps(detection_results_dict(boxes, meta)))


# --- segmentation archives --------------------------------------------------------------------


def _npz_member(zf: zipfile.ZipFile, name: str, source: str) -> zipfile.ZipInfo:
    for candidate in (f"{name}.npy", name):
        try:
            return zf.getinfo(candidate)
        except KeyError:
            continue
    raise InputError(f"{source}: missing array '{name}' (found {sorted(n.removesuffix('.npy') for n in zf.namelist())})")


def _npy_header(f: Any, where: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(f)
        return np.lib.format.read_array_header_2_0(f)
    except ValueError as err:
        raise InputError(f"{where}: not a valid .npy array ({err})") from None


def iter_npz_chunks(path: str | Path, name: str, chunk: int) -> Iterator[np.ndarray]:
    """Yield `name` from an `.npz` archive `chunk` samples (first-axis rows) at a time, reading
    the zip member as a stream so memory stays bounded by one chunk."""
    source = str(path)
    with zipfile.ZipFile(path) as zf:
        info = _npz_member(zf, name, source)
        with zf.open(info) as f:
            shape, fortran, dtype = _npy_header(f, f"{source}: {name}")
            if dtype.hasobject:
                raise InputError(f"{source}: {name}: object arrays are not supported")
            if fortran and len(shape) > 1:
                # Column-major data cannot be split by rows; read it whole.
                data = np.frombuffer(f.read(), dtype=dtype).reshape(shape, order="F")
                for lo in range(0, shape[0], chunk):
                    yield np.ascontiguousarray(data[lo: lo + chunk])
                return
            if len(shape) == 0:
                raise InputError(f"{source}: {name}: expected an (N, 6, H, W) array, got a scalar")
            row = int(np.prod(shape[1:])) * dtype.itemsize
            for lo in range(0, shape[0], chunk):
                n = min(chunk, shape[0] - lo)
                buf = f.read(n * row)
                if len(buf) != n * row:
                    raise InputError(f"{source}: {name}: archive is truncated")
                yield np.frombuffer(buf, dtype=dtype).reshape((n, *shape[1:]))


def npz_shape(path: str | Path, name: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of an array in an `.npz` archive, without reading its data."""
    source = str(path)
    with zipfile.ZipFile(path) as zf:
        with zf.open(_npz_member(zf, name, source)) as f:
            shape, _, dtype = _npy_header(f, f"{source}: {name}")
    return tuple(shape), dtype


def evaluate_segmentation_npz(path: str | Path, chunk: int = 8) -> dict[str, Any]:
    """mIoU and per-class IoU of the `pred` / `gt` arrays of an `.npz` archive, streamed."""
    path = Path(path)
    source = str(path)
    if not path.exists():
        raise InputError(f"{source}: no such file")
    if not zipfile.is_zipfile(path):
        raise InputError(f"{source}: not an .npz archive")
    meter = SegmentationMeter()
    try:
        pred_shape, _ = npz_shape(path, "pred")
        gt_shape, _ = npz_shape(path, "gt")
        if pred_shape != gt_shape:
            raise InputError(f"{source}: gt shape {gt_shape} does not match pred shape {pred_shape}")
        for pred, gt in zip(iter_npz_chunks(path, "pred", chunk), iter_npz_chunks(path, "gt", chunk)):
            meter.update(pred, gt)
    except InputError as err:
        msg = str(err)
        raise InputError(msg if msg.startswith(source) else f"{source}: {msg}") from None
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise InputError(f"{source}: unreadable archive ({err})") from None
    if meter.num_samples == 0:
        raise InputError(f"{source}: 'pred' holds no samples")
    return meter.compute()
