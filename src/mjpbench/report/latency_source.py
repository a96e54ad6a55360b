"""Which latency a report table shows: the interleaved pass (`mjpbench latency`) or the sweep's own.

The sweep measures each run's latency while other runs share the cores, so those figures are not
comparable between rows. When every row of a table was timed in one interleaved pass (all models
in one process, one thread, same inputs), the Latency column shows that pass's medians and a
"× anchor" column their ratio to the MJP anchor's median in the same pass. Otherwise the table
keeps the sweep's latency with its caveat: numbers of different passes, or of a pass and of the
sweep, are never put in one column, and a note says why the pass is not shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from mjpbench.report.aggregate import column, devices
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
    return [isinstance(v, (int, float)) and v == v for v in column(frame, INTERLEAVED_MEDIAN)]


def sweep_caption(frame: pd.DataFrame) -> str:
    where = "; ".join(devices(frame)) or "unknown device"
    return (f"Latency: median of batch-1 forwards on {where}, voxelization included, and the predictor for "
            "pruned rows (absolute times on shared CPUs mean little: compare rows measured alike).")


def latency_source(frame: pd.DataFrame) -> LatencySource:
    """The latency of the table built from `frame` (its successful rows); see the module docstring."""
    timed = _timed(frame)
    passes = sorted({p for p, t in zip(_texts(frame, INTERLEAVED_PASS), timed) if t and p is not None})
    if not any(timed):
        return LatencySource(SWEEP_MEDIAN, None, sweep_caption(frame))
    if not all(timed) or len(passes) != 1:
        parts = []
        if not all(timed):
            parts.append(f"{sum(timed)} of {len(timed)} runs here were timed in an interleaved pass "
                         f"('mjpbench latency') and {len(timed) - sum(timed)} were not")
        if len(passes) > 1:
            parts.append(f"the timed runs come from {len(passes)} different passes ({', '.join(passes)})")
        note = (f"Latency: {' and '.join(parts)}, so the column shows every run's latency as its sweep measured "
                "it instead; run 'mjpbench latency' after the sweep to time all runs in one pass.")
        return LatencySource(SWEEP_MEDIAN, None, sweep_caption(frame), (note,))
    where = "; ".join(sorted({d for d in _texts(frame, INTERLEAVED_DEVICE) if d})) or "unknown device"
    threads = sorted({int(float(t)) for t in _texts(frame, INTERLEAVED_THREADS) if t})
    on = "one thread" if threads == [1] else f"{' / '.join(map(str, threads)) or 'unknown'} threads"
    caption = (f"Latency: median of batch-1 forwards from one interleaved pass on {on} ('mjpbench latency', pass "
               f"{passes[0]}, {where}): every run's saved model in one process, each round one forward of every "
               "model on the same held-out samples in shuffled order; voxelization included, and the predictor for "
               "pruned rows. × anchor: that median over the median of the same task, preset and seed's MJP anchor "
               "(r = 0) in the same pass.")
    no_anchor = [str(r) for r, v in zip(column(frame, "run_id"), column(frame, INTERLEAVED_RATIO))
                 if not (isinstance(v, (int, float)) and v == v)]
    notes = ()
    if no_anchor:
        notes = (f"× anchor leaves out {', '.join(sorted(no_anchor))}: the pass timed no MJP anchor (r = 0) of the "
                 "same task, preset and seed.",)
    return LatencySource(INTERLEAVED_MEDIAN, INTERLEAVED_RATIO, caption, notes)
