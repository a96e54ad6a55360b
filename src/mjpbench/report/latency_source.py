"""Which latency a report table shows: the interleaved passes (`mjpbench latency`) or the sweep's own.

The sweep measures each run's latency while other runs share the cores, so those figures are not
comparable between rows. A pass times saved models in one process on one thread, each beside the
stage-1 anchor of its seed, so once any row of a table was timed in a pass the Latency column shows
the passes' medians and a "× anchor" column each run's median over its anchor's in the same pass.
The ratio compares across passes (and machines); milliseconds only within one, which the caption
says when there are several. A cell averages the timed runs of its row alone, blank when none
was timed (their saved models were not on the machine that ran the pass), and a note says which
runs were timed: the sweep's under-load figures and the passes' are never put in one column.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from mjpbench.report.aggregate import column, devices, is_number
from mjpbench.report.table import Column
from mjpbench.store import INTERLEAVED_DEVICE, INTERLEAVED_MEDIAN, INTERLEAVED_PASS, INTERLEAVED_RATIO, INTERLEAVED_THREADS

SWEEP_MEDIAN = "latency_ms_median"
LATENCY_COLUMN = Column("latency", "Latency (ms)", "Latency (ms)", "ms")
RATIO_COLUMN = Column("latency_ratio", "× anchor", r"$\times$ anchor", "ratio")


@dataclass(frozen=True)
class LatencySource:
    field: str  # the row field the Latency column averages
    ratio_field: str | None  # the "× anchor" column's field; None: the table has no such column
    caption: str  # the caption's sentence on latency
    notes: tuple[str, ...] = ()  # why the pass is not shown, or which rows have no anchor

    @property
    def columns(self) -> tuple[Column, ...]:
        return (LATENCY_COLUMN,) if self.ratio_field is None else (LATENCY_COLUMN, RATIO_COLUMN)


def _texts(frame: pd.DataFrame, name: str) -> list[str | None]:
    return [None if v is None or v != v else str(v) for v in column(frame, name)]


def _timed(frame: pd.DataFrame) -> list[bool]:
    return [is_number(v) for v in column(frame, INTERLEAVED_MEDIAN)]


def sweep_caption(frame: pd.DataFrame) -> str:
    where = "; ".join(devices(frame)) or "unknown device"
    return (f"Latency: median of batch-1 forwards on {where}, voxelization included, and the predictor for "
            "pruned rows (absolute times on shared CPUs mean little: compare rows measured alike).")


def latency_source(frame: pd.DataFrame) -> LatencySource:
    """The latency of the table built from `frame` (its successful rows); see the module docstring."""
    timed = _timed(frame)
    if not any(timed):
        return LatencySource(SWEEP_MEDIAN, None, sweep_caption(frame))
    passes = sorted({p for p, t in zip(_texts(frame, INTERLEAVED_PASS), timed) if t and p is not None})
    where = "; ".join(sorted({d for d in _texts(frame, INTERLEAVED_DEVICE) if d})) or "unknown device"
    threads = sorted({int(float(t)) for t in _texts(frame, INTERLEAVED_THREADS) if t})
    on = "one thread" if threads == [1] else f"{' / '.join(map(str, threads)) or 'unknown'} threads"
    which = f"pass {passes[0]}" if len(passes) == 1 else f"{len(passes)} passes, {', '.join(passes)}"
    caption = (f"Latency: median of batch-1 forwards from interleaved passes on {on} ('mjpbench latency', {which}, "
               f"{where}): saved models in one process, each round one forward of every model on the same held-out "
               "samples in shuffled order; voxelization included, and the predictor for pruned rows. × anchor: that "
               "median over the median of the run's stage-1 anchor (same task, preset and seed, unpruned) timed in "
               "the same pass.")
    if len(passes) > 1:
        caption += " Milliseconds compare only within a pass; × anchor compares across passes."
    run_ids = [str(r) for r in column(frame, "run_id")]
    notes = []
    untimed = sorted(r for r, t in zip(run_ids, timed) if not t)
    if untimed:
        timed_ids = sorted(r for r, t in zip(run_ids, timed) if t)
        named = (f"only {', '.join(timed_ids)} were" if len(timed_ids) <= len(untimed)
                 else f"all but {', '.join(untimed)} were")
        notes.append(f"Latency: {len(timed_ids)} of {len(run_ids)} runs here were timed in an interleaved pass ({named}; "
                     "a run's saved model is only on the machine that ran it). A cell averages its row's timed runs "
                     "alone (one run: no interval) and is blank without any; the sweep's under-load figures are not "
                     "mixed in.")
    no_anchor = sorted(r for r, t, v in zip(run_ids, timed, column(frame, INTERLEAVED_RATIO))
                       if t and not is_number(v))
    if no_anchor:
        notes.append(f"× anchor leaves out {', '.join(no_anchor)}: the pass found no stage-1 anchor checkpoint of "
                     "their task, preset and seed.")
    return LatencySource(INTERLEAVED_MEDIAN, INTERLEAVED_RATIO, caption, tuple(notes))
