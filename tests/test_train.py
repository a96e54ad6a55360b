"""Four-stage training on the tiny preset: resume, the shared anchor, determinism, scale-out."""

import json
import os
import re
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from _model_fixtures import training_samples
from mjpbench.cli import app
from mjpbench.errors import InputError
from mjpbench.presets import TINY
from mjpbench.train.losses import penalty_loss, sparsity_loss
from mjpbench.model.mjp_model import KeepMasks
from mjpbench.train.trainer import TrainSpec, train_mjp

PRESET = replace(TINY, train=replace(TINY.train, stage_iters=(1, 1, 1, 1), batch_size=2, train_samples=2, val_samples=1))
runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return training_samples(tmp_path_factory.mktemp("cache"), PRESET)


def _states_equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_rerun_resumes_and_the_anchor_is_shared_across_ratios(tmp_path, data):
    train, val = data
    anchors = tmp_path / "anchors"
    first = train_mjp(TrainSpec(PRESET, "det", 0.5), tmp_path / "r50", anchors, train, val)
    assert first.stages_run == [1, 2, 3, 4] and first.stages_skipped == []
    assert {p.name for p in (tmp_path / "r50").iterdir()} >= {"stage2.pt", "stage3.pt", "stage4.pt"}
    assert first.anchor.exists() and first.anchor.parent.parent == anchors
    drop = first.final_eval["drop"]
    assert abs(drop["voxels"] - 0.5) < 0.01 and abs(drop["tokens"] - 0.5) < 0.01

    again = train_mjp(TrainSpec(PRESET, "det", 0.5), tmp_path / "r50", anchors, train, val)
    assert again.stages_run == [] and again.stages_skipped == [1, 2, 3, 4]
    assert _states_equal(again.model.state_dict(), first.model.state_dict())

    other = train_mjp(TrainSpec(PRESET, "det", 0.3), tmp_path / "r30", anchors, train, val)
    assert other.stages_run == [2, 3, 4] and other.stages_skipped == [1]


def test_same_seed_gives_identical_weights_and_metrics(tmp_path, data):
    train, val = data
    a = train_mjp(TrainSpec(PRESET, "seg", 0.3), tmp_path / "a", tmp_path / "anchors_a", train, val)
    b = train_mjp(TrainSpec(PRESET, "seg", 0.3), tmp_path / "b", tmp_path / "anchors_b", train, val)
    assert _states_equal(a.model.state_dict(), b.model.state_dict())
    assert a.final_eval["metrics"] == b.final_eval["metrics"]


def test_a_run_folder_of_another_spec_is_refused(tmp_path, data):
    train, val = data
    train_mjp(TrainSpec(PRESET, "det", 0.5), tmp_path / "run", tmp_path / "anchors", train, val, stop_after=2)
    with pytest.raises(InputError, match="holds checkpoints of another run"):
        train_mjp(TrainSpec(PRESET, "det", 0.4), tmp_path / "run", tmp_path / "anchors", train, val)


def test_loss_terms_on_hand_built_values():
    keep = KeepMasks(voxels=torch.tensor([1.0, 0.0, 0.0, 1.0]), tokens=torch.tensor([[1.0, 1.0, 1.0, 0.0]]))
    # voxels drop 0.5, tokens 0.25; target 0.5 → ((0)^2 + (0.25)^2) / 2
    assert sparsity_loss(keep, 0.5).item() == pytest.approx(0.03125)
    assert penalty_loss(torch.tensor(3.0), torch.tensor(2.0), 0.5).item() == pytest.approx(0.5)
    assert penalty_loss(torch.tensor(1.0), torch.tensor(2.0), 0.5).item() == 0.0


def test_spec_validation():
    with pytest.raises(InputError, match="ratio"):
        TrainSpec(PRESET, "det", 1.0)
    with pytest.raises(InputError, match="task"):
        TrainSpec(PRESET, "cls", 0.5)
    with pytest.raises(InputError, match="views"):
        TrainSpec(PRESET, "det", 0.5, views=0)


def test_train_command_writes_run_json(tmp_path):
    args = ["train", "--preset", "tiny", "--task", "det", "--ratio", "0.5", "--iters", "1,1,1,1",
            "--out", str(tmp_path / "run"), "--anchors", str(tmp_path / "anchors"), "--cache", str(tmp_path / "cache"),
            "--stop-after", "2", "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["stages_run"] == [1, 2]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["stages_run"] == [1, 2]


def test_train_curve_points_sets_the_stage_1_evaluations(tmp_path):
    args = ["train", "--preset", "tiny", "--task", "det", "--ratio", "0", "--iters", "4,1,1,1", "--curve-points", "2",
            "--out", str(tmp_path / "run"), "--anchors", str(tmp_path / "anchors"), "--cache", str(tmp_path / "cache"),
            "--stop-after", "1", "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert [point["step"] for point in json.loads(result.stdout)["learning_curve"]] == [2, 4]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--ratio", "1.0"], "ratio: must be in [0, 1)"),
        (["--task", "cls"], "task: must be one of det, seg"),
        (["--views", "7"], "views"),
        (["--preset", "huge"], "unknown preset 'huge'"),
        (["--iters", "1,2"], "--iters: expected four positive integers"),
        (["--curve-points", "0"], "--curve-points: must be at least 1"),
    ],
)
def test_train_bad_input_exits_2(tmp_path, extra, message):
    result = runner.invoke(app, ["train", "--out", str(tmp_path / "r"), *extra])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_torchrun_two_processes_end_with_identical_weights(tmp_path):
    worker = Path(__file__).with_name("ddp_worker.py")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
           "--master-port", str(_free_port()), str(worker), str(tmp_path)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0 = torch.load(tmp_path / "rank0.pt")
    r1 = torch.load(tmp_path / "rank1.pt")
    assert _states_equal(r0, r1)


def test_two_threads_give_identical_weights_too(tmp_path, data):
    train, val = data
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        a = train_mjp(TrainSpec(PRESET, "seg", 0.3), tmp_path / "a", tmp_path / "anchors_a", train, val)
        b = train_mjp(TrainSpec(PRESET, "seg", 0.3), tmp_path / "b", tmp_path / "anchors_b", train, val)
    finally:
        torch.set_num_threads(before)
    assert _states_equal(a.model.state_dict(), b.model.state_dict())


def test_soft_scores_option_names_its_own_run_and_keeps_old_keys():
    from mjpbench.errors import InputError
    from mjpbench.presets import TINY
    from mjpbench.train.trainer import TrainSpec, build_model

    raw, std = TrainSpec(TINY), TrainSpec(TINY, soft_scores="standardized")
    assert "soft_scores" not in raw.to_dict() and std.to_dict()["soft_scores"] == "standardized"
    assert raw.key != std.key
    assert build_model(std).standardize_soft_scores and not build_model(raw).standardize_soft_scores
    with pytest.raises(InputError, match="soft_scores"):
        TrainSpec(TINY, soft_scores="cooked")


def test_train_command_through_a_pipe_prints_plain_progress_lines(tmp_path):
    """CliRunner's streams are not terminals: progress comes as timestamped lines on stderr."""
    args = ["train", "--preset", "tiny", "--task", "det", "--ratio", "0.5", "--iters", "1,1,1,1",
            "--out", str(tmp_path / "run"), "--anchors", str(tmp_path / "anchors"), "--cache", str(tmp_path / "cache"),
            "--stop-after", "2"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    stamped = [line for line in lines if re.match(r"\d\d:\d\d:\d\d \[\d+:\d\d:\d\d\] ", line)]
    texts = [line.split("] ", 1)[1] for line in stamped]
    assert texts[0].startswith("train det preset tiny r=0.5 views=1 seed=0: stages 1..2")
    assert "stage 1 started: 1 iterations" in texts and "stage 2 started: 1 iterations" in texts
    assert any(re.match(r"stage 1 1/1 total=\S+ task=\S+ lr=\S+ [\d.]+ it/s, stage time \d+:\d\d:\d\d, ETA 0:00:00$", t) for t in texts)
    assert any(t.startswith("stage 1 eval at step 1: val mAP ") for t in texts)
    assert any(t.startswith("stage 2 done in ") for t in texts)
    assert texts[-1].startswith("train finished in ") and "stages run [1, 2]" in texts[-1]
    assert "stages run [1, 2], skipped []" in result.stdout  # the summary still goes to stdout


class _Killed(Exception):
    """Stands for the process being killed mid-stage."""


@pytest.mark.parametrize("killed_in, aids", [(1, False), (3, False), (1, True)])
def test_a_stage_killed_midway_resumes_to_the_weights_of_an_uninterrupted_run(tmp_path, data, killed_in, aids, monkeypatch):
    # The killed stage long enough to be killed inside it: 7 steps, a log event every 5, the kill on
    # the step-5 one, a partial checkpoint after every step (interval 0), so the run resumes from
    # step 4 with four steps of the log window's running loss to restore. With the training aids
    # on, the resumed stage must also draw the same CBGS epochs and transforms.
    iters = tuple(7 if stage == killed_in else 1 for stage in (1, 2, 3, 4))
    monkeypatch.setattr("mjpbench.train.trainer.LOG_EVERY", 5)
    preset = replace(PRESET, train=replace(PRESET.train, stage_iters=iters, augment=aids, class_balanced=aids))
    spec = TrainSpec(preset, ratio=0.5)
    train, val = data
    full = train_mjp(spec, tmp_path / "full", tmp_path / "anchors-full", train, val, checkpoint_every_s=0.0)

    def kill(event):
        if event.kind == "step" and event.stage == killed_in and event.step == 5:
            raise _Killed

    with pytest.raises(_Killed):
        train_mjp(spec, tmp_path / "run", tmp_path / "anchors", train, val, on_event=kill, checkpoint_every_s=0.0)
    stage_file = (tmp_path / "anchors").rglob("stage1.pt") if killed_in == 1 else [tmp_path / "run" / f"stage{killed_in}.pt"]
    partial = next((tmp_path / ("anchors" if killed_in == 1 else "run")).rglob(f"stage{killed_in}.partial.pt"))
    state = torch.load(partial, weights_only=False)
    assert state["step"] == 4 and state["seconds"] > 0
    assert not any(Path(f).exists() for f in stage_file)
    # The killed process's training time travels with the partial: a stand-in of 1000 s for it
    # must reappear in the resumed stage's total.
    state["seconds"] = 1000.0
    torch.save(state, partial)

    starts = []
    resumed = train_mjp(spec, tmp_path / "run", tmp_path / "anchors", train, val,
                        on_event=lambda e: starts.append((e.stage, e.step)) if e.kind == "start" else None,
                        checkpoint_every_s=0.0)
    assert (killed_in, 4) in starts  # the killed stage restarted from its partial, not from step 0
    assert not partial.exists()  # removed once the stage's checkpoint is written
    assert _states_equal(resumed.model.state_dict(), full.model.state_dict())
    a = torch.load(resumed.anchor if killed_in == 1 else tmp_path / "run" / f"stage{killed_in}.pt", weights_only=False)
    b = torch.load(full.anchor if killed_in == 1 else tmp_path / "full" / f"stage{killed_in}.pt", weights_only=False)
    assert _states_equal(a["model"], b["model"]) and a["history"] == b["history"]
    # Each stage's seconds: the killed one's includes the earlier process's 1000 s; the stages
    # loaded from checkpoints (the anchor, when a later stage was killed) keep what they recorded.
    assert 1000.0 < resumed.stage_seconds[killed_in] < 1000.0 + full.seconds + resumed.seconds
    assert set(resumed.stage_seconds) == set(full.stage_seconds) == {1, 2, 3, 4}
    assert all(0 < v < full.seconds for k, v in full.stage_seconds.items())
    assert full.finetune_seconds == pytest.approx(sum(full.stage_seconds[k] for k in (2, 3, 4)))
    assert torch.load(resumed.anchor, weights_only=False)["seconds"] == resumed.stage_seconds[1]
    final = torch.load(tmp_path / "run" / "stage4.pt", weights_only=False)
    assert final["stage_seconds"] == {k: resumed.stage_seconds[k] for k in (2, 3, 4)}
    assert resumed.finetune_seconds == pytest.approx(sum(final["stage_seconds"].values()))
    if killed_in != 1:
        assert resumed.finetune_seconds > 1000.0


def test_a_partial_checkpoint_of_another_run_is_refused(tmp_path, data):
    preset = replace(PRESET, train=replace(PRESET.train, stage_iters=(1, 12, 1, 1)))
    train, val = data

    def kill(event):
        if event.kind == "step" and event.stage == 2 and event.step == 10:
            raise _Killed

    with pytest.raises(_Killed):
        train_mjp(TrainSpec(preset, ratio=0.5), tmp_path / "run", tmp_path / "anchors", train, val,
                  on_event=kill, checkpoint_every_s=0.0)
    with pytest.raises(InputError, match="partial checkpoint of another run"):
        train_mjp(TrainSpec(preset, ratio=0.3), tmp_path / "run", tmp_path / "anchors", train, val, checkpoint_every_s=0.0)


def test_finetune_lr_scale_scales_stages_2_to_4_and_leaves_the_anchor(tmp_path, data):
    train, val = data
    two = replace(PRESET, train=replace(PRESET.train, stage_iters=(2, 2, 2, 2)))
    scaled = replace(two, train=replace(two.train, finetune_lr_scale=0.1))
    seen: dict[tuple[str, int], list[float]] = {}
    for name, preset in (("paper", two), ("scaled", scaled)):
        def log(event, name=name):
            if event.kind == "step":
                seen.setdefault((name, event.stage), []).append(event.lr)
        train_mjp(TrainSpec(preset, "det", 0.5), tmp_path / name, tmp_path / "anchors", train, val, on_event=log)
    assert ("scaled", 1) not in seen  # the anchor is shared: same key, trained once
    for stage in (2, 3, 4):
        assert seen[("scaled", stage)] == pytest.approx([0.1 * lr for lr in seen[("paper", stage)]])


def test_a_run_whose_anchor_another_process_trains_waits_and_then_loads_it(tmp_path, data):
    """Two processes needing one untrained anchor: the second waits for the first's lock, then loads
    the anchor the first saved instead of training it again."""
    import shutil

    from _lock_fixtures import HeldElsewhere
    from mjpbench.train import checkpoints

    train, val = data
    trained = train_mjp(TrainSpec(PRESET, "det", 0.0), tmp_path / "elsewhere", tmp_path / "anchors_a", train, val,
                        stop_after=1)
    anchor = checkpoints.anchor_path(tmp_path / "anchors", PRESET, "det", 0)
    other = HeldElsewhere(anchor.parent)
    events = []

    def on_event(event):
        events.append(event)
        if event.kind == "wait":  # the other process saves its anchor and lets go
            shutil.copy(trained.anchor, anchor)
            other.release()

    result = train_mjp(TrainSpec(PRESET, "det", 0.5), tmp_path / "r50", tmp_path / "anchors", train, val, on_event=on_event)
    assert [(e.kind, e.stage, e.note) for e in events if e.stage == 1] == [("wait", 1, other.holder), ("skip", 1, "")]
    assert result.stages_skipped == [1] and result.stages_run == [2, 3, 4]
