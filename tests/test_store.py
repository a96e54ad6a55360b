import json

import pytest

from mjpbench.errors import InputError
from mjpbench.store import (
    RunKey,
    check_writable,
    finished_ids,
    load_rows,
    merge_stores,
    row_path,
    write_row,
)


def _row(run_id, status="ok", **extra):
    return {"run_id": run_id, "status": status, "task": "det", "preset": "tiny", "method": "mjp",
            "ratio": extra.pop("ratio", 0.5), "views": 1, "seed": 0, **extra}


def test_run_id_names_every_key_field():
    key = RunKey("seg", "small", "mjp", 0.3, 4, 2, "abc")
    assert key.run_id == "seg-small-mjp-r0.30-v4-s2-abc"
    assert RunKey("det", "small", "mjp", 0.0, 1, 0).run_id == "det-small-mjp-r0.00-v1-s0"


def test_rows_round_trip_and_nan_becomes_null(tmp_path):
    write_row(tmp_path, _row("a", gflops=float("nan"), x=1.5))
    stored = json.loads(row_path(tmp_path, "a").read_text())
    assert stored["gflops"] is None and stored["x"] == 1.5
    frame = load_rows(tmp_path)
    assert list(frame["run_id"]) == ["a"]
    assert list(frame.columns[:2]) == ["run_id", "status"]


def test_frame_order_is_independent_of_write_order(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    rows = [_row("r1", ratio=0.3), _row("r2", ratio=0.0), _row("r3", ratio=0.6, extra=1)]
    for r in rows:
        write_row(a, r)
    for r in reversed(rows):
        write_row(b, r)
    fa, fb = load_rows(a), load_rows(b)
    assert fa.equals(fb)
    assert list(fa["ratio"]) == [0.0, 0.3, 0.6]


def test_failed_rows_are_not_finished(tmp_path):
    write_row(tmp_path, _row("ok1"))
    write_row(tmp_path, _row("bad", status="failed", error="boom"))
    assert finished_ids(tmp_path) == {"ok1"}


def test_merge_keeps_ok_over_failed_and_counts(tmp_path):
    s1, s2, target = tmp_path / "s1", tmp_path / "s2", tmp_path / "t"
    write_row(s1, _row("x", status="failed", error="e", finished_at="2026-01-01"))
    write_row(s1, _row("y"))
    write_row(s2, _row("x", status="ok", finished_at="2026-01-02"))
    counts = merge_stores([s1, s2], target)
    assert counts == {"rows": 2, "copied": 3}
    assert finished_ids(target) == {"x", "y"}
    # merging again changes nothing
    assert merge_stores([s1, s2], target)["copied"] == 0


def test_merge_rejects_a_folder_that_is_not_a_store(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a results store"):
        merge_stores([tmp_path / "empty"], tmp_path / "t")


def test_unwritable_store_is_an_input_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="not writable"):
        check_writable(blocker / "store")


def test_the_write_check_leaves_another_sweeps_files_alone(tmp_path):
    # Two sweeps starting at once on one store: one's probe must survive the other's check.
    rows = tmp_path / "rows"
    rows.mkdir()
    (rows / ".write-probe").write_text("")
    check_writable(tmp_path)
    assert sorted(p.name for p in rows.iterdir()) == [".write-probe"]


def test_corrupt_row_names_the_file(tmp_path):
    write_row(tmp_path, _row("a"))
    row_path(tmp_path, "a").write_text("{not json")
    with pytest.raises(InputError, match=r"a\.json: not a valid result row"):
        load_rows(tmp_path)


def test_a_run_keeps_its_bootstrap_file_only_while_its_row_is_a_successful_evaluation(tmp_path):
    from mjpbench.store import bootstrap_path, write_run

    replicates = tmp_path / "work-bootstrap.npz"
    replicates.write_bytes(b"replicates of run a")
    write_run(tmp_path / "s", _row("a"), replicates)
    assert bootstrap_path(tmp_path / "s", "a").read_bytes() == b"replicates of run a"
    # the same run id failing on a rerun: its old replicates go, the failed row stays alone
    write_run(tmp_path / "s", _row("a", status="failed", error="boom"), replicates)
    assert not bootstrap_path(tmp_path / "s", "a").exists()
    write_run(tmp_path / "s", _row("a"), replicates)
    write_run(tmp_path / "s", _row("a"), tmp_path / "absent.npz")  # re-evaluated with < 2 scenes
    assert not bootstrap_path(tmp_path / "s", "a").exists()
