"""Evidence files: a run's per-scene evaluation evidence as one compressed `.npz`.

A results row holds the metrics; its evidence file holds what they were computed from, scene by
scene (`DetectionEvidence` for det, `SegmentationEvidence` for seg; up to megabytes, kept with
the run's checkpoints). Its `Bootstrap` file (kilobytes, kept in the results store) holds the
run's metrics under the project's fixed bootstrap replicates (`mjpbench.metrics.bootstrap`),
computed once: a report pairs runs replicate by replicate without recomputing mAP a thousand
times per run. Runs on the same scenes share the replicates, so their differences are paired.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mjpbench.errors import InputError
from mjpbench.fileio import atomic_write_bytes
from mjpbench.metrics.bootstrap import REPLICATES, SEED, Evidence, replicate_metrics, scene_weights
from mjpbench.metrics.detection.evidence import DetectionEvidence
from mjpbench.metrics.segmentation import SegmentationEvidence

FORMAT = 1


@dataclass(frozen=True)
class Bootstrap:
    """A run's metrics on its scenes and under each bootstrap replicate."""

    task: str
    scenes: tuple[str, ...]
    seed: int
    metrics: dict[str, float]
    replicates: dict[str, np.ndarray]  # metric -> (replicates,)

    def pairs_with(self, other: Bootstrap) -> bool:
        """Whether the two runs' replicates are the same resamplings of the same scenes."""
        return (self.task, self.scenes, self.seed, len(next(iter(self.replicates.values())))) == (
            other.task, other.scenes, other.seed, len(next(iter(other.replicates.values()))))


def save_evidence(path: str | Path, evidence: Evidence) -> None:
    """Write `evidence` to `path` atomically."""
    _write(path, evidence.task, {f"evidence/{k}": v for k, v in evidence.arrays().items()})


def bootstrap_of(evidence: Evidence, replicates: int = REPLICATES, seed: int = SEED) -> Bootstrap:
    """The run's metrics and their values under the fixed bootstrap replicates of its scenes."""
    reps = replicate_metrics(evidence, scene_weights(len(evidence.scenes), replicates, seed))
    return Bootstrap(evidence.task, tuple(evidence.scenes), seed, evidence.metrics(), reps)


def save_bootstrap(path: str | Path, bootstrap: Bootstrap) -> None:
    """Write a run's `Bootstrap` (scenes, metrics, replicates: kilobytes) to `path` atomically."""
    arrays = {"scenes": np.asarray(bootstrap.scenes, dtype=str), "bootstrap_seed": np.int64(bootstrap.seed)}
    arrays.update({f"metric/{k}": np.float64(v) for k, v in bootstrap.metrics.items()})
    arrays.update({f"bootstrap/{k}": v for k, v in bootstrap.replicates.items()})
    _write(path, bootstrap.task, arrays)


def load_bootstrap(path: str | Path) -> Bootstrap:
    """A run's `Bootstrap` as `save_bootstrap` wrote it."""
    path = Path(path)
    arrays = _read(path)
    try:
        return Bootstrap(
            task=str(arrays["task"]), scenes=tuple(str(s) for s in arrays["scenes"]), seed=int(arrays["bootstrap_seed"]),
            metrics={k.split("/", 1)[1]: float(v) for k, v in arrays.items() if k.startswith("metric/")},
            replicates={k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("bootstrap/")},
        )
    except KeyError as err:
        raise InputError(f"{path}: bootstrap file lacks {err.args[0]!r}") from None


def _write(path: str | Path, task: str, arrays: dict[str, np.ndarray]) -> None:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, format=np.int64(FORMAT), task=np.asarray(task), **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def load_evidence(path: str | Path) -> Evidence:
    """The evidence in `path`; an `InputError` naming the file when it is not an evidence file."""
    path = Path(path)
    return _evidence(path, _read(path))


def _read(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise InputError(f"{path}: no such evidence file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise InputError(f"{path}: not a readable evidence file ({err})") from None
    if "format" not in arrays or int(arrays["format"]) != FORMAT:
        raise InputError(f"{path}: not an evidence file of format {FORMAT}")
    return arrays


def _evidence(path: Path, arrays: dict[str, np.ndarray]) -> Evidence:
    inner = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("evidence/")}
    task = str(arrays.get("task"))
    try:
        if task == "det":
            return DetectionEvidence.from_arrays(inner)
        if task == "seg":
            return SegmentationEvidence.from_arrays(inner)
    except KeyError as err:
        raise InputError(f"{path}: evidence file lacks {err.args[0]!r}") from None
    raise InputError(f"{path}: unknown evidence task {task!r}")
