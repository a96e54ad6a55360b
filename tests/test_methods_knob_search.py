"""Knob search for the matched-GFLOPs comparison: bisection on hand-built curves, and `compare-methods --match-gflops` rows end to end
(finetuning stubbed out: the search and the wiring are under test, not training)."""

from __future__ import annotations

import json
import re

import pytest
import torch
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.errors import InputError
from mjpbench.methods import registry
from mjpbench.methods import finetune as ft
from mjpbench.methods.knob_search import bisect_knob
from mjpbench.sweep.matched import knob_is_flat
from mjpbench.methods.registry import PrunedModel
from mjpbench.model.mjp_model import MJPModel
from mjpbench.store import load_rows

runner = CliRunner()


def test_bisection_lands_within_tolerance_and_logs_every_evaluation():
    match = bisect_knob(lambda k: 10.0 * (1 - k), 5.0, 0.0, 0.9)
    assert match.matched and match.knob == pytest.approx(0.50625) and match.gflops == pytest.approx(4.9375)
    assert [k for k, _ in match.evaluations] == pytest.approx([0.0, 0.9, 0.45, 0.675, 0.5625, 0.50625])
    assert abs(match.relative_error) <= 0.05


def test_a_knob_that_does_not_move_gflops_is_flat_and_unmatched():
    # Unstructured magnitude pruning: dense MACs equal at both ends; the comparison then runs the
    # method at its default knob, marked unmatched, instead of at the end of the range.
    flat = bisect_knob(lambda k: 7.0, 5.0, 0.0, 0.99)
    assert not flat.matched and len(flat.evaluations) == 2 and knob_is_flat(flat)
    assert not knob_is_flat(bisect_knob(lambda k: 10.0 * (1 - k), 5.0, 0.0, 0.9))
    assert not knob_is_flat(bisect_knob(lambda k: 4.0, 5.0, 0.0, 0.9))  # one evaluation: below target at once


def test_bisection_edges_target_above_start_unreachable_and_errors():
    above = bisect_knob(lambda k: 4.0 * (1 - k), 5.0, 0.0, 0.9)
    assert (above.knob, above.matched) == (0.0, False) and len(above.evaluations) == 1
    near = bisect_knob(lambda k: 5.1 * (1 - k), 5.0, 0.0, 0.9)
    assert (near.knob, near.matched) == (0.0, True)
    unreachable = bisect_knob(lambda k: 10.0 - k, 5.0, 0.0, 0.9)
    assert unreachable.knob == 0.9 and not unreachable.matched
    # A step function with no value inside the band: the closest knob seen, unmatched.
    step = bisect_knob(lambda k: 10.0 if k < 0.3 else 2.0, 5.0, 0.0, 0.9, max_steps=6)
    assert not step.matched and step.gflops in (10.0, 2.0)
    with pytest.raises(InputError, match="target"):
        bisect_knob(lambda k: 1.0, 0.0, 0.0, 1.0)
    with pytest.raises(InputError, match="knob range"):
        bisect_knob(lambda k: 1.0, 1.0, 0.5, 0.5)


class UntrainedMJP:
    """MJP stand-in: a fresh tiny model in the hard path (its GFLOPs are the target)."""

    name = "mjp"
    summary = "test stand-in"
    kind = "input"

    def build(self, ctx):
        torch.manual_seed(ctx.seed)
        return PrunedModel(MJPModel(ctx.preset, ctx.task, ctx.views).eval(), ctx.ratio, "hard", ctx.selection)


@pytest.fixture
def stubbed_training(monkeypatch):
    """An untrained MJP, no finetuning and one-iteration quick budgets: the wiring under test."""
    torch.set_num_threads(1)
    monkeypatch.setitem(registry.METHODS, "mjp", UntrainedMJP())
    monkeypatch.setattr(ft, "finetune", lambda *a, **k: ft.FinetuneLog([], 0.0))
    monkeypatch.setattr("mjpbench.cli.sweep.QUICK_BUDGET", dict(iters=(1, 1, 1, 1), train_samples=2, val_samples=1))


def _compare_twice(tmp_path, methods: str):
    """`compare-methods --methods METHODS` on the tiny preset, then the same again: the first result,
    the store's rows by method and the rerun's result."""
    store = tmp_path / "store"
    args = ["compare-methods", "--methods", methods, "--task", "det", "--preset", "tiny", "--quick",
            "--store", str(store), "--work", str(tmp_path / "work")]
    result = runner.invoke(app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    rows = load_rows(store).set_index("method")
    return result, rows, runner.invoke(app, args, env={"COLUMNS": "200"})


def test_compare_methods_matches_gflops_and_reports_the_search(tmp_path, stubbed_training):
    result, rows, again = _compare_twice(tmp_path, "filter")
    assert set(rows.index) == {"mjp", "filter"}
    target = rows.loc["mjp", "gflops"]
    assert rows.loc["filter", "match.target_gflops"] == target
    assert bool(rows.loc["filter", "match.matched"])
    assert abs(rows.loc["filter", "gflops"] / target - 1) <= 0.05  # finetuning does not move MACs
    assert abs(rows.loc["filter", "match.achieved_relative_error"]) <= 0.05
    assert rows.loc["filter", "match.search_gflops"] == pytest.approx(rows.loc["filter", "gflops"], rel=1e-9)
    assert 0 < rows.loc["filter", "knob"] < 0.9
    assert rows.loc["filter", "run_id"].endswith("-matched")
    record = tmp_path / "work" / "runs" / rows.loc["filter", "run_id"] / "match.json"  # a resume trains at its knob
    assert json.loads(record.read_text())["found"]["knob"] == rows.loc["filter", "knob"]
    assert "knob" in result.output and "filter" in result.output
    assert again.exit_code == 0 and "0 run, 2 already done" in again.output  # rerun: everything is skipped


def test_compare_methods_reuses_the_plain_run_of_a_method_with_no_knob(tmp_path, stubbed_training):
    """The same-budget control has no knob to match: compare-methods makes (or skips) the same run
    any other sweep makes, never a second "-matched" copy that the report would count twice."""
    result, rows, again = _compare_twice(tmp_path, "anchor_ft")
    assert set(rows.index) == {"mjp", "anchor_ft"}
    assert rows.loc["anchor_ft", "run_id"] == rows.loc["mjp", "run_id"].replace("-mjp-", "-anchor_ft-")
    assert "match.target_gflops" not in rows.columns or rows["match.target_gflops"].isna().all()
    assert "anchor_ft" in result.output  # the summary lists the plain run's row
    assert again.exit_code == 0 and "0 run, 2 already done" in again.output


def test_compare_methods_leaves_a_matched_run_whose_target_is_in_training_elsewhere(tmp_path, stubbed_training):
    """MJP's run in training in another process: neither it nor the run matched to its GFLOPs is made
    (nor failed); both are left for a later pass, which makes them."""
    import re

    from _lock_fixtures import HeldElsewhere

    args = ["compare-methods", "--methods", "filter", "--task", "det", "--preset", "tiny", "--quick",
            "--store", str(tmp_path / "store"), "--work", str(tmp_path / "work")]
    listed = runner.invoke(app, [*args, "--left"], env={"COLUMNS": "200"})
    target = re.search(r"det-tiny-mjp-r\S+", listed.output).group(0)
    with HeldElsewhere(tmp_path / "work" / "runs" / target) as other:
        held = runner.invoke(app, args, env={"COLUMNS": "200"})
    assert held.exit_code == 0, held.output
    assert "0 run, 0 already done, 0 failed, 2 held by another process" in held.output
    assert f"waits for {target}, held by another process ({other.holder})" in held.output
    assert not (tmp_path / "store" / "rows").is_dir() or not any((tmp_path / "store" / "rows").iterdir())
    again = runner.invoke(app, args, env={"COLUMNS": "200"})
    assert again.exit_code == 0 and "2 run, 0 already done, 0 failed" in again.output, again.output


class UntrainedDesign(UntrainedMJP):
    """A design stand-in that drops half as much as MJP at the same r, so it spends more compute."""

    name = "mjp_ada3d_sample"

    def build(self, ctx):
        torch.manual_seed(ctx.seed)
        return PrunedModel(MJPModel(ctx.preset, ctx.task, ctx.views).eval(), ctx.ratio / 2, "hard", ctx.selection)


def test_compare_methods_match_to_another_method_targets_its_gflops_under_its_own_run_ids(
        tmp_path, stubbed_training, monkeypatch):
    """`--match-to mjp_ada3d_sample`: that method's plain row first, then the baseline at its GFLOPs
    (not MJP's), keyed "-matched-mjp_ada3d_sample" so it never collides with the run at MJP's."""
    monkeypatch.setitem(registry.METHODS, "mjp_ada3d_sample", UntrainedDesign())
    store = tmp_path / "store"
    common = ["--task", "det", "--preset", "tiny", "--quick", "--store", str(store), "--work", str(tmp_path / "work")]
    to_design = runner.invoke(app, ["compare-methods", "--methods", "filter", "--match-to", "mjp_ada3d_sample", *common],
                              env={"COLUMNS": "200"})
    assert to_design.exit_code == 0, to_design.output
    to_mjp = runner.invoke(app, ["compare-methods", "--methods", "filter", *common], env={"COLUMNS": "200"})
    assert to_mjp.exit_code == 0, to_mjp.output
    rows = load_rows(store).set_index("run_id")
    design = rows[rows["method"] == "mjp_ada3d_sample"]
    mjp = rows[rows["method"] == "mjp"]
    assert len(design) == 1 and len(mjp) == 1 and design["gflops"].iloc[0] > mjp["gflops"].iloc[0]
    filters = rows[rows["method"] == "filter"]
    by_target = {str(t): r for t, r in zip(filters["match.target_method"], filters.itertuples())}
    assert set(by_target) == {"mjp", "mjp_ada3d_sample"}
    assert by_target["mjp_ada3d_sample"].Index.endswith("-matched-mjp_ada3d_sample")
    assert by_target["mjp"].Index.endswith("-matched")
    for target, theirs in (("mjp_ada3d_sample", design), ("mjp", mjp)):
        row = rows.loc[by_target[target].Index]
        assert row["match.target_gflops"] == theirs["gflops"].iloc[0]
        assert abs(row["gflops"] / row["match.target_gflops"] - 1) <= 0.05
    again = runner.invoke(app, ["compare-methods", "--methods", "filter", "--match-to", "mjp_ada3d_sample", *common],
                          env={"COLUMNS": "200"})
    assert again.exit_code == 0 and "0 run, 2 already done" in again.output


class UntrainedMJPDesign(registry.MJPPruner):
    """An MJP design stand-in (an `MJPPruner`, so its drop ratio is its knob): at the comparison ratio
    r it drops `share` x r, so with share < 1 it spends more than MJP; at a knob it drops the knob."""

    def __init__(self, name: str, share: float) -> None:
        self.name, self.share = name, share

    def build(self, ctx):
        torch.manual_seed(ctx.seed)
        ratio = ctx.ratio * self.share if ctx.knob is None else float(ctx.knob)
        return PrunedModel(MJPModel(ctx.preset, ctx.task, ctx.views).eval(), ratio, "hard", ctx.selection,
                           knob=ctx.knob)


def test_compare_methods_matches_an_mjp_design_by_its_drop_ratio_unless_it_already_spends_mjps_compute(
        tmp_path, stubbed_training, monkeypatch):
    """A design that spends more than MJP at r gets its run at r (Table I's, the design tables') and a
    "-matched" run at the drop ratio its saved model needs for MJP's GFLOPs; one that already spends
    them gets no second run."""
    monkeypatch.setitem(registry.METHODS, "mjp_ada3d_sample", UntrainedMJPDesign("mjp_ada3d_sample", 0.5))
    monkeypatch.setitem(registry.METHODS, "mjp_std", UntrainedMJPDesign("mjp_std", 1.0))
    result, rows, again = _compare_twice(tmp_path, "mjp_ada3d_sample,mjp_std")
    ids = sorted(rows["run_id"])
    sample = rows.loc["mjp_ada3d_sample"]
    assert len(sample) == 2 and sum(i.endswith("-matched") for i in ids) == 1  # mjp_std: its plain run only
    plain, matched = (sample[~sample["run_id"].str.endswith("-matched")].iloc[0],
                      sample[sample["run_id"].str.endswith("-matched")].iloc[0])
    target = rows.loc["mjp", "gflops"]
    assert plain["gflops"] > target * 1.05  # it drops r / 2 at r
    assert matched["ratio"] == 0.5 and matched["knob"] > 0.25  # keyed by r, trained at the knob found
    assert matched["match.target_gflops"] == target and bool(matched["match.matched"])
    assert abs(matched["gflops"] / target - 1) <= 0.05
    assert again.exit_code == 0 and "0 run, 5 already done" in again.output, again.output
    assert "point 5/5 not needed: det-tiny-mjp_std-" in again.output  # its run at r spends MJP's GFLOPs


@pytest.mark.parametrize("target", ["zzz", "filter"])
def test_compare_methods_match_to_refuses_an_unknown_method_or_one_with_a_knob(target):
    result = runner.invoke(app, ["compare-methods", "--match-to", target, "--preset", "tiny"])
    assert result.exit_code == 2 and "--match-to" in result.output and "mjp_ada3d_sample" in result.output
    assert "Traceback" not in result.output


def test_compare_methods_match_refuses_jobs():
    result = runner.invoke(app, ["compare-methods", "--jobs", "2", "--preset", "tiny"])
    assert result.exit_code == 2 and "one process" in result.output


def test_compare_methods_knob_curves_one_row_per_knob(tmp_path, stubbed_training):
    store = tmp_path / "store"
    result = runner.invoke(app, ["compare-methods", "--methods", "mjp,structural", "--knobs", "0,0.5", "--task", "det",
                                 "--preset", "tiny", "--quick", "--store", str(store), "--work", str(tmp_path / "work")],
                           env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    rows = load_rows(store)
    curve = rows[rows["method"] == "structural"].sort_values("knob")
    assert list(curve["knob"]) == [0.0, 0.5]
    assert curve["run_id"].str.endswith(("-k0.000", "-k0.500")).all()
    assert curve["gflops"].iloc[1] < curve["gflops"].iloc[0]
    assert "match.target_gflops" not in rows.columns  # curves replace the matching
    bad = runner.invoke(app, ["compare-methods", "--knobs", "0.2,1.5", "--preset", "tiny"])
    assert bad.exit_code == 2 and "--knobs" in bad.output


def test_methods_command_lists_every_registered_method():
    result = runner.invoke(app, ["methods"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    for name in ("mjp", "mjp_std", "weight", "filter", "structural", "learned", "magnitude", "random", "random_cells",
                 "geometric", "lidar_density", "feature_magnitude", "oracle", "anchor_ft"):
        assert f" {name} " in result.output
    from mjpbench.methods import METHODS

    kinds = re.findall(r"│ (model|input|control) +│", result.output)
    registered = [m.kind for m in METHODS.values()]
    assert sorted(kinds) == sorted(registered) and registered.count("model") == 5 and registered.count("control") == 1


def test_a_knob_search_is_recorded_and_read_back_so_a_resumed_run_trains_at_the_same_knob(tmp_path):
    from mjpbench.errors import InputError
    from mjpbench.methods.knob_search import KnobMatch
    from mjpbench.sweep.matched import load_search, save_search

    path = tmp_path / "run" / "match.json"
    assert load_search(path) == (False, None)
    found = KnobMatch(0.6484375, 2.87, 2.871, True, [(0.0, 4.5), (0.95, 1.2), (0.6484375, 2.87)])
    save_search(path, found)
    assert load_search(path) == (True, found)
    save_search(path, None)  # a method without a knob to match: searched, nothing found
    assert load_search(path) == (True, None)
    path.write_text("{")
    with pytest.raises(InputError, match="match.json: not a knob search's record"):
        load_search(path)


def test_compare_methods_plan_runs_the_searches_trains_nothing_and_the_comparison_keeps_their_knobs(
        tmp_path, stubbed_training):
    store, work = tmp_path / "store", tmp_path / "work"
    common = ["--task", "det", "--preset", "tiny", "--quick", "--store", str(store), "--work", str(work)]
    early = runner.invoke(app, ["compare-methods", "--methods", "filter", "--plan", *common], env={"COLUMNS": "250"})
    assert early.exit_code == 0, early.output
    assert "matched runs left (1)" in early.output and "no finished mjp row" in early.output
    assert not store.exists() or load_rows(store).empty  # nothing trained
    assert runner.invoke(app, ["compare-methods", "--methods", "anchor_ft", *common]).exit_code == 0  # MJP's row
    planned = runner.invoke(app, ["compare-methods", "--methods", "filter", "--plan", *common], env={"COLUMNS": "250"})
    assert planned.exit_code == 0 and "matched runs left (1)" in planned.output and "yes" in planned.output
    assert set(load_rows(store)["method"]) == {"mjp", "anchor_ft"}
    record = next(work.glob("runs/*filter*-matched/match.json"))
    knob = json.loads(record.read_text())["found"]["knob"]
    assert f"{knob:.4f}" in planned.output
    assert runner.invoke(app, ["compare-methods", "--methods", "filter", *common]).exit_code == 0
    rows = load_rows(store).set_index("method")
    assert rows.loc["filter", "knob"] == knob
    after = runner.invoke(app, ["compare-methods", "--methods", "filter", "--plan", *common], env={"COLUMNS": "250"})
    assert after.exit_code == 0 and "matched runs left (0)" in after.output
    bad = runner.invoke(app, ["compare-methods", "--plan", "--no-match-gflops", *common])
    assert bad.exit_code == 2 and "--plan" in bad.output


def test_compare_methods_left_lists_what_the_comparison_would_make_in_its_order_and_nothing_once_done(
        tmp_path, stubbed_training, monkeypatch):
    """`--left` trains nothing and lists the runs `run_matched` would make: MJP's, each design's run
    at r and at MJP's GFLOPs (noted as undecided while its rows are missing), a baseline's matched
    run. Once the comparison ran, a design whose run at r spends MJP's GFLOPs has no run left."""
    monkeypatch.setitem(registry.METHODS, "mjp_ada3d_sample", UntrainedMJPDesign("mjp_ada3d_sample", 0.5))
    monkeypatch.setitem(registry.METHODS, "mjp_std", UntrainedMJPDesign("mjp_std", 1.0))
    store, work = tmp_path / "store", tmp_path / "work"
    args = ["compare-methods", "--methods", "mjp_std,filter", "--task", "det", "--preset", "tiny", "--quick",
            "--store", str(store), "--work", str(work)]
    before = runner.invoke(app, [*args, "--left"], env={"COLUMNS": "300"})
    assert before.exit_code == 0, before.output
    assert "4 of 4 runs left" in before.output
    listed = re.findall(r"│ (det-tiny-\S+) +│ ([^│]+?) +│ ([^│]*?) *│", before.output)
    assert [run.split("-")[2] for run, _, _ in listed] == ["mjp", "mjp_std", "mjp_std", "filter"]
    assert [run.endswith("-matched") for run, _, _ in listed] == [False, False, True, True]
    assert {holds for _, holds, _ in listed} == {"not started"}
    assert "made only if its run at r misses" in listed[2][2] and "its anchor first (not started)" in listed[2][2]
    assert not store.exists() and not work.exists()  # a listing writes nothing

    assert runner.invoke(app, args).exit_code == 0
    after = runner.invoke(app, [*args, "--left"], env={"COLUMNS": "300"})
    assert after.exit_code == 0 and "0 of 3 runs left" in after.output  # mjp_std's matched run: not needed
    both = runner.invoke(app, [*args, "--left", "--plan"])
    assert both.exit_code == 2 and "--plan/--left" in both.output and "Traceback" not in both.output
