"""The results store: one tidy row per run (task, preset, method, ratio, views, seed).

Layout: `<store>/rows/<run_id>.json`, one file per row, each written atomically, so a killed
sweep leaves complete rows or none, shards running on several machines never write the same
file, and merging stores is copying files. `<store>/bootstrap/<run_id>.npz` (kilobytes; see
`mjpbench.metrics.evidence`) holds the run's metrics under the fixed scene-bootstrap replicates,
written before its row, so a row never points at a missing file. `load_rows` returns them as a pandas DataFrame in a
fixed order; reports are pure functions of that frame.

Row fields (flat, so a row is one line of a table):
    run_id, status ("ok" | "failed"), error, task, preset, method, ratio, views, seed, selection,
    knob (the method's own setting, e.g. a channel ratio), ratio_realized_voxels/_points/_tokens,
    gflops (total, MACs), gflops.<module>, params, latency_ms_median, latency_ms_p90,
    latency_ms.<module>, metric.<name> (mAP, NDS, mATE..mAAE, mIoU, iou.<class>, ap.<class>),
    device, torch, git_sha, config_hash, seconds, finished_at
Added by `mjpbench latency` (one interleaved timing pass of every finished run, after a sweep):
    latency_interleaved_ms_median, _ms_p90, _ratio (median / its anchor's median, null without
    an anchor in the pass), _anchor (that run's id), _pass (the pass id), _threads, _repeats, _device
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from mjpbench.errors import InputError
from mjpbench.fileio import atomic_write_bytes, atomic_write_text, dumps

if TYPE_CHECKING:
    from mjpbench.metrics.evidence import Bootstrap

ROWS_DIR = "rows"
BOOTSTRAP_DIR = "bootstrap"
KEY_COLUMNS: tuple[str, ...] = ("task", "preset", "method", "ratio", "views", "seed")
FIRST_COLUMNS: tuple[str, ...] = ("run_id", "status", *KEY_COLUMNS, "selection", "knob")
# The fields of the interleaved latency pass (`mjpbench.measure.interleaved`), which the report reads.
INTERLEAVED_MEDIAN = "latency_interleaved_ms_median"
INTERLEAVED_P90 = "latency_interleaved_ms_p90"
INTERLEAVED_RATIO = "latency_interleaved_ratio"
INTERLEAVED_ANCHOR = "latency_interleaved_anchor"
INTERLEAVED_PASS = "latency_interleaved_pass"
INTERLEAVED_THREADS = "latency_interleaved_threads"
INTERLEAVED_REPEATS = "latency_interleaved_repeats"
INTERLEAVED_DEVICE = "latency_interleaved_device"


# Suffixes a comparison adds to a run's variant (and so to its row's config hash): "-matched" for a
# run at MJP's GFLOPs (`sweep.matched`), "-matched-<method>" for one at another method's GFLOPs
# (`compare-methods --match-to`), "-k0.300" for a knob-curve point. The report reads them back to keep
# a method's kinds of runs apart (`report.aggregate.comparison`).
MATCHED_SUFFIX = "matched"
KNOB_SUFFIX_PREFIX = "k"
# The method whose GFLOPs a matched comparison targets unless told otherwise (Table III's).
DEFAULT_MATCH_TARGET = "mjp"
# How close a matched run's GFLOPs must come to its target's (relative), searched and reported alike.
MATCH_TOLERANCE = 0.05


def matched_suffix(target: str = DEFAULT_MATCH_TARGET) -> str:
    """The variant suffix of a run matched to `target`'s GFLOPs: "matched" for MJP (the rows made
    before other targets existed keep their ids), "matched-<target>" for any other method."""
    return MATCHED_SUFFIX if target == DEFAULT_MATCH_TARGET else f"{MATCHED_SUFFIX}-{target}"


def match_target_of(suffix: str) -> str | None:
    """The method a variant suffix says its run was matched to (inverse of `matched_suffix`), or
    None when it is not a matched run's suffix.

    Example:
        >>> match_target_of("matched"), match_target_of("matched-mjp_ada3d_sample"), match_target_of("k0.300")
        ('mjp', 'mjp_ada3d_sample', None)
    """
    if suffix == MATCHED_SUFFIX:
        return DEFAULT_MATCH_TARGET
    prefix = f"{MATCHED_SUFFIX}-"
    if not suffix.startswith(prefix):
        return None
    return suffix[len(prefix):] or None


@dataclass(frozen=True)
class RunKey:
    """What names one run; equal keys are the same run (resume skips it when it is done)."""

    task: str
    preset: str
    method: str
    ratio: float
    views: int
    seed: int
    variant: str = ""  # a hash of everything else the run depends on (options, budgets)

    @property
    def run_id(self) -> str:
        base = f"{self.task}-{self.preset}-{self.method}-r{self.ratio:.2f}-v{self.views}-s{self.seed}"
        return f"{base}-{self.variant}" if self.variant else base


def check_writable(store: Path) -> Path:
    """The store folder, created if needed; an `InputError` if it cannot be written."""
    store = Path(store)
    try:
        (store / ROWS_DIR).mkdir(parents=True, exist_ok=True)
        # A probe of its own: sweeps started together on one store must not delete each other's.
        with tempfile.NamedTemporaryFile(dir=store / ROWS_DIR, prefix=".write-probe-"):
            pass
    except OSError as err:
        raise InputError(f"{store}: results folder is not writable ({err.strerror or err})") from None
    return store


def row_path(store: Path, run_id: str) -> Path:
    return Path(store) / ROWS_DIR / f"{run_id}.json"


def bootstrap_path(store: Path, run_id: str) -> Path:
    return Path(store) / BOOTSTRAP_DIR / f"{run_id}.npz"


def load_bootstraps(store: Path, run_ids: Iterable[str] | None = None) -> dict[str, Bootstrap]:
    """The scene-bootstrap replicates the store holds, by run id (all, or those of `run_ids`)."""
    from mjpbench.metrics.evidence import load_bootstrap

    folder = Path(store) / BOOTSTRAP_DIR
    wanted = None if run_ids is None else set(run_ids)
    out: dict[str, Bootstrap] = {}
    for path in sorted(folder.glob("*.npz")) if folder.is_dir() else ():
        if wanted is None or path.stem in wanted:
            out[path.stem] = load_bootstrap(path)
    return out


def write_run(store: Path, row: dict[str, Any], bootstrap_file: Path | None = None) -> Path:
    """Store a finished run: its bootstrap file first (copied atomically, when the run succeeded
    and has one; otherwise an older one of the same run id is removed, so the store never pairs a
    row with replicates it was not evaluated with), then its row, which marks the run done."""
    target = bootstrap_path(store, str(row["run_id"]))
    if row.get("status") == "ok" and bootstrap_file is not None and Path(bootstrap_file).is_file():
        atomic_write_bytes(target, Path(bootstrap_file).read_bytes())
    else:
        target.unlink(missing_ok=True)
    return write_row(store, row)


def write_row(store: Path, row: dict[str, Any]) -> Path:
    """Write (or replace) one row atomically."""
    if "run_id" not in row:
        raise ValueError("row has no run_id")
    path = row_path(store, str(row["run_id"]))
    atomic_write_text(path, dumps(row, indent=1) + "\n")
    return path


def read_row(path: Path) -> dict[str, Any]:
    try:
        row = json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not a valid result row (JSON error at line {err.lineno})") from None
    if not isinstance(row, dict) or "run_id" not in row:
        raise InputError(f"{path}: not a result row (no run_id)")
    return row


def iter_rows(store: Path) -> Iterable[dict[str, Any]]:
    folder = Path(store) / ROWS_DIR
    if not folder.is_dir():
        return
    for path in sorted(folder.glob("*.json")):
        yield read_row(path)


def finished_ids(store: Path) -> set[str]:
    """Run ids that completed successfully (a failed run is retried on resume)."""
    return {r["run_id"] for r in iter_rows(store) if r.get("status") == "ok"}


def is_finished(store: Path, run_id: str) -> bool:
    """Whether the store holds an "ok" row for `run_id` now (another process may have just written it)."""
    path = row_path(store, run_id)
    return path.is_file() and read_row(path).get("status") == "ok"


def rows_frame(rows: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """Rows as a DataFrame with a fixed column and row order (so reports are reproducible)."""
    frame = pd.DataFrame(list(rows))
    if frame.empty:
        return pd.DataFrame(columns=list(FIRST_COLUMNS))
    first = [c for c in FIRST_COLUMNS if c in frame.columns]
    rest = sorted(c for c in frame.columns if c not in first)
    frame = frame[first + rest]
    order = [c for c in ("task", "preset", "method", "views", "ratio", "seed", "run_id") if c in frame.columns]
    return frame.sort_values(order, kind="stable").reset_index(drop=True)


def load_rows(store: Path) -> pd.DataFrame:
    return rows_frame(iter_rows(store))


def merge_stores(sources: Iterable[Path], target: Path) -> dict[str, int]:
    """Copy every row of `sources` into `target`. A run present in several sources keeps its
    successful row over a failed one (and the newest `finished_at` among equals)."""
    check_writable(target)
    best: dict[str, dict[str, Any]] = {r["run_id"]: r for r in iter_rows(target)}
    copied = 0
    for src in sources:
        src = Path(src)
        if not (src / ROWS_DIR).is_dir():
            raise InputError(f"{src}: not a results store (no {ROWS_DIR}/ folder)")
        for row in iter_rows(src):
            old = best.get(row["run_id"])
            if old is None or _rank(row) > _rank(old):
                best[row["run_id"]] = row
                write_run(target, row, bootstrap_path(src, row["run_id"]))
                copied += 1
    return {"rows": len(best), "copied": copied}


def _rank(row: dict[str, Any]) -> tuple[int, str]:
    return (1 if row.get("status") == "ok" else 0, str(row.get("finished_at", "")))


def remove_store(store: Path) -> None:
    shutil.rmtree(store, ignore_errors=True)
