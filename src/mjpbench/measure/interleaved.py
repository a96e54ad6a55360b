"""One latency pass over every finished run: all saved models timed interleaved, in one process,
on one thread (`mjpbench latency`).

The latency a sweep records is measured while its other workers (and anyone else on the machine)
share the cores, so rows measured at different times are not comparable. This pass loads every
finished run's final model (`mjpbench.final_model`) and times them together:

- one process, `torch.set_num_threads(1)`: no intra-op threads competing for the cores;
- `warmup` untimed rounds, then `repeats` timed rounds; each round runs one batch-1 forward of
  every model, in an order shuffled anew each round (seeded, so a pass is reproducible), so a
  drift of the machine, or the cache state one model leaves to the next, hits every model alike;
- round k feeds every model sample k mod `samples` of the same held-out set: the first samples of
  the val split of the run's seed (synthetic), or of its dataroot. Runs of one preset and seed see
  identical inputs; the anchor ratio is only ever taken within those (and the oracle baseline
  knows the ground truth of its own seed's samples only).

Per run: median and p90 in ms, and the ratio of the median to its reference's median. The
reference is the stage-1 anchor of the run's task, preset and seed (`<work>/anchors/.../stage1.pt`,
the unpruned model every run of that seed finetunes from, as `mjpbench.train.checkpoints` files it),
rebuilt and timed in the same rounds, unpruned. It is timed in every pass that times a run of its
seed, so ratios of different passes, even of different machines, compare: a run whose saved model
only one machine held is timed there, against its anchor timed beside it. Without the anchor's
checkpoint under `work` the run's `ratio` and `anchor` are None.

CPU only: models are loaded onto the CPU whatever device trained them.
"""

from __future__ import annotations

import datetime as _dt
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mjpbench import store as result_store
from mjpbench.errors import InputError
from mjpbench.final_model import FinalModel, final_model_path, load_final_model
from mjpbench.measure.latency import device_name
from mjpbench.model.batch import Batch, collate
from mjpbench.model.mjp_model import MJPModel
from mjpbench.train.checkpoints import anchor_path
from mjpbench.train.trainer import load_anchor
from mjpbench.store import (
    INTERLEAVED_ANCHOR,
    INTERLEAVED_DEVICE,
    INTERLEAVED_MEDIAN,
    INTERLEAVED_P90,
    INTERLEAVED_PASS,
    INTERLEAVED_RATIO,
    INTERLEAVED_REPEATS,
    INTERLEAVED_THREADS,
)

THREADS = 1


@dataclass(frozen=True)
class RunLatency:
    run_id: str
    median_ms: float
    p90_ms: float
    anchor: str | None  # the reference's name (its anchor folder); None without its checkpoint
    ratio: float | None  # median_ms / the reference's median_ms in this pass
    samples_ms: tuple[float, ...]


@dataclass(frozen=True)
class AnchorLatency:
    """A reference timed in the pass: the stage-1 anchor of one task, preset and seed, unpruned."""

    name: str  # its folder under <work>/anchors, e.g. "det-small-830f2c255f23"
    median_ms: float
    p90_ms: float


@dataclass(frozen=True)
class InterleavedPass:
    pass_id: str  # UTC time the pass started, e.g. "20261215T101500Z"
    threads: int
    repeats: int
    warmup: int
    samples: int
    device: str
    runs: tuple[RunLatency, ...]  # in run id order
    anchors: tuple[AnchorLatency, ...]  # the references timed, in name order
    missing: tuple[str, ...]  # finished runs with no saved final model: not timed, rows untouched


def _check_rounds(repeats: int, warmup: int) -> None:
    if repeats < 1:
        raise InputError(f"--repeats: must be at least 1, got {repeats}")
    if warmup < 0:
        raise InputError(f"--warmup: must be at least 0, got {warmup}")


def time_interleaved(forwards: Sequence[Callable[[int], object]], repeats: int, warmup: int, seed: int = 0,
                     clock: Callable[[], float] = time.perf_counter) -> list[list[float]]:
    """Milliseconds of each `forwards[i](round)` over the timed rounds, one call of every forward
    per round in a freshly shuffled order.

    >>> [len(t) for t in time_interleaved([lambda r: None, lambda r: None], repeats=3, warmup=1)]
    [3, 3]
    """
    _check_rounds(repeats, warmup)
    rng = random.Random(seed)
    order = list(range(len(forwards)))
    times: list[list[float]] = [[] for _ in forwards]
    for round_index in range(warmup + repeats):
        rng.shuffle(order)
        for i in order:
            start = clock()
            forwards[i](round_index)
            elapsed = clock() - start
            if round_index >= warmup:
                times[i].append(elapsed * 1e3)
    return times


def held_out_batches(final: FinalModel, count: int, work: Path) -> list[Batch]:
    """The first `count` held-out samples of the run's seed (or dataroot), as batch-1 inputs."""
    from mjpbench.data.dataset import SceneDataset

    preset = final.model.preset
    if final.data is None:
        dataset = SceneDataset.synthetic(preset, final.seed, "val", count, cache_dir=work / "cache")
    else:
        dataset = SceneDataset.from_dataroot(final.data, preset, split="val")
        if len(dataset) == 0:
            raise InputError(f"{final.data}: the dataroot holds no samples")
    return [collate([dataset[i % len(dataset)]], preset, with_targets=False) for i in range(count)]


def _input_group(final: FinalModel) -> tuple[str, int, str | None]:
    # Seed matters only for synthetic scenes, but the anchor is per seed either way.
    return (final.preset, final.seed, final.data)


def _anchor_checkpoint(final: FinalModel, work: Path) -> Path:
    """Where (under `work/anchors`) the stage-1 anchor `final` was finetuned from is kept."""
    return anchor_path(work / "anchors", final.model.preset, final.task, final.seed)


def _anchor_model(final: FinalModel, checkpoint: Path) -> FinalModel:
    """That anchor rebuilt as an unpruned forward on the same held-out inputs as `final`."""
    model = MJPModel(final.model.preset, final.task, views=1)
    load_anchor(model, checkpoint)
    model.eval()
    name = checkpoint.parent.name
    return FinalModel(name, model, 0.0, "off", "topk", final.task, final.preset, 1, final.seed, final.data)


def _forward(final: FinalModel, batches: list[Batch]) -> Callable[[int], object]:
    model, ratio, mode, selection = final.model, final.ratio, final.mode, final.selection

    def run(round_index: int) -> object:
        return model(batches[round_index % len(batches)], ratio, mode=mode, selection=selection)

    return run


def interleaved_pass(store: Path, work: Path, repeats: int = 20, warmup: int = 2, samples: int = 2,
                     seed: int = 0, clock: Callable[[], float] = time.perf_counter) -> InterleavedPass:
    """Time every finished run of `store` whose final model is under `work` (module docstring).

    Raises `InputError` when the store has no rows, no finished rows, or no saved model at all."""
    store, work = Path(store), Path(work)
    _check_rounds(repeats, warmup)  # before minutes of loading, not after
    if samples < 1:
        raise InputError(f"--samples: must be at least 1, got {samples}")
    if not (store / result_store.ROWS_DIR).is_dir():
        raise InputError(f"{store}: not a results store (no {result_store.ROWS_DIR}/ folder)")
    rows = list(result_store.iter_rows(store))
    if not rows:
        raise InputError(f"{store}: no result rows")
    finished = sorted((r for r in rows if r.get("status") == "ok"), key=lambda r: str(r["run_id"]))
    if not finished:
        raise InputError(f"{store}: no finished (status ok) runs to time")
    timed: dict[str, tuple[dict[str, Any], FinalModel]] = {}
    missing: list[str] = []
    for row in finished:
        path = final_model_path(work, str(row["run_id"]))
        if path.exists():
            timed[str(row["run_id"])] = (row, load_final_model(path))
        else:
            missing.append(str(row["run_id"]))
    if not timed:
        raise InputError(f"{work}: none of the {len(finished)} finished runs in {store} has a saved model "
                         f"(runs/<run_id>/final_model.pt); is --work the sweep's work folder?")

    anchors: dict[str, FinalModel] = {}
    anchor_of: dict[str, str | None] = {}
    for run_id, (_, final) in timed.items():
        checkpoint = _anchor_checkpoint(final, work)
        name = anchor_of[run_id] = checkpoint.parent.name if checkpoint.exists() else None
        if name is not None and name not in anchors:
            anchors[name] = _anchor_model(final, checkpoint)

    pass_id = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    batches: dict[tuple[str, int, str | None], list[Batch]] = {}
    models = [final for _, final in timed.values()] + list(anchors.values())
    for final in models:
        group = _input_group(final)
        if group not in batches:
            batches[group] = held_out_batches(final, samples, work)
    forwards = [_forward(final, batches[_input_group(final)]) for final in models]
    threads_before = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    try:
        device = device_name(torch.device("cpu"))
        with torch.no_grad():
            times = time_interleaved(forwards, repeats, warmup, seed, clock)
    finally:
        torch.set_num_threads(threads_before)

    ids = list(timed) + list(anchors)
    medians = {i: float(np.quantile(t, 0.5)) for i, t in zip(ids, times)}
    p90s = {i: float(np.quantile(t, 0.9)) for i, t in zip(ids, times)}
    runs = []
    for i, t in zip(timed, times):
        anchor = anchor_of[i]
        runs.append(RunLatency(i, medians[i], p90s[i], anchor,
                               None if anchor is None else medians[i] / medians[anchor], tuple(t)))
    references = tuple(AnchorLatency(name, medians[name], p90s[name]) for name in sorted(anchors))
    return InterleavedPass(pass_id, THREADS, repeats, warmup, samples, device, tuple(runs), references, tuple(missing))


def row_fields(result: InterleavedPass, run: RunLatency) -> dict[str, Any]:
    """The fields one timed run's row gains (see `mjpbench.store` for their names)."""
    return {INTERLEAVED_MEDIAN: run.median_ms, INTERLEAVED_P90: run.p90_ms, INTERLEAVED_RATIO: run.ratio,
            INTERLEAVED_ANCHOR: run.anchor, INTERLEAVED_PASS: result.pass_id, INTERLEAVED_THREADS: result.threads,
            INTERLEAVED_REPEATS: result.repeats, INTERLEAVED_DEVICE: result.device}


def record_pass(store: Path, result: InterleavedPass) -> int:
    """Add the pass's fields to every timed run's row, each rewritten atomically; returns how many.

    Each row is read again just before it is rewritten, so whatever else it holds is kept."""
    written = 0
    for run in result.runs:
        path = result_store.row_path(store, run.run_id)
        if not path.exists():
            continue  # removed from the store while the pass ran
        row = result_store.read_row(path)
        row.update(row_fields(result, run))
        result_store.write_row(store, row)
        written += 1
    return written
