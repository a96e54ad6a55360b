"""What the benchmark cost in training time: per sweep (a lane of runs), the hours its rows record.

A row's `info.finetune_seconds` is its own training after the stage-1 anchor (MJP's stages 2-4,
a baseline's finetuning loops), summed over every process that trained part of it: a run killed
with its session and resumed in the next counts the killed processes' time too, which its partial
checkpoints carry. Rows written before a method recorded it have none and are counted apart. The
anchors, trained once per (task, seed) and shared by every run of that seed, are one line of their
own (`info.anchor_seconds`). `seconds` (every row has it) is the last process's wall time alone:
training, evaluation and measurement, without what earlier processes of a resumed run did.
"""

from __future__ import annotations

import math
import statistics

from mjpbench.report.aggregate import Selection, column
from mjpbench.report.table import Cell, Column, Table

ANCHORS_LABEL = "stage-1 anchors (shared)"
TOTAL_LABEL = "all"


def _finite(value: object) -> float | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(float(value)):
        return float(value)
    return None


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f}"


def _line(label: str, runs: int, recorded: list[float], last_process: list[float]) -> tuple[Cell, ...]:
    median = f"{statistics.median(recorded) / 60:.0f}" if recorded else "–"
    return (label, str(runs), str(len(recorded)), _hours(sum(recorded)) if recorded else "–", median,
            _hours(sum(last_process)) if last_process else "–")


def training_time_table(sel: Selection) -> Table | str:
    """One line per sweep, one for the shared anchors and one for all runs; omitted (with the
    reason) when no row records its training time."""
    rows = sel.ok
    sweeps = [str(s) for s in column(rows, "sweep")]
    own = [_finite(v) for v in column(rows, "info.finetune_seconds")]
    last = [_finite(v) for v in column(rows, "seconds")]
    if not any(v is not None for v in own):
        return "Training-time table omitted: no row records its training time (info.finetune_seconds)."
    lines: list[tuple[Cell, ...]] = []
    for sweep in sorted(set(sweeps)):
        picked = [i for i, s in enumerate(sweeps) if s == sweep]
        lines.append(_line(sweep, len(picked), [own[i] for i in picked if own[i] is not None],
                           [last[i] for i in picked if last[i] is not None]))
    # One anchor per (task, preset, seed): every run of that seed reads the same one.
    anchors: dict[tuple, float | None] = {}
    for task, preset, seed, value in zip(column(rows, "task"), column(rows, "preset"), column(rows, "seed"),
                                         column(rows, "info.anchor_seconds")):
        key, seconds = (str(task), str(preset), str(seed)), _finite(value)
        if seconds is not None or key not in anchors:  # a row from before the record must not erase it
            anchors[key] = seconds
    known = [v for v in anchors.values() if v is not None]
    lines.append(_line(ANCHORS_LABEL, len(anchors), known, []))  # an anchor has no row of its own
    lines.append(_line(TOTAL_LABEL, len(rows), [v for v in own if v is not None], [v for v in last if v is not None]))
    columns = (Column("sweep", "Sweep", "Sweep"), Column("runs", "Runs", "Runs"),
               Column("recorded", "Training recorded", "Training recorded"),
               Column("hours", "Training (h)", "Training (h)"),
               Column("median", "Median per run (min)", "Median per run (min)"),
               Column("last", "Last process (h)", "Last process (h)"))
    caption = (f"Training time of the runs (preset {sel.preset}): per sweep, how many rows record their own "
               "training after the stage-1 anchor and its sum in hours of process wall time, over every process "
               "that trained part of a run (a run resumed from its checkpoints counts the killed processes' time "
               "too); the anchors, shared by every run of a task and seed, once each. On one thread per process, "
               "as this project's CPU lanes run, hours are core-hours. The last column is every row's own "
               "`seconds`: its last process alone (training, evaluation, measurement).")
    notes = []
    missing = sum(v is None for v in own)
    if missing:
        notes.append(f"{missing} of {len(rows)} rows record no training time: written before their method "
                     "recorded it; their runs' cost is in no sum here.")
    unknown = len(anchors) - len(known)
    if unknown:
        notes.append(f"{unknown} of {len(anchors)} anchors record no training time: trained before it was recorded.")
    return Table("training_time", "Training time", caption, columns, tuple(lines), blocks=(len(lines) - 2,),
                 notes=tuple(notes))
