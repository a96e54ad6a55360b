"""`SceneDataset`: a torch Dataset of `Sample`s from the synthetic world or a nuScenes dataroot.

Splits of the synthetic world: sample `i` of split "train" is world index `i`, sample `i` of
split "val" is world index `VAL_INDEX_OFFSET + i`, both under the same seed. The two splits are
disjoint for any count below the offset (one million), and growing one split never changes the
other. Real dataroots carry no split lists here (the official nuScenes scene splits are not
shipped); `from_dataroot` records the split name it is given and serves every sample.

Rendering a synthetic sample costs far more than loading it, so `cache_dir` keeps each rendered
sample as an uncompressed `.npz`, keyed by preset name + a fingerprint of its sensor config and
of `mjpbench.synth.WORLD_VERSION`, seed and world index. Changes to the synthetic world's code
bump that version, so samples cached by older world code are never served (they stay on disk
under their old fingerprint until the folder is deleted).

Collation stays at the `Sample` level here (`collate_samples` returns the list); turning samples
into model tensors belongs to the model's batching code.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from mjpbench.data.classes import CAMERAS
from mjpbench.data.nuscenes import NuScenesDB, load_sample, read_dataroot
from mjpbench.data.sample import Boxes, CameraView, MapRaster, Sample, Sweep
from mjpbench.errors import InputError
from mjpbench.presets import Preset, get_preset

VAL_INDEX_OFFSET = 1_000_000
SPLITS: tuple[str, ...] = ("train", "val")


def world_index(split: str, i: int) -> int:
    """World index of the split's i-th synthetic sample (see the module docstring)."""
    if split not in SPLITS:
        raise InputError(f"split {split!r}: choose from {', '.join(SPLITS)}")
    return i if split == "train" else VAL_INDEX_OFFSET + i


def collate_samples(batch: list[Sample]) -> list[Sample]:
    """DataLoader `collate_fn` that keeps Samples as they are (a list per batch)."""
    return list(batch)


# ---------------------------------------------------------------- npz cache of one Sample

_CAMERA_ARRAYS = ("image", "intrinsic", "lidar_to_camera", "camera_to_ego", "ego_to_global")
_BOX_ARRAYS = ("center", "size", "yaw", "velocity", "num_pts")
_SAMPLE_TEXT = ("token", "source", "scene", "lidar_token", "lidar_filename")


def sample_to_arrays(sample: Sample) -> dict[str, np.ndarray]:
    """Flat dict of arrays holding every field of `sample` (no pickled objects)."""
    arrays: dict[str, np.ndarray] = {
        "points": sample.points,
        "lidar_to_ego": sample.lidar_to_ego,
        "ego_to_global": sample.ego_to_global,
        "timestamp": np.int64(sample.timestamp),
    }
    arrays.update({f"meta_{k}": np.array(getattr(sample, k)) for k in _SAMPLE_TEXT})
    for i, cam in enumerate(sample.cameras):
        arrays.update({f"cam{i}_{k}": getattr(cam, k) for k in _CAMERA_ARRAYS})
        arrays[f"cam{i}_text"] = np.array([cam.token, cam.filename])
        arrays[f"cam{i}_timestamp"] = np.int64(cam.timestamp)
    arrays.update({f"box_{k}": getattr(sample.boxes, k) for k in _BOX_ARRAYS})
    # dtype=str keeps an empty list a (0,) unicode array rather than float64.
    for k in ("names", "attributes", "tokens"):
        arrays[f"box_{k}"] = np.array(getattr(sample.boxes, k), dtype=str)
    if sample.sweeps is not None:
        arrays["sweep_count"] = np.int64(len(sample.sweeps))
        for j, sweep in enumerate(sample.sweeps):
            arrays[f"sweep{j}_points"] = sweep.points
            arrays[f"sweep{j}_to_lidar"] = sweep.sensor_to_lidar
            arrays[f"sweep{j}_lag"] = np.float64(sweep.time_lag)
            arrays[f"sweep{j}_text"] = np.array([sweep.token, sweep.filename])
    if sample.bev_map is not None:
        m = sample.bev_map
        arrays["map_layers"] = m.layers
        arrays["map_grid"] = np.array([m.x_min, m.y_min, m.resolution])
    return arrays


def sample_from_arrays(a: Any) -> Sample:
    """Inverse of `sample_to_arrays` (accepts the dict or an open NpzFile)."""
    cameras = []
    for i, name in enumerate(CAMERAS):
        token, filename = (str(v) for v in a[f"cam{i}_text"])
        cameras.append(
            CameraView(
                name=name,
                **{k: a[f"cam{i}_{k}"] for k in _CAMERA_ARRAYS},
                token=token,
                filename=filename,
                timestamp=int(a[f"cam{i}_timestamp"]),
            )
        )
    boxes = Boxes(
        **{k: a[f"box_{k}"] for k in _BOX_ARRAYS},
        names=[str(v) for v in a["box_names"]],
        attributes=[str(v) for v in a["box_attributes"]],
        tokens=[str(v) for v in a["box_tokens"]],
    )
    bev_map = None
    if "map_layers" in a:
        x_min, y_min, resolution = (float(v) for v in a["map_grid"])
        bev_map = MapRaster(layers=a["map_layers"], x_min=x_min, y_min=y_min, resolution=resolution)
    text = {k: str(a[f"meta_{k}"]) for k in _SAMPLE_TEXT}
    return Sample(
        cameras=cameras,
        points=a["points"],
        sweeps=_sweeps_from_arrays(a),
        lidar_to_ego=a["lidar_to_ego"],
        ego_to_global=a["ego_to_global"],
        boxes=boxes,
        bev_map=bev_map,
        timestamp=int(a["timestamp"]),
        **text,
    )


def _sweeps_from_arrays(a: Any) -> tuple[Sweep, ...] | None:
    if "sweep_count" not in a:
        return None
    sweeps = []
    for j in range(int(a["sweep_count"])):
        token, filename = (str(v) for v in a[f"sweep{j}_text"])
        sweeps.append(Sweep(points=a[f"sweep{j}_points"], sensor_to_lidar=a[f"sweep{j}_to_lidar"],
                            time_lag=float(a[f"sweep{j}_lag"]), token=token, filename=filename))
    return tuple(sweeps)


def preset_fingerprint(preset: Preset) -> str:
    """Short hash of what the rendered data depends on: the preset's sensor config and the version
    of the synthetic world's code (`mjpbench.synth.WORLD_VERSION`)."""
    from mjpbench import synth  # read at call time: the version is a property of the code

    key = f"{preset.sensors!r}|world={synth.WORLD_VERSION}"
    if preset.sensors.lidar_sweeps > 1:  # not in the repr: the older single-sweep keys stay
        key += f"|sweeps={preset.sensors.lidar_sweeps}x{preset.sensors.lidar_sweep_stride}|files"
    return hashlib.sha1(key.encode()).hexdigest()[:10]


def cache_path(cache_dir: Path, preset: Preset, seed: int, index: int) -> Path:
    return Path(cache_dir) / f"{preset.name}-{preset_fingerprint(preset)}" / f"seed{seed}-index{index}.npz"


def _read_cached(path: Path) -> Sample | None:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return sample_from_arrays(npz)
    except FileNotFoundError:
        return None
    except (OSError, KeyError, ValueError):
        # A damaged entry (e.g. a crash mid-write elsewhere) is a miss: it is re-rendered.
        return None


def _write_cached(path: Path, sample: Sample) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    with tmp.open("wb") as fh:
        np.savez(fh, **sample_to_arrays(sample))
    os.replace(tmp, path)  # workers racing on one entry each write a whole file


# ---------------------------------------------------------------- the Dataset


class SceneDataset(Dataset):
    """Samples from one source; `__getitem__` returns a `Sample`.

    Attributes: `source` ("synthetic" or "nuscenes"), `preset` (a Preset), `preset_name`,
    `split`, `seed` (None for dataroots), `dataroot` (None for synthetic), `cache_dir`.
    """

    def __init__(
        self,
        *,
        source: str,
        preset: Preset,
        split: str,
        length: int,
        seed: int | None = None,
        dataroot: Path | None = None,
        db: NuScenesDB | None = None,
        cache_dir: Path | None = None,
    ) -> None:
        self.source = source
        self.preset = preset
        self.split = split
        self.seed = seed
        self.dataroot = dataroot
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self._db = db
        self._length = length
        self._box_classes: list[set[str]] | None = None

    @classmethod
    def synthetic(
        cls, preset: Preset | str, seed: int, split: str, count: int, cache_dir: Path | str | None = None
    ) -> SceneDataset:
        """`count` samples of the synthetic world for `split` ("train" or "val") under `seed`."""
        preset = get_preset(preset) if isinstance(preset, str) else preset
        world_index(split, 0)  # validates the split
        if count < 0 or count > VAL_INDEX_OFFSET:
            raise InputError(f"count: must be within 0..{VAL_INDEX_OFFSET}, got {count}")
        return cls(source="synthetic", preset=preset, split=split, length=count, seed=seed,
                   cache_dir=None if cache_dir is None else Path(cache_dir))  # fmt: skip

    @classmethod
    def from_dataroot(
        cls, path: Path | str, preset: Preset | str, split: str = "all", version: str | None = None
    ) -> SceneDataset:
        """Every sample of a nuScenes-format dataroot (real or written by `scenes make`)."""
        preset = get_preset(preset) if isinstance(preset, str) else preset
        db = read_dataroot(Path(path), version)
        return cls(source="nuscenes", preset=preset, split=split, length=len(db), dataroot=Path(path), db=db)

    @property
    def preset_name(self) -> str:
        return self.preset.name

    def __len__(self) -> int:
        return self._length

    def __getitem__(self, i: int) -> Sample:
        if not -self._length <= i < self._length:
            raise IndexError(f"index {i} out of range for {self._length} samples")
        i = i % self._length
        if self._db is not None:
            sensors = self.preset.sensors
            return load_sample(self._db, i, sensors.lidar_sweeps, sensors.lidar_sweep_stride)
        return self._synthetic_sample(world_index(self.split, i))

    def _synthetic_sample(self, index: int) -> Sample:
        assert self.seed is not None
        if self.cache_dir is not None:
            path = cache_path(self.cache_dir, self.preset, self.seed, index)
            cached = _read_cached(path)
            if cached is not None:
                return cached
        sample = _generator()(self.preset, self.seed, index)
        if self.cache_dir is not None:
            _write_cached(path, sample)
        return sample

    def box_classes(self) -> list[set[str]]:
        """The box class names of every sample, read once per dataset (class-balanced sampling
        asks for them at the start of every training stage)."""
        if self._box_classes is None:
            self._box_classes = [set(self[i].boxes.names) for i in range(self._length)]
        return self._box_classes

    def describe(self) -> dict[str, Any]:
        """What this dataset is, for logs and result rows."""
        return {
            "source": self.source,
            "preset": self.preset_name,
            "split": self.split,
            "seed": self.seed,
            "count": self._length,
            "dataroot": None if self.dataroot is None else str(self.dataroot),
        }


def _generator() -> Callable[[Preset, int, int], Sample]:
    # Imported on use: the synthetic world is optional for dataroot datasets and heavy to import.
    from mjpbench.synth import generate_sample

    return generate_sample


RENDER_CHUNK = 25  # samples per task when rendering in parallel: fine-grained enough for progress


def _render_share(dataset: SceneDataset, indices: list[int]) -> int:
    for i in indices:
        dataset[i]
    return len(indices)


def render_into_cache(datasets: list[SceneDataset], workers: int, on_rendered: Callable[[int], None] | None = None) -> int:
    """Render (or find cached) every sample of `datasets` once, in `workers` processes where each
    dataset is synthetic with a cache folder (a sample is a pure function of preset, seed and index,
    written atomically, so it is the same whichever process renders it); in this process otherwise.
    Calls `on_rendered(n)` as chunks finish; returns the number of samples."""
    on_rendered = on_rendered or (lambda _n: None)
    parallel = workers > 1 and all(d.source == "synthetic" and d.cache_dir is not None for d in datasets)
    if not parallel:
        for d in datasets:
            for i in range(len(d)):
                d[i]
                on_rendered(1)
        return sum(len(d) for d in datasets)
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    chunks = [(d, list(range(s, min(s + RENDER_CHUNK, len(d))))) for d in datasets for s in range(0, len(d), RENDER_CHUNK)]
    # spawn, not fork: the caller may already run torch's thread pools
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(_render_share, d, share) for d, share in chunks]
        done = 0
        for future in as_completed(futures):
            n = future.result()
            done += n
            on_rendered(n)
    return done
