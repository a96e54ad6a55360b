"""The sweep runner end to end on the tiny preset, with stand-in methods so no training runs:
rows, resume after an interruption, failed runs recorded, CLI exit codes and messages."""

import json
import re

import pytest
import torch
from typer.testing import CliRunner

from _lock_fixtures import HeldElsewhere
from mjpbench.cli import app
from mjpbench.methods import registry
from mjpbench.methods.registry import PrunedModel
from mjpbench.model.mjp_model import MJPModel
from mjpbench.store import load_rows, row_path
from mjpbench.sweep.runner import HELD, SweepEvent, parse_shard, run_locked, run_sweep
from mjpbench.work_lock import require_free
from mjpbench.sweep.spec import load_spec, parse_spec
from mjpbench.train.trainer import StageEvent

runner = CliRunner()
TINY_BUDGET = {"iters": [1, 1, 1, 1], "train_samples": 1, "val_samples": 1}


class UntrainedMJP:
    """A fresh tiny model at the run's ratio: exercises evaluation, measurement and rows only."""

    name = "untrained"
    summary = "test stand-in"
    kind = "input"

    def build(self, ctx):
        torch.manual_seed(ctx.seed)
        model = MJPModel(ctx.preset, ctx.task, ctx.views).eval()
        return PrunedModel(model, ctx.ratio, "off" if ctx.ratio == 0 else "hard", ctx.selection)


class Chatty(UntrainedMJP):
    """The stand-in, reporting a two-iteration stage through the run's training callback."""

    name = "chatty"

    def build(self, ctx):
        report = ctx.on_event or (lambda _e: None)
        report(StageEvent("start", 4, 0, 2))
        for step in (1, 2):
            report(StageEvent("step", 4, step, 2, {"task": 1.5}, 1e-3, 2.0))
        report(StageEvent("done", 4))
        return super().build(ctx)


class Broken:
    name = "broken"
    summary = "always fails"
    kind = "input"

    def build(self, ctx):
        raise RuntimeError("out of cheese")


@pytest.fixture(autouse=True)
def stand_in_methods(monkeypatch):
    monkeypatch.setitem(registry.METHODS, "untrained", UntrainedMJP())
    monkeypatch.setitem(registry.METHODS, "broken", Broken())
    monkeypatch.setitem(registry.METHODS, "chatty", Chatty())


def _spec(methods=("untrained",), ratios=(0.0, 0.5)):
    return parse_spec({"name": "t", "preset": "tiny", "methods": list(methods), "ratios": list(ratios),
                       "budget": TINY_BUDGET, "measure": {"samples": 1, "repeats": 1}}, "t.toml")


def test_sweep_writes_rows_then_resumes_only_what_is_missing(tmp_path):
    store, work = tmp_path / "store", tmp_path / "work"
    spec = _spec()
    first = run_sweep(spec, store, work)
    assert (first.done, first.skipped, first.failed) == (2, 0, 0)
    frame = load_rows(store)
    assert list(frame["ratio"]) == [0.0, 0.5]
    pruned = frame[frame["ratio"] == 0.5].iloc[0]
    anchor = frame[frame["ratio"] == 0.0].iloc[0]
    assert pruned["gflops"] < anchor["gflops"]
    assert abs(pruned["ratio_realized_voxels"] - 0.5) < 0.01 and abs(pruned["ratio_realized_tokens"] - 0.5) < 0.01
    assert anchor["ratio_realized_voxels"] == 0.0
    for column in ("metric.mAP", "metric.NDS", "latency_ms_median", "gflops.sparse_encoder", "torch", "git_sha", "config_hash"):
        assert column in frame.columns

    # Interrupted sweep: the second row never got written.
    row_path(store, pruned["run_id"]).unlink()
    events: list[SweepEvent] = []
    second = run_sweep(spec, store, work, on_event=events.append)
    assert (second.done, second.skipped) == (1, 1)
    assert [e.kind for e in events] == ["skip", "start", "done"]
    again = load_rows(store)
    assert sorted(again["run_id"]) == sorted(frame["run_id"])  # nothing lost, nothing duplicated


def test_a_failed_run_is_a_row_and_the_sweep_goes_on(tmp_path):
    summary = run_sweep(_spec(methods=("broken", "untrained"), ratios=(0.5,)), tmp_path / "s", tmp_path / "w")
    assert (summary.done, summary.failed) == (1, 1)
    frame = load_rows(tmp_path / "s")
    failed = frame[frame["status"] == "failed"].iloc[0]
    assert failed["method"] == "broken" and "out of cheese" in failed["error"]


def test_a_run_another_process_holds_is_left_to_it_and_made_once_it_is_free(tmp_path):
    store, work = tmp_path / "store", tmp_path / "work"
    spec = _spec()
    free, taken = (k.run_id for k in spec.runs())
    events: list[SweepEvent] = []
    with HeldElsewhere(work / "runs" / taken) as other:
        summary = run_sweep(spec, store, work, on_event=events.append)
    assert (summary.done, summary.held, summary.failed, summary.skipped) == (1, 1, 0, 0)
    assert [(e.kind, e.run_id) for e in events] == [("start", free), ("done", free), ("start", taken), ("held", taken)]
    assert events[-1].row == {"run_id": taken, "status": HELD, "error": f"held by another process ({other.holder})"}
    assert not row_path(store, taken).exists() and [r["run_id"] for r in summary.rows] == [free]
    again = run_sweep(spec, store, work)
    assert (again.done, again.skipped, again.held) == (1, 1, 0)


def test_a_run_another_process_finished_meanwhile_is_not_made_again(tmp_path):
    store, work = tmp_path / "store", tmp_path / "work"
    spec = _spec(ratios=(0.5,))
    key = spec.runs()[0]
    run_sweep(spec, store, work)
    before = row_path(store, key.run_id).read_bytes()
    assert run_locked(spec, key, store, work, lambda: pytest.fail("made a finished run again")) is None
    assert row_path(store, key.run_id).read_bytes() == before


def test_a_run_whose_anchor_or_input_run_is_in_training_elsewhere_waits_for_a_later_pass(tmp_path):
    from mjpbench.train.checkpoints import anchor_path

    store, work = tmp_path / "store", tmp_path / "work"
    spec = _spec(ratios=(0.5,))
    key = spec.runs()[0]
    anchor = anchor_path(work / "anchors", spec.preset_obj(), key.task, key.seed).parent
    with HeldElsewhere(anchor) as other:
        row = run_locked(spec, key, store, work, lambda: pytest.fail("made a run whose anchor is in training"))
    assert row == {"run_id": key.run_id, "status": HELD,
                   "error": f"waits for {anchor.name}, held by another process ({other.holder})"}
    needed = work / "runs" / "the-design-run-at-r"
    with HeldElsewhere(needed) as other:
        row = run_locked(spec, key, store, work, lambda: require_free(needed) or pytest.fail("went on"))
    assert row["status"] == HELD and row["error"] == f"waits for {needed.name}, held by another process ({other.holder})"
    assert not row_path(store, key.run_id).exists()
    assert run_locked(spec, key, store, work, lambda: require_free(needed) or {"run_id": key.run_id, "status": "ok"})


def test_parallel_workers_leave_a_held_run_to_its_holder(tmp_path):
    spec = parse_spec({"name": "j", "preset": "tiny", "methods": ["mjp"], "ratios": [0.0, 0.5],
                       "budget": TINY_BUDGET, "measure": {"samples": 1, "repeats": 1}}, "j.toml")
    free, taken = (k.run_id for k in spec.runs())
    events: list[SweepEvent] = []
    with HeldElsewhere(tmp_path / "work" / "runs" / taken):
        summary = run_sweep(spec, tmp_path / "store", tmp_path / "work", jobs=2, on_event=events.append)
    assert (summary.done, summary.held, summary.failed) == (1, 1, 0)
    assert [e.kind for e in events if e.run_id == taken] == ["start", "held"]
    assert [r["run_id"] for r in load_rows(tmp_path / "store").to_dict("records")] == [free]


def test_the_run_command_says_which_runs_it_left_to_another_process_and_exits_0(tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text('name = "g"\npreset = "tiny"\nmethods = ["untrained"]\nratios = [0.5]\n'
                    '[budget]\niters = [1, 1, 1, 1]\ntrain_samples = 1\nval_samples = 1\n[measure]\nsamples = 1\nrepeats = 1\n')
    taken = load_spec(spec).runs()[0].run_id
    with HeldElsewhere(tmp_path / "w" / "runs" / taken) as other:
        result = runner.invoke(app, ["run", str(spec), "--store", str(tmp_path / "s"), "--work", str(tmp_path / "w")])
    assert result.exit_code == 0, result.output
    assert "sweep g: 0 run, 0 already done, 0 failed, 1 held by another process" in result.stdout
    assert f"point 1/1 left to another process: {taken} (held by another process ({other.holder}))" in _log_texts(result.stderr)
    assert not (tmp_path / "s" / "rows").exists() or not list((tmp_path / "s" / "rows").iterdir())


def test_shards_partition_the_grid(tmp_path):
    spec = _spec(ratios=(0.0, 0.3, 0.5))
    ids = [k.run_id for k in spec.runs()]
    assert parse_shard("1/2") == (1, 2)
    assert ids[0::2] + ids[1::2] != ids or len(ids) < 2
    assert sorted(ids[0::2] + ids[1::2]) == sorted(ids)


@pytest.mark.parametrize("text", ["2/2", "a/b", "1", "-1/2"])
def test_bad_shard(text):
    from mjpbench.errors import InputError

    with pytest.raises(InputError, match="--shard"):
        parse_shard(text)


def test_run_command_from_toml_and_results_list(tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text('name = "g"\npreset = "tiny"\nmethods = ["untrained"]\nratios = [0.5]\n'
                    '[budget]\niters = [1, 1, 1, 1]\ntrain_samples = 1\nval_samples = 1\n[measure]\nsamples = 1\nrepeats = 1\n')
    store = tmp_path / "store"
    result = runner.invoke(app, ["run", str(spec), "--store", str(store), "--work", str(tmp_path / "w")])
    assert result.exit_code == 0, result.output
    assert "sweep g: 1 run, 0 already done, 0 failed" in result.stdout
    rows = list((store / "rows").glob("*.json"))
    assert len(rows) == 1 and json.loads(rows[0].read_text())["status"] == "ok"
    listed = runner.invoke(app, ["results", "list", "--store", str(store)])
    assert listed.exit_code == 0 and "ok" in listed.stdout


def test_failed_runs_make_the_command_exit_non_zero(tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text('name = "g"\npreset = "tiny"\nmethods = ["broken"]\nratios = [0.5]\n')
    result = runner.invoke(app, ["run", str(spec), "--store", str(tmp_path / "s"), "--work", str(tmp_path / "w")])
    assert result.exit_code == 1
    assert "out of cheese" in result.output


@pytest.mark.parametrize(
    "args, message",
    [
        (["sweep", "ratio", "--from", "0.6", "--to", "0.1"], "--from (0.6) is above --to (0.1)"),
        (["sweep", "ratio", "--to", "1.0"], "--to: must be in [0, 1)"),
        (["sweep", "ratio", "--method", "nope"], "methods: unknown method 'nope'"),
        (["sweep", "ratio", "--task", "both2"], "--task: must be det, seg or both"),
        (["sweep", "views", "--views", "1,9"], "views: each view count must be an integer in 1..6"),
        (["compare-methods", "--methods", "mjp,zzz"], "unknown method 'zzz'"),
    ],
)
def test_bad_sweep_options_exit_2_with_one_line(tmp_path, args, message):
    result = runner.invoke(app, [*args, "--store", str(tmp_path / "s"), "--work", str(tmp_path / "w")])
    assert result.exit_code == 2
    assert message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "s").exists()


def test_malformed_spec_exits_2_and_writes_nothing(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text("name = [\n")
    result = runner.invoke(app, ["run", str(spec), "--store", str(tmp_path / "s")])
    assert result.exit_code == 2 and "bad.toml: malformed TOML" in result.output
    assert not (tmp_path / "s").exists()


def test_unwritable_store_exits_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    spec = tmp_path / "g.toml"
    spec.write_text('name = "g"\npreset = "tiny"\nmethods = ["untrained"]\nratios = [0.5]\n')
    result = runner.invoke(app, ["run", str(spec), "--store", str(blocker / "store")])
    assert result.exit_code == 2 and "not writable" in result.output


def test_sweep_rows_make_a_report(tmp_path):
    from mjpbench.report.outputs import report_outputs

    store = tmp_path / "store"
    run_sweep(_spec(), store, tmp_path / "work")
    first = report_outputs(load_rows(store), str(store))
    again = report_outputs(load_rows(store), str(store))
    assert "tables.md" in first.files and "tables.tex" in first.files
    assert first.files == again.files  # a pure function of the rows
    assert "2 successful runs, 0 failed" in first.files["tables.md"].decode()


def test_parallel_jobs_train_the_shared_anchor_once(tmp_path):
    """--jobs 2 with the real MJP method on a toy budget: the anchor wave runs first, then the rest."""
    spec = parse_spec({"name": "j", "preset": "tiny", "methods": ["mjp"], "ratios": [0.0, 0.5],
                       "budget": TINY_BUDGET, "measure": {"samples": 1, "repeats": 1}}, "j.toml")
    events: list[SweepEvent] = []
    training: list[StageEvent] = []
    summary = run_sweep(spec, tmp_path / "store", tmp_path / "work", jobs=2, on_event=events.append,
                        on_train_event=training.append)
    assert (summary.done, summary.failed) == (2, 0), [r.get("error") for r in summary.rows]
    # The workers' progress reaches this process: each run starts before its row, and its
    # training events come back tagged with its run id.
    ids = [k.run_id for k in spec.runs()]
    for run_id in ids:
        kinds = [e.kind for e in events if e.run_id == run_id]
        assert kinds == ["start", "done"], (run_id, kinds)
    anchor_run, pruned_run = ids  # ratios 0.0 (the anchor alone) and 0.5

    def stages(run_id, kind):
        return sorted(e.stage for e in training if e.run == run_id and e.kind == kind)

    assert stages(anchor_run, "done") == [1] and stages(pruned_run, "done") == [2, 3, 4]
    assert stages(pruned_run, "skip") == [1]  # trained once, by the first wave
    assert stages(anchor_run, "step") and stages(pruned_run, "step")
    anchors = list((tmp_path / "work" / "anchors").glob("*/stage1.pt"))
    assert len(anchors) == 1
    # Training time in the rows: the anchor's (trained by one worker, read by the other from its
    # checkpoint), and the pruned run's stages 2-4; the anchor's own run spends nothing after it.
    rows = load_rows(tmp_path / "store").set_index("run_id")
    anchor_seconds = torch.load(anchors[0], weights_only=False)["seconds"]
    assert rows.loc[anchor_run, "info.anchor_seconds"] == rows.loc[pruned_run, "info.anchor_seconds"] == anchor_seconds
    assert rows.loc[anchor_run, "info.finetune_seconds"] == 0.0
    stages = torch.load(tmp_path / "work" / "runs" / pruned_run / "stage4.pt", weights_only=False)["stage_seconds"]
    assert rows.loc[pruned_run, "info.finetune_seconds"] == pytest.approx(sum(stages.values())) and sum(stages.values()) > 0
    from mjpbench.report.outputs import report_outputs

    table = report_outputs(load_rows(tmp_path / "store"), "store").files["tables.md"].decode()
    assert "GFLOPs (MACs)" in table and "Anchor" in table


def _chatty_spec(tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text('name = "g"\npreset = "tiny"\nmethods = ["chatty"]\nratios = [0.0, 0.5]\n'
                    '[budget]\niters = [1, 1, 1, 1]\ntrain_samples = 1\nval_samples = 1\n[measure]\nsamples = 1\nrepeats = 1\n')
    return spec


def _log_texts(stderr: str) -> list[str]:
    """The text of each timestamped progress line ("14:02:13 [0:00:00] text")."""
    return [m.group(1) for m in re.finditer(r"^\d\d:\d\d:\d\d \[\d+:\d\d:\d\d\] (.*)$", stderr, re.M)]


def test_a_sweep_through_a_pipe_prints_points_stages_and_rows(tmp_path):
    """CliRunner's streams are not terminals: a sweep logs plain lines, and its table keeps its headers."""
    spec = _chatty_spec(tmp_path)
    args = ["run", str(spec), "--store", str(tmp_path / "store"), "--work", str(tmp_path / "w")]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    first, second = (k.run_id for k in load_spec(spec).runs())
    texts = _log_texts(result.stderr)
    assert texts[0] == "sweep g started: 2 points, jobs 1"
    assert texts[1] == f"point 1/2 started: {first}"
    assert texts[2] == "point 1/2 stage 4 started: 2 iterations"
    assert re.fullmatch(r"point 1/2 stage 4 1/2 task=1\.5 lr=1\.00e-03 2\.00 it/s, stage time \S+, ETA 0:00:00", texts[3])
    assert re.fullmatch(r"point 1/2 stage 4 2/2 task=1\.5 .*", texts[4])
    assert texts[5].startswith("point 1/2 stage 4 done in ")
    assert re.fullmatch(rf"point 1/2 row written \(ok\) in \d+:\d\d:\d\d: {first}; 1 left, ETA \d+:\d\d:\d\d", texts[6])
    assert texts[7] == f"point 2/2 started: {second}"
    assert re.fullmatch(rf"point 2/2 row written \(ok\) in \S+: {second}; 0 left", texts[-2])
    assert re.fullmatch(r"sweep g finished in \S+: 2 run, 0 already done, 0 failed", texts[-1])
    # The summary table is printed wide: every header whole, on one line.
    header = next(line for line in result.stdout.splitlines() if "method" in line)
    for word in ("task", "method", "ratio", "views", "knob", "status", "GFLOPs (MACs)", "latency ms", "mAP / mIoU",
                 "drop vox/tok"):
        assert word in header, header
    assert "…" not in result.stdout

    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert _log_texts(again.stderr)[1:3] == [f"point 1/2 already done: {first}", f"point 2/2 already done: {second}"]


def test_a_failed_point_logs_its_error(tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text('name = "g"\npreset = "tiny"\nmethods = ["broken"]\nratios = [0.5]\n')
    result = runner.invoke(app, ["run", str(spec), "--store", str(tmp_path / "s"), "--work", str(tmp_path / "w")])
    assert result.exit_code == 1
    assert any(re.fullmatch(r"point 1/1 row written \(failed\) in \S+: .*broken.* \(RuntimeError: out of cheese\); 0 left", t)
               for t in _log_texts(result.stderr)), result.stderr


def test_scene_cache_is_warmed_across_workers_with_the_samples_training_reads(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from mjpbench.data.dataset import SceneDataset
    from mjpbench.sweep.runner import warm_scene_cache

    spec = parse_spec({"name": "w", "preset": "tiny", "methods": ["untrained"], "ratios": [0.0],
                       "budget": {"iters": [1, 1, 1, 1], "train_samples": 3, "val_samples": 2},
                       "measure": {"samples": 1, "repeats": 1}}, "w.toml")
    cache = tmp_path / "cache"
    with ThreadPoolExecutor(2) as pool:
        rendered = warm_scene_cache(spec, [0, 1], cache, pool, workers=2)
    assert rendered == 2 * (3 + 2)
    assert len(list(cache.rglob("*.npz"))) == 10
    preset = spec.preset_obj()
    warmed = SceneDataset.synthetic(preset, 1, "val", 2, cache_dir=cache)[1]
    fresh = SceneDataset.synthetic(preset, 1, "val", 2)[1]
    assert (warmed.points == fresh.points).all()


def test_rows_record_budgets_and_scenes_and_the_store_holds_their_bootstrap(tmp_path):
    from mjpbench.metrics.bootstrap import REPLICATES
    from mjpbench.store import bootstrap_path, load_bootstraps
    from mjpbench.sweep.runner import budget_columns

    budget = dict(TINY_BUDGET, val_samples=2)
    spec = parse_spec({"name": "t", "preset": "tiny", "methods": ["untrained"], "ratios": [0.0],
                       "budget": budget, "measure": {"samples": 1, "repeats": 1}}, "t.toml")
    run_sweep(spec, tmp_path / "store", tmp_path / "work")
    row = load_rows(tmp_path / "store").iloc[0]
    assert (row["budget.anchor_iters"], row["budget.total_iters"], row["budget.backbone_iters"]) == (1, 1, 1)
    assert isinstance(row["eval_scenes"], str) and len(row["eval_scenes"]) == 12
    assert bootstrap_path(tmp_path / "store", row["run_id"]).is_file()
    boot = load_bootstraps(tmp_path / "store")[row["run_id"]]
    assert len(boot.scenes) == 2 and len(boot.replicates["mAP"]) == REPLICATES
    assert boot.metrics["mAP"] == row["metric.mAP"]
    # MJP's stages 2-4 (150 each): the predictor trains in 2-3, the backbones in 3-4.
    mjp_info = {"finetune_iters": 450, "backbone_iters": 300, "predictor_iters": 300}
    assert budget_columns(600, mjp_info) == {"budget.anchor_iters": 600, "budget.finetune_iters": 450,
                                             "budget.total_iters": 1050, "budget.backbone_iters": 900,
                                             "budget.predictor_iters": 300}
    slimming = budget_columns(600, {"finetune_iters": 300, "sparsity_iters": 150})
    assert (slimming["budget.total_iters"], slimming["budget.backbone_iters"]) == (1050, 1050)


def test_a_trained_anchor_sends_its_runs_straight_to_the_parallel_wave(tmp_path):
    from mjpbench.presets import TINY
    from mjpbench.store import RunKey
    from mjpbench.sweep.runner import anchor_waves
    from mjpbench.train import checkpoints

    keys = [RunKey("det", "tiny", m, 0.5, 1, seed) for seed in (0, 1) for m in ("mjp", "random", "anchor_ft")]
    first, second = anchor_waves(keys, TINY, tmp_path)
    assert first == [keys[0], keys[3]] and second == keys[1:3] + keys[4:]  # one run per untrained anchor first
    trained = checkpoints.anchor_path(tmp_path, TINY, "det", 0)
    trained.parent.mkdir(parents=True)
    trained.write_bytes(b"weights")
    first, second = anchor_waves(keys, TINY, tmp_path)
    assert first == [keys[3]] and second == keys[:3] + keys[4:]
