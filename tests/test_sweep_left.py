"""`--left`: what a run folder holds to resume from, read without training, and a sweep's runs
without a finished row (`mjpbench.sweep.left`)."""

from __future__ import annotations

import torch
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.methods.knob_search import KnobMatch
from mjpbench.sweep.left import run_progress
from mjpbench.sweep.matched import save_search

runner = CliRunner()


def test_an_absent_or_empty_run_folder_is_not_started(tmp_path):
    assert run_progress(tmp_path / "nowhere") == "not started"
    (tmp_path / "empty").mkdir()
    assert run_progress(tmp_path / "empty") == "not started"


def test_saved_stages_a_stages_partial_step_and_the_knob_search_in_words(tmp_path):
    run = tmp_path / "run"
    save_search(run / "match.json", KnobMatch(0.675, 2.78, 2.72, True, [(0.0, 4.3), (0.675, 2.78)]))
    torch.save({"model": {}, "stage": 2}, run / "stage2.pt")
    torch.save({"model": {}, "stage": 3}, run / "stage3.pt")
    torch.save({"step": 120, "model": {"w": torch.zeros(3)}, "optimizer": {}}, run / "stage4.partial.pt")
    assert run_progress(run) == "knob 0.675 searched; stages 2, 3 done; stage 4 at step 120"


def test_a_finetuning_loop_is_running_while_its_checkpoint_holds_the_optimizer_and_done_after(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    torch.save({"owner": "x", "step": 1125, "model": {}, "history": []}, run / "finetune2-1.pt")
    torch.save({"owner": "x", "step": 1500, "model": {}, "optimizer": {}, "order": []}, run / "finetune4-2.pt")
    assert run_progress(run) == "finetune2-1 done; finetune4-2 at step 1500"
    (run / "final_model.pt").write_bytes(b"")
    (run / "finetune4-2.pt").unlink()
    assert run_progress(run) == "finetune2-1 done; trained and saved, no row yet"


def test_a_search_without_a_knob_and_an_unreadable_checkpoint_are_said_so(tmp_path):
    run = tmp_path / "run"
    save_search(run / "match.json", None)
    (run / "finetune4-0.pt").write_bytes(b"not a checkpoint")
    (run / "stage3.partial.pt").write_bytes(b"")
    assert run_progress(run) == "searched: no knob to match; finetune4-0 unreadable; stage 3 at step ?"


def test_sweep_ratio_left_counts_the_grid_and_a_finished_row_leaves_it(tmp_path, monkeypatch):
    """The ratio sweep's two runs, one of them with a row: one left, with what its folder holds."""
    from mjpbench.store import RunKey, write_run
    from mjpbench.sweep.spec import SweepSpec

    store, work = tmp_path / "store", tmp_path / "work"
    args = ["sweep", "ratio", "--from", "0", "--to", "0.5", "--step", "0.5", "--preset", "tiny",
            "--store", str(store), "--work", str(work), "--left"]
    first = runner.invoke(app, args, env={"COLUMNS": "250"})
    assert first.exit_code == 0, first.output
    assert "sweep ratio: 2 of 2 runs left" in first.output and first.output.count("not started") == 4  # runs, anchors
    spec = SweepSpec(name="ratio", preset="tiny", methods=("mjp",), ratios=(0.0, 0.5))
    done, running = spec.runs()
    assert isinstance(done, RunKey)
    write_run(store, {"run_id": done.run_id, "status": "ok", "task": "det", "method": "mjp"})
    torch.save({"step": 7, "optimizer": {}}, (work / "runs" / running.run_id).mkdir(parents=True) or
               work / "runs" / running.run_id / "stage2.partial.pt")
    second = runner.invoke(app, args, env={"COLUMNS": "250"})
    assert second.exit_code == 0, second.output
    assert "1 of 2 runs left" in second.output and done.run_id not in second.output
    assert running.run_id in second.output and "stage 2 at step 7" in second.output


def test_a_run_and_an_anchor_in_training_by_another_process_say_so(tmp_path):
    from _lock_fixtures import HeldElsewhere
    from mjpbench.presets import TINY
    from mjpbench.sweep.left import grid_left
    from mjpbench.sweep.spec import SweepSpec
    from mjpbench.train.checkpoints import anchor_path

    spec = SweepSpec(name="ratio", preset="tiny", methods=("mjp",), ratios=(0.5,))
    key, work = spec.runs()[0], tmp_path / "work"
    with HeldElsewhere(work / "runs" / key.run_id) as run, \
            HeldElsewhere(anchor_path(work / "anchors", TINY, "det", 0).parent) as anchor:
        (left,) = grid_left(spec, tmp_path / "store", work).left
    assert left.progress == "not started"
    assert left.note == (f"in training by another process ({run.holder}); "
                         f"its anchor first (not started, in training by another process ({anchor.holder}))")
    (after,) = grid_left(spec, tmp_path / "store", work).left
    assert after.note == "its anchor first (not started)"
