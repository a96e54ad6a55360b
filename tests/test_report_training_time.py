"""The report's training-time table: sums per sweep and for the shared anchors, on hand-built rows."""

from __future__ import annotations

import pandas as pd

from mjpbench.report.aggregate import Selection
from mjpbench.report.markdown import markdown_table
from mjpbench.report.training_time import training_time_table


def _row(run_id: str, sweep: str, seed: int, seconds: float, own: float | None = None,
         anchor: float | None = None, task: str = "det") -> dict:
    row = {"run_id": run_id, "sweep": sweep, "task": task, "preset": "small", "seed": seed, "seconds": seconds}
    if own is not None:
        row["info.finetune_seconds"] = own
    if anchor is not None:
        row["info.anchor_seconds"] = anchor
    return row


def _selection(rows: list[dict]) -> Selection:
    return Selection("small", pd.DataFrame(rows), pd.DataFrame(), "store")


def test_training_time_sums_each_sweep_counts_each_anchor_once_and_says_what_is_missing():
    sel = _selection([
        _row("a", "methods", 0, 4000.0, own=3600.0, anchor=7200.0),
        _row("b", "methods", 0, 2000.0, own=1800.0, anchor=7200.0),  # the same seed-0 anchor
        _row("c", "methods", 1, 900.0),  # before the record: no training time, no anchor time
        _row("d", "ratio", 1, 240.0, own=0.0),  # r = 0: the anchor itself, nothing after it
        _row("e", "ratio", 0, 60.0, own=5400.0, anchor=7200.0, task="seg"),  # another anchor: seg seed 0
    ])
    table = training_time_table(sel)
    assert not isinstance(table, str)
    lines = {row[0]: row[1:] for row in table.rows}
    # runs, recorded, hours, median minutes, last-process hours
    assert lines["methods"] == ("3", "2", "1.5", "45", "1.9")
    assert lines["ratio"] == ("2", "2", "1.5", "45", "0.1")
    assert lines["stage-1 anchors (shared)"] == ("3", "2", "4.0", "120", "–")  # det 0 and seg 0 known, det 1 not
    assert lines["all"] == ("5", "4", "3.0", "45", "2.0")
    assert [row[0] for row in table.rows] == ["methods", "ratio", "stage-1 anchors (shared)", "all"]
    assert table.notes == ("1 of 5 rows record no training time: written before their method recorded it; "
                           "their runs' cost is in no sum here.",
                           "1 of 3 anchors record no training time: trained before it was recorded.")
    text = markdown_table(table)
    assert "| methods | 3 | 2 | 1.5 | 45 | 1.9 |" in text


def test_a_store_where_no_row_records_training_time_gets_the_reason_instead():
    reason = training_time_table(_selection([_row("a", "methods", 0, 10.0)]))
    assert reason == "Training-time table omitted: no row records its training time (info.finetune_seconds)."
