"""Baselines end to end on the tiny preset with a one-iteration budget per stage: each trains (or
reuses) the shared anchor, finetunes for MJP's stage 2–4 budget, and comes back as a row through
the sweep runner with its knob, realized drop and method figures. Training quality is not what is
under test here; the wiring is."""

from __future__ import annotations

import pytest
import torch
from _model_fixtures import TINY, synthetic_sample

from mjpbench.errors import InputError
from mjpbench.methods import METHODS
from mjpbench.methods import finetune as ft
from mjpbench.methods.registry import RunContext
from mjpbench.store import load_rows
from mjpbench.sweep.runner import run_sweep
from mjpbench.sweep.spec import parse_spec

BUDGET = {"iters": [1, 1, 1, 1], "train_samples": 2, "val_samples": 1}


def test_finetune_budget_is_mjps_stages_two_to_four():
    assert ft.finetune_budget(TINY) == sum(TINY.train.stage_iters[1:])


def test_baselines_run_through_the_sweep_and_write_rows(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    calls: list[tuple[int, str, float]] = []
    real = ft.finetune

    def counting(model, ctx, iters, mode="off", ratio=0.0, **kw):
        calls.append((iters, mode, ratio))
        return real(model, ctx, iters, mode=mode, ratio=ratio, **kw)

    monkeypatch.setattr(ft, "finetune", counting)
    spec = parse_spec({"name": "b", "preset": "tiny", "methods": ["random", "structural", "magnitude"],
                       "ratios": [0.5], "budget": BUDGET, "measure": {"samples": 1, "repeats": 1}}, "b.toml")
    summary = run_sweep(spec, tmp_path / "store", tmp_path / "work")
    assert summary.failed == 0, [r.get("error") for r in summary.rows]
    rows = load_rows(tmp_path / "store").set_index("method")
    # One anchor for all three (content-addressed), and the stage 2-4 budget (3 iterations) each.
    assert len(list((tmp_path / "work" / "anchors").glob("*/stage1.pt"))) == 1
    assert calls == [(3, "hard", 0.5), (2, "off", 0.0), (1, "off", 0.0), (3, "off", 0.0)]
    assert rows.loc["random", "ratio_realized_voxels"] == pytest.approx(0.5, abs=1e-3)
    assert rows.loc["random", "ratio_realized_tokens"] == pytest.approx(0.5)
    assert rows.loc["structural", "ratio_realized_voxels"] == 0.0
    assert rows.loc["structural", "knob"] == 0.5 and rows.loc["structural", "info.sparsity_iters"] == 2
    anchor_gflops = rows.loc["magnitude", "gflops"]
    assert rows.loc["structural", "gflops"] < anchor_gflops
    assert 0 < rows.loc["magnitude", "gflops_nonzero_theoretical"] < anchor_gflops
    # Each records its training after the anchor (structural: the sparsity phase and the finetune).
    assert all(rows.loc[m, "info.finetune_seconds"] > 0 for m in ("random", "structural", "magnitude"))


def _tiny_context(tmp_path, stage_iters: tuple[int, int, int, int]) -> tuple[RunContext, list]:
    """A det context at r = 0.5 on the tiny preset with these stage budgets, and its two samples."""
    from dataclasses import replace

    preset = replace(TINY, train=replace(TINY.train, stage_iters=stage_iters))
    data = [synthetic_sample(0), synthetic_sample(1)]
    ctx = RunContext(preset=preset, task="det", ratio=0.5, views=1, seed=0, selection="topk", run_dir=tmp_path / "run",
                     anchors=tmp_path / "anchors", train_data=data, val_data=data[:1])
    return ctx, data


def test_learned_and_oracle_build_from_the_anchor(tmp_path):
    torch.set_num_threads(1)
    ctx, data = _tiny_context(tmp_path, (1, 1, 0, 0))
    preset = ctx.preset
    learned = METHODS["learned"].build(ctx)
    assert learned.mode == "off" and learned.knob == 0.5 and learned.info["finetune_iters"] == 1
    oracle = METHODS["oracle"].build(ctx)
    assert oracle.mode == "hard" and oracle.ratio == 0.5
    from mjpbench.model.batch import collate

    out = oracle.model(collate(data[:1], preset, with_targets=False), 0.5, mode="hard")
    assert out.drop.tokens == pytest.approx(0.5)
    zero = METHODS["oracle"].build(RunContext(**{**ctx.__dict__, "ratio": 0.0}))
    assert zero.mode == "off" and zero.info["finetune_iters"] == 0


def test_controls_and_variants_build_from_the_anchor(tmp_path):
    """anchor_ft: the anchor finetuned, nothing pruned; random_cells and mjp_std build and prune r."""
    torch.set_num_threads(1)
    from dataclasses import replace

    from mjpbench.model.batch import collate

    ctx, data = _tiny_context(tmp_path, (1, 1, 1, 1))
    preset = ctx.preset
    control = METHODS["anchor_ft"].build(ctx)
    assert control.mode == "off" and control.ratio == 0.0 and control.info["finetune_iters"] == 3
    anchor = ft.trained_anchor(ctx)
    changed = [k for k, v in anchor.state_dict().items()
               if v.dtype.is_floating_point and not torch.equal(v, control.model.state_dict()[k])]
    assert changed and not any(k.startswith("predictor.") for k in changed)  # finetuned, predictor untouched
    batch = collate(data[:1], preset, with_targets=False)
    for name in ("random_cells", "mjp_std"):
        built = METHODS[name].build(replace(ctx, run_dir=tmp_path / name))
        with torch.no_grad():
            out = built.model(batch, built.ratio, mode=built.mode)
        assert built.mode == "hard" and out.drop.tokens == pytest.approx(0.5), name
        if name == "mjp_std":  # an MJP run records the design it trained, for the report's design table
            assert {k: v for k, v in built.info.items() if k.startswith("design.")} == {
                "design.predictor_input": "camera", "design.supervision": "cons", "design.cells": "all",
                "design.token_cells": "ray", "design.predictor_grad": "all", "design.schedule": "paper",
                "design.coverage_floor": 0.0, "design.sampling_temperature": 0.0}


class _Killed(Exception):
    """Stands for the process being killed inside a finetuning loop."""


def test_a_finetune_killed_midway_resumes_to_the_weights_of_an_uninterrupted_one(tmp_path):
    # Six steps, a checkpoint after every one (interval 0), the kill on the step-4 log event: the
    # rerun resumes from step 4 and ends where the uninterrupted loop does, tensor for tensor.
    from dataclasses import replace

    torch.set_num_threads(1)
    ctx, _ = _tiny_context(tmp_path, (1, 0, 0, 0))
    full_ctx = replace(ctx, run_dir=tmp_path / "full", run_id="r")
    full = ft.finetune(ft.trained_anchor(full_ctx), full_ctx, 6, log_every=2, checkpoint_every_s=0.0)
    full_model = ft.trained_anchor(full_ctx)
    events = []
    again = ft.finetune(full_model, replace(full_ctx, on_event=events.append), 6, log_every=2, checkpoint_every_s=0.0)
    assert events == [] and again.history == full.history  # a finished loop: its weights taken, not trained

    def kill(event):
        if event.kind == "step" and event.step == 4:
            raise _Killed

    run_ctx = replace(ctx, run_dir=tmp_path / "run", run_id="r", on_event=kill)
    with pytest.raises(_Killed):
        ft.finetune(ft.trained_anchor(run_ctx), run_ctx, 6, log_every=2, checkpoint_every_s=0.0)
    checkpoint = ft.finetune_checkpoint(run_ctx, 4, 0)
    assert torch.load(checkpoint, weights_only=False)["step"] == 3  # saved after step 3; step 4's log raised

    starts = []
    run_ctx = replace(run_ctx, on_event=lambda e: starts.append(e.step) if e.kind == "start" else None)
    resumed_model = ft.trained_anchor(run_ctx)
    resumed = ft.finetune(resumed_model, run_ctx, 6, log_every=2, checkpoint_every_s=0.0)
    assert starts == [3]
    assert resumed.history == full.history
    a, b = resumed_model.state_dict(), full_model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    # Another loop's checkpoint in the folder is refused; outside a sweep nothing is written.
    with pytest.raises(InputError, match="checkpoint of another run or loop"):
        ft.finetune(ft.trained_anchor(run_ctx), run_ctx, 5, log_every=2, checkpoint_every_s=0.0)
    lone = replace(ctx, run_dir=tmp_path / "lone")
    ft.finetune(ft.trained_anchor(lone), lone, 1, checkpoint_every_s=0.0)
    assert not list((tmp_path / "lone").glob("finetune*"))
