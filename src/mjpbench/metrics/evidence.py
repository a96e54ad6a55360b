"""Evidence files: a run's per-scene evaluation evidence as one compressed `.npz`.

A results row holds the metrics; its evidence file holds what they were computed from, scene by
scene (`DetectionEvidence` for det, `SegmentationEvidence` for seg), and the run's metrics under
the project's fixed bootstrap replicates (`mjpbench.metrics.bootstrap`), computed once when the
file is written: a report then pairs runs replicate by replicate without recomputing mAP a
thousand times per run. Runs on the same scenes share the replicates, so their differences are
paired.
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


def save_evidence(path: str | Path, evidence: Evidence, replicates: int = REPLICATES, seed: int = SEED) -> None:
    """Write `evidence` and its bootstrap replicates (none when fewer than two scenes, where no
    bootstrap exists) to `path` atomically."""
    arrays = {f"evidence/{k}": v for k, v in evidence.arrays().items()}
    if len(evidence.scenes) >= 2:
        for name, values in replicate_metrics(evidence, scene_weights(len(evidence.scenes), replicates, seed)).items():
            arrays[f"bootstrap/{name}"] = values
    buffer = io.BytesIO()
    np.savez_compressed(buffer, format=np.int64(FORMAT), task=np.asarray(evidence.task), bootstrap_seed=np.int64(seed),
                        **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def load_bootstrap(path: str | Path) -> Bootstrap:
    """The metrics and stored replicates of an evidence file."""
    path = Path(path)
    arrays = _read(path)
    evidence = _evidence(path, arrays)
    replicates = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("bootstrap/")}
    if not replicates:
        raise InputError(f"{path}: holds no bootstrap replicates (fewer than two scenes)")
    return Bootstrap(evidence.task, evidence.scenes, int(arrays["bootstrap_seed"]), evidence.metrics(), replicates)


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
