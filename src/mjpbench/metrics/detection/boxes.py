"""`DetectionBoxes`: a columnar set of 3D boxes (ground truth or predictions) over many samples.

One row per box, numpy columns, plus the tuple of sample tokens the boxes refer to (a sample with
no boxes is still listed, so "no predictions here" is representable). Row order matters: the
devkit breaks ties between equal scores by a box's position in its sample-grouped list, and ties
between equally distant ground-truth boxes by their position within the sample. The evaluation
reproduces that order (samples in order of first appearance, then row order), so build the rows
in the order your results file would list them.

Frames: `translation` is where matching happens (any frame shared by GT and predictions, usually
each sample's ego or LiDAR frame); `ego_translation` is the box center relative to the ego
vehicle and only feeds the per-class range filter. When no ego translation is given, the
translation is taken to be in the ego frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from mjpbench.data.classes import ATTRIBUTES, DETECTION_CLASSES, IGNORED_CLASS
from mjpbench.errors import InputError

_INT_COLUMNS = ("sample", "label", "attribute", "num_pts")
_FLOAT_COLUMNS = ("translation", "size", "yaw", "velocity", "score", "ego_translation")

NO_ATTRIBUTE = -1  # attribute index for "" (no attribute)
UNKNOWN_NUM_PTS = -1  # the devkit's default: not filtered by the zero-point rule


def _as_numpy(value: Any, dtype: type) -> np.ndarray:
    """Numpy copy of an array-like or a torch tensor (detached, on CPU)."""
    if hasattr(value, "detach"):  # torch.Tensor without importing torch here
        value = value.detach().cpu()
        if str(value.dtype) == "torch.bfloat16":
            value = value.float()
        value = value.numpy()
    return np.asarray(value, dtype=dtype)


@dataclass(frozen=True, eq=False)
class DetectionBoxes:
    """Boxes of many samples, one numpy column per field (N rows).

    Attributes:
        sample_tokens: every sample in the set, including samples without boxes.
        sample: (N,) int64 index into `sample_tokens`.
        translation: (N, 3) box centers (m).
        size: (N, 3) w, l, h (m), all > 0.
        yaw: (N,) heading (rad) about z from the x axis.
        velocity: (N, 2) vx, vy (m/s); NaN where unknown (ground truth only, as in nuScenes).
        label: (N,) int64 index into `mjpbench.data.classes.DETECTION_CLASSES`.
        score: (N,) float64 detection score; -1 for ground truth (the devkit's convention).
        attribute: (N,) int64 index into `ATTRIBUTES`, or `NO_ATTRIBUTE`.
        ego_translation: (N, 3) center relative to the ego vehicle (range filter only).
        num_pts: (N,) int64 LiDAR + radar points in the box, or `UNKNOWN_NUM_PTS`.
    """

    sample_tokens: tuple[str, ...]
    sample: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray
    label: np.ndarray
    score: np.ndarray
    attribute: np.ndarray
    ego_translation: np.ndarray
    num_pts: np.ndarray

    def __post_init__(self) -> None:
        # Own read-only copies with fixed dtypes: callers' arrays are never frozen or aliased.
        for name in _INT_COLUMNS + _FLOAT_COLUMNS:
            dtype = np.int64 if name in _INT_COLUMNS else np.float64
            arr = np.array(getattr(self, name), dtype=dtype)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "sample_tokens", tuple(str(t) for t in self.sample_tokens))
        n = len(self.sample)
        shapes = {
            "sample": (n,),
            "translation": (n, 3),
            "size": (n, 3),
            "yaw": (n,),
            "velocity": (n, 2),
            "label": (n,),
            "score": (n,),
            "attribute": (n,),
            "ego_translation": (n, 3),
            "num_pts": (n,),
        }
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise InputError(f"DetectionBoxes.{name}: shape {arr.shape}, expected {shape}")
        if len(set(self.sample_tokens)) != len(self.sample_tokens):
            raise InputError("DetectionBoxes.sample_tokens: tokens must be unique")
        if n and (self.sample.min() < 0 or self.sample.max() >= len(self.sample_tokens)):
            raise InputError("DetectionBoxes.sample: index out of range of sample_tokens")
        if n and (self.label.min() < 0 or self.label.max() >= len(DETECTION_CLASSES)):
            raise InputError("DetectionBoxes.label: index out of range of DETECTION_CLASSES")
        if n and (self.attribute.min() < NO_ATTRIBUTE or self.attribute.max() >= len(ATTRIBUTES)):
            raise InputError("DetectionBoxes.attribute: index out of range of ATTRIBUTES")
        for name in ("translation", "size", "yaw", "ego_translation", "score"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise InputError(f"DetectionBoxes.{name}: values must be finite")
        if not np.all(self.size > 0):
            raise InputError("DetectionBoxes.size: every w, l, h must be > 0")

    def __len__(self) -> int:
        return len(self.sample)

    @property
    def ego_dist(self) -> np.ndarray:
        """(N,) distance to the ego vehicle in the xy plane (the devkit's `EvalBox.ego_dist`)."""
        return np.sqrt(np.sum(self.ego_translation[:, :2] ** 2, axis=1))

    @property
    def class_names(self) -> list[str]:
        """Detection class name of every row."""
        return [DETECTION_CLASSES[i] for i in self.label]

    @classmethod
    def from_arrays(
        cls,
        sample_tokens: Sequence[str],
        sample: Any,
        translation: Any,
        size: Any,
        yaw: Any,
        label: Any,
        velocity: Any | None = None,
        score: Any | None = None,
        attribute: Any | None = None,
        ego_translation: Any | None = None,
        num_pts: Any | None = None,
    ) -> DetectionBoxes:
        """Build from flat arrays (numpy or torch). Omitted columns take the devkit's defaults:
        zero velocity, score -1 (ground truth), no attribute, ego frame, unknown point count."""
        sample_arr = _as_numpy(sample, np.int64).reshape(-1)
        n = len(sample_arr)
        translation_arr = _as_numpy(translation, np.float64).reshape(n, 3)
        return cls(
            sample_tokens=tuple(str(t) for t in sample_tokens),
            sample=sample_arr,
            translation=translation_arr,
            size=_as_numpy(size, np.float64).reshape(n, 3),
            yaw=_as_numpy(yaw, np.float64).reshape(n),
            velocity=np.zeros((n, 2)) if velocity is None else _as_numpy(velocity, np.float64).reshape(n, 2),
            label=_as_numpy(label, np.int64).reshape(n),
            score=np.full(n, -1.0) if score is None else _as_numpy(score, np.float64).reshape(n),
            attribute=np.full(n, NO_ATTRIBUTE, np.int64) if attribute is None else _as_numpy(attribute, np.int64).reshape(n),
            ego_translation=translation_arr.copy() if ego_translation is None else _as_numpy(ego_translation, np.float64).reshape(n, 3),
            num_pts=np.full(n, UNKNOWN_NUM_PTS, np.int64) if num_pts is None else _as_numpy(num_pts, np.int64).reshape(n),
        )

    @classmethod
    def from_per_sample(
        cls,
        sample_tokens: Sequence[str],
        outputs: Sequence[Mapping[str, Any]],
        to_ego: Sequence[Any] | None = None,
        ego_to_global: Sequence[Any] | None = None,
    ) -> DetectionBoxes:
        """Build from one mapping of arrays per sample, e.g. decoded model outputs.

        Each mapping holds `translation` (M, 3), `size` (M, 3), `yaw` (M,), `label` (M,) and
        optionally `velocity` (M, 2), `score` (M,), `attribute` (M,), `num_pts` (M,),
        `ego_translation` (M, 3). When `ego_translation` is absent it is derived for the range
        filter: `to_ego`, one 4x4 matrix per sample (e.g. `Sample.lidar_to_ego`), maps
        translations to the ego frame; `ego_to_global` (e.g. `Sample.ego_to_global`) then turns
        that offset into world axes, which is the devkit's definition (global center minus ego
        position, measured in the xy plane of the world; it differs from the ego-frame xy
        distance by the ego's pitch and roll).
        """
        if ego_to_global is not None and to_ego is None:
            raise InputError("ego_to_global: needs to_ego as well")
        if ego_to_global is not None and len(ego_to_global) != len(sample_tokens):
            raise InputError(f"ego_to_global: {len(ego_to_global)} matrices for {len(sample_tokens)} sample tokens")
        if len(outputs) != len(sample_tokens):
            raise InputError(f"outputs: {len(outputs)} entries for {len(sample_tokens)} sample tokens")
        if to_ego is not None and len(to_ego) != len(sample_tokens):
            raise InputError(f"to_ego: {len(to_ego)} matrices for {len(sample_tokens)} sample tokens")
        columns: dict[str, list[np.ndarray]] = {k: [] for k in (
            "sample", "translation", "size", "yaw", "label", "velocity", "score", "attribute", "ego_translation", "num_pts")}
        for i, out in enumerate(outputs):
            for key in ("translation", "size", "yaw", "label"):
                if key not in out:
                    raise InputError(f"outputs[{i}]: missing '{key}'")
            t = _as_numpy(out["translation"], np.float64).reshape(-1, 3)
            m = len(t)
            columns["sample"].append(np.full(m, i, np.int64))
            columns["translation"].append(t)
            columns["size"].append(_as_numpy(out["size"], np.float64).reshape(m, 3))
            columns["yaw"].append(_as_numpy(out["yaw"], np.float64).reshape(m))
            columns["label"].append(_as_numpy(out["label"], np.int64).reshape(m))
            columns["velocity"].append(
                _as_numpy(out["velocity"], np.float64).reshape(m, 2) if "velocity" in out else np.zeros((m, 2)))
            columns["score"].append(_as_numpy(out["score"], np.float64).reshape(m) if "score" in out else np.full(m, -1.0))
            columns["attribute"].append(
                _as_numpy(out["attribute"], np.int64).reshape(m) if "attribute" in out else np.full(m, NO_ATTRIBUTE, np.int64))
            columns["num_pts"].append(
                _as_numpy(out["num_pts"], np.int64).reshape(m) if "num_pts" in out else np.full(m, UNKNOWN_NUM_PTS, np.int64))
            if "ego_translation" in out:
                ego = _as_numpy(out["ego_translation"], np.float64).reshape(m, 3)
            elif to_ego is not None:
                mat = _as_numpy(to_ego[i], np.float64).reshape(4, 4)
                ego = t @ mat[:3, :3].T + mat[:3, 3]
                if ego_to_global is not None:
                    rot = _as_numpy(ego_to_global[i], np.float64).reshape(4, 4)[:3, :3]
                    ego = ego @ rot.T
            else:
                ego = t
            columns["ego_translation"].append(ego)
        shapes = {"sample": (0,), "translation": (0, 3), "size": (0, 3), "yaw": (0,), "label": (0,),
                  "velocity": (0, 2), "score": (0,), "attribute": (0,), "ego_translation": (0, 3), "num_pts": (0,)}
        arrays = {
            k: np.concatenate(v) if v else np.zeros(shapes[k], np.int64 if k in ("sample", "label", "attribute", "num_pts") else np.float64)
            for k, v in columns.items()
        }
        return cls(sample_tokens=tuple(str(t) for t in sample_tokens), **arrays)

    @classmethod
    def from_sample_boxes(cls, samples: Sequence[Any]) -> DetectionBoxes:
        """Ground truth from `mjpbench.data.sample.Sample`s: boxes in the LiDAR frame, ego
        offsets as the devkit defines them (through `lidar_to_ego` and the rotation of
        `ego_to_global`); boxes of `IGNORED_CLASS` are left out."""
        outputs = []
        for s in samples:
            b = s.boxes
            keep = np.array([name != IGNORED_CLASS for name in b.names], dtype=bool)
            idx = np.nonzero(keep)[0]
            outputs.append({
                "translation": np.asarray(b.center, np.float64)[idx],
                "size": np.asarray(b.size, np.float64)[idx],
                "yaw": np.asarray(b.yaw, np.float64)[idx],
                "velocity": np.asarray(b.velocity, np.float64)[idx],
                "label": np.array([DETECTION_CLASSES.index(b.names[i]) for i in idx], np.int64),
                "attribute": np.array(
                    [ATTRIBUTES.index(b.attributes[i]) if b.attributes[i] else NO_ATTRIBUTE for i in idx], np.int64),
                "num_pts": np.asarray(b.num_pts, np.int64)[idx],
            })
        return cls.from_per_sample(
            [s.token for s in samples], outputs,
            to_ego=[s.lidar_to_ego for s in samples], ego_to_global=[s.ego_to_global for s in samples])

    @classmethod
    def from_results_json(cls, path: str | Path, is_gt: bool) -> DetectionBoxes:
        """Read a nuScenes detection-results JSON file (see `mjpbench.metrics.io`)."""
        from mjpbench.metrics.io import read_detection_results

        return read_detection_results(path, is_gt=is_gt)
