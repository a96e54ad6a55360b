"""`mjpbench latency`: a tiny MJP sweep (r = 0 and r = 0.5) saves each run's final model; the
command times both interleaved on one thread beside their seed's stage-1 anchor, writes the fields
into the rows, and the report's latency columns come from them. Also: several passes, a missing
model or anchor, bad stores, the round order."""

import shutil

import pytest
import torch
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.final_model import final_model_path, load_final_model
from mjpbench.measure.interleaved import _anchor_checkpoint, _anchor_model, time_interleaved
from mjpbench.report import report_outputs
from mjpbench.store import load_rows, read_row, row_path, write_row
from mjpbench.sweep.runner import run_sweep
from mjpbench.sweep.spec import parse_spec

runner = CliRunner()
ANCHOR = "det-tiny-mjp-r0.00-v1-s0"
PRUNED = "det-tiny-mjp-r0.50-v1-s0"
FIELDS = ("latency_interleaved_ms_median", "latency_interleaved_ms_p90", "latency_interleaved_ratio",
          "latency_interleaved_anchor", "latency_interleaved_pass", "latency_interleaved_threads")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The real MJP method at toy budgets: one iteration per stage, one sample."""
    root = tmp_path_factory.mktemp("sweep")
    spec = parse_spec({"name": "ratio", "preset": "tiny", "methods": ["mjp"], "ratios": [0.0, 0.5],
                       "budget": {"iters": [1, 1, 1, 1], "train_samples": 1, "val_samples": 1},
                       "measure": {"samples": 1, "repeats": 1}}, "t.toml")
    summary = run_sweep(spec, root / "store", root / "work")
    assert (summary.done, summary.failed) == (2, 0), [r.get("error") for r in summary.rows]
    return root


def _copy(sweep, tmp_path):
    shutil.copytree(sweep, tmp_path, dirs_exist_ok=True)
    store, work = tmp_path / "store", tmp_path / "work"
    ids = list(load_rows(store)["run_id"])
    by_prefix = {prefix: next(i for i in ids if i.startswith(prefix)) for prefix in (ANCHOR, PRUNED)}
    return store, work, by_prefix


def _latency(store, work, *extra):
    return runner.invoke(app, ["latency", "--store", str(store), "--work", str(work), "--repeats", "3",
                               "--warmup", "1", "--samples", "1", *extra])


def _detection(store):
    return next(t for t in report_outputs(load_rows(store), str(store), figures=False).report.tables
                if t.key == "detection")


def test_sweep_saves_each_runs_final_model_with_its_forward(sweep, tmp_path):
    _, work, ids = _copy(sweep, tmp_path)
    anchor, pruned = (load_final_model(final_model_path(work, ids[k])) for k in (ANCHOR, PRUNED))
    assert (anchor.mode, anchor.ratio, pruned.mode, pruned.ratio) == ("off", 0.0, "hard", 0.5)
    assert (pruned.task, pruned.preset, pruned.views, pruned.seed, pruned.data) == ("det", "tiny", 1, 0, None)
    assert not pruned.model.training


def _anchor_folder(work):
    (folder,) = (work / "anchors").iterdir()  # one task, preset and seed: one stage-1 anchor
    return folder.name


def test_pass_writes_rows_ratios_to_the_stage1_anchor_and_the_report_shows_them(sweep, tmp_path):
    store, work, ids = _copy(sweep, tmp_path)
    threads = torch.get_num_threads()
    result = _latency(store, work)
    assert result.exit_code == 0, result.output
    assert torch.get_num_threads() == threads  # restored after the one-thread pass
    anchor_name = _anchor_folder(work)
    rows = [read_row(row_path(store, ids[k])) for k in (ANCHOR, PRUNED)]
    for row in rows:
        assert all(f in row for f in FIELDS) and row["latency_interleaved_threads"] == 1
        assert row["latency_interleaved_anchor"] == anchor_name and row["latency_interleaved_repeats"] == 3
        assert row["latency_interleaved_ms_p90"] >= row["latency_interleaved_ms_median"] > 0
        assert row["latency_ms_median"] is not None  # the sweep's own figure is kept
    assert rows[0]["latency_interleaved_pass"] == rows[1]["latency_interleaved_pass"]
    # One reference median for both rows: the ratios' quotient is the rows' quotient.
    reference = [r["latency_interleaved_ms_median"] / r["latency_interleaved_ratio"] for r in rows]
    assert reference[0] == pytest.approx(reference[1], rel=1e-12)
    assert ids[ANCHOR] in result.output and ids[PRUNED] in result.output and "2 rows updated" in result.output
    assert f"(stage-1 anchor {anchor_name})" in " ".join(result.output.split())

    table = _detection(store)
    assert [c.header for c in table.columns][2:5] == ["GFLOPs (MACs)", "Latency (ms)", "× anchor"]
    for i, row in enumerate(rows):  # Table I: r = 0 first
        assert table.text(i, "latency") == f"{row['latency_interleaved_ms_median']:.1f}"
        assert table.text(i, "latency_ratio") == f"{row['latency_interleaved_ratio']:.2f}"
    assert "interleaved passes on one thread" in table.caption and rows[0]["latency_interleaved_pass"] in table.caption
    assert "stage-1 anchor" in table.caption and "compare only within a pass" not in table.caption
    assert "shared CPUs" not in table.caption and table.notes == ()
    out = tmp_path / "report"
    assert runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--markdown", "--latex"]).exit_code == 0
    assert "| Latency (ms) | × anchor |" in (out / "tables.md").read_text()
    assert r"Latency (ms) & $\times$ anchor" in (out / "tables.tex").read_text()


def test_the_reference_is_the_seeds_stage1_anchor_unpruned_with_its_weights(sweep, tmp_path):
    _, work, ids = _copy(sweep, tmp_path)
    final = load_final_model(final_model_path(work, ids[PRUNED]))
    reference = _anchor_model(final, _anchor_checkpoint(final, work))
    assert reference.run_id == _anchor_folder(work)
    assert (reference.mode, reference.ratio, reference.task, reference.seed) == ("off", 0.0, "det", 0)
    assert not reference.model.training
    saved = torch.load(work / "anchors" / reference.run_id / "stage1.pt", weights_only=False)["model"]
    state = reference.model.state_dict()
    assert saved and all(torch.equal(state[k], v) for k, v in saved.items())


def test_rows_of_two_passes_keep_their_ratio_column_and_say_ms_compare_within_one(sweep, tmp_path):
    store, work, ids = _copy(sweep, tmp_path)
    assert _latency(store, work).exit_code == 0
    row = read_row(row_path(store, ids[PRUNED]))
    write_row(store, {**row, "latency_interleaved_pass": "19991231T000000Z"})
    table = _detection(store)
    assert table.text(1, "latency_ratio") == f"{row['latency_interleaved_ratio']:.2f}"
    assert table.text(1, "latency") == f"{row['latency_interleaved_ms_median']:.1f}"
    assert "2 passes" in table.caption and "19991231T000000Z" in table.caption
    assert "Milliseconds compare only within a pass" in table.caption and "shared CPUs" not in table.caption


def test_a_run_without_its_saved_model_is_listed_left_alone_and_blank_in_the_report(sweep, tmp_path):
    store, work, ids = _copy(sweep, tmp_path)
    final_model_path(work, ids[ANCHOR]).unlink()
    before = row_path(store, ids[ANCHOR]).read_bytes()
    result = _latency(store, work)
    assert result.exit_code == 0, result.output
    assert f"no saved model (not timed, rows left alone): {ids[ANCHOR]}" in " ".join(result.output.split())
    assert row_path(store, ids[ANCHOR]).read_bytes() == before
    assert read_row(row_path(store, ids[PRUNED]))["latency_interleaved_ratio"] > 0  # its anchor was timed anyway

    table = _detection(store)  # one row timed, one not: the untimed one blank, never its sweep figure
    assert "latency_ratio" in [c.key for c in table.columns]
    assert (table.text(0, "latency"), table.text(0, "latency_ratio")) == ("–", "–")
    assert table.text(1, "latency_ratio") != "–"
    assert any(n.startswith(f"Latency: 1 of 2 runs here were timed in an interleaved pass (only {ids[PRUNED]} were;")
               for n in table.notes)


def test_without_the_anchor_checkpoint_the_ms_are_kept_but_no_ratio(sweep, tmp_path):
    store, work, ids = _copy(sweep, tmp_path)
    shutil.rmtree(work / "anchors")
    result = _latency(store, work)
    assert result.exit_code == 0, result.output
    pruned = read_row(row_path(store, ids[PRUNED]))
    assert pruned["latency_interleaved_ms_median"] > 0
    assert pruned["latency_interleaved_ratio"] is None and pruned["latency_interleaved_anchor"] is None
    assert "no anchor checkpoint" in result.output
    table = _detection(store)
    assert table.text(1, "latency_ratio") == "–"
    assert any(n.startswith("× anchor leaves out ") and ids[PRUNED] in n for n in table.notes)


def _failed_only(path):
    write_row(path, {"run_id": "x", "status": "failed", "error": "boom"})


@pytest.mark.parametrize("case, message", [
    ("nothing", "not a results store"),
    ("empty", "no result rows"),
    ("failed", "no finished (status ok) runs"),
    ("no-models", "has a saved model"),
])
def test_bad_store_is_one_line_exit_2(sweep, tmp_path, case, message):
    store, work = tmp_path / "store", tmp_path / "work"
    if case == "empty":
        (store / "rows").mkdir(parents=True)
    elif case == "failed":
        (store / "rows").mkdir(parents=True)
        _failed_only(store)
    elif case == "no-models":
        shutil.copytree(sweep / "store", store)
    result = _latency(store, work)
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert lines[-1].startswith("error: ") and message in lines[-1] and "Traceback" not in result.output


def test_rounds_run_every_forward_once_in_a_shuffled_order():
    now = [0.0]
    calls: list[tuple[int, int]] = []

    def forward(i):
        def run(round_index):
            calls.append((round_index, i))
            now[0] += (i + 1) / 1e3  # forward i takes i + 1 ms
        return run

    times = time_interleaved([forward(i) for i in range(4)], repeats=5, warmup=2, clock=lambda: now[0])
    assert [len(t) for t in times] == [5] * 4  # warm-up rounds are not timed
    assert [t[0] for t in times] == pytest.approx([1.0, 2.0, 3.0, 4.0])
    rounds = [[i for r, i in calls if r == k] for k in range(7)]
    assert all(sorted(order) == [0, 1, 2, 3] for order in rounds)
    assert len({tuple(order) for order in rounds}) > 1  # the order changes between rounds
    with pytest.raises(ValueError, match="--repeats"):
        time_interleaved([forward(0)], repeats=0, warmup=0)
