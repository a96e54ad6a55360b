"""MJP design variants (issue 14): the LiDAR BEV predictor's input, occupied-cells-only top-k, the
Gaussian foreground target, their MACs, end-to-end training on the shared anchor, and the
errors for bad options. Tiny preset throughout."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from _model_fixtures import TINY, synthetic_sample, training_samples
from mjpbench.cli import app
from mjpbench.errors import InputError
from mjpbench.measure.flops import count_macs
from mjpbench.measure.run import _forward_fn, _tensors_of
from mjpbench.methods import METHODS
from mjpbench.methods.registry import MJP_VARIANTS, MJPPruner, mjp_variant
from mjpbench.model.batch import collate
from mjpbench.model.design import CELL_SCOPES, PREDICTOR_INPUTS, SUPERVISIONS, MJPDesign
from mjpbench.model.lidar_predictor import LidarBEVPredictor, cell_occupancy, lidar_density, occupied_topk
from mjpbench.model.mjp_model import MJPModel
from mjpbench.pruning_view import load_checkpoint_model
from mjpbench.train.foreground import box_heatmap, map_foreground
from mjpbench.train.losses import consistency_loss, distillation_loss, heatmap_loss, weighted_consistency_loss
from mjpbench.train.trainer import TrainSpec, build_model, stage_iterations, train_mjp

PRESET = replace(TINY, train=replace(TINY.train, stage_iters=(1, 1, 1, 1), batch_size=2, train_samples=2, val_samples=1))
VARIANT_NAMES = tuple(v.name for v in MJP_VARIANTS)
runner = CliRunner()


# ---------------------------------------------------------------------------- LiDAR density map
def test_density_map_counts_hand_placed_points_per_cell():
    # tiny: (-51.2, -51.2, -8)..(51.2, 51.2, 8) in 32 x 32 x 4 cells of 3.2 x 3.2 x 4 m.
    points = torch.tensor([
        [0.1, 0.1, 0.5, 1.0, 0.0],  # column 16, row 16, slab 2
        [3.1, 3.1, 3.9, 1.0, 0.0],  # same cell
        [-51.2, -51.2, -8.0, 1.0, 0.0],  # the first cell (lower edges are inside)
        [51.1, -0.1, 7.9, 1.0, 0.0],  # column 31, row 15, slab 3
        [51.2, 0.0, 0.0, 1.0, 0.0],  # x at the upper edge: outside
        [0.0, 0.0, 8.5, 1.0, 0.0],  # above the range: outside
    ])
    density = lidar_density([points, points[:1]], TINY.model.point_range, TINY.model.predictor_grid)
    assert density.shape == (2, 4, 32, 32)
    expected = torch.zeros(2, 4, 32, 32)
    expected[0, 2, 16, 16] = 2
    expected[0, 0, 0, 0] = 1
    expected[0, 3, 15, 31] = 1
    expected[1, 2, 16, 16] = 1
    assert torch.equal(density, expected)


def test_lidar_predictor_reads_log_density_and_gives_one_logit_per_cell():
    predictor = LidarBEVPredictor(TINY.model.predictor_grid, TINY.model.point_range, 8).eval()
    points = synthetic_sample(0).points
    out = predictor([torch.as_tensor(points)])
    assert out.shape == (1, 4, 32, 32) and torch.isfinite(out).all()
    # The predictor's first conv sees the slabs' log(1 + count) and three coordinate channels.
    assert predictor.convs[0].in_channels == 4 + 3


# ---------------------------------------------------------------------------- occupied-only top-k
def test_occupied_topk_never_keeps_an_empty_cell_and_keeps_exactly_the_count():
    gen = torch.Generator().manual_seed(0)
    scores = torch.randn(2, 4, 8, 8, generator=gen)
    occupied = torch.rand(2, 4, 8, 8, generator=gen) < 0.3
    # Empty cells get the highest scores: a plain top-k would keep them first.
    scores = torch.where(occupied, scores, scores + 100.0)
    for ratio in (0.0, 0.3, 0.5, 0.9):
        keep = occupied_topk(scores, occupied, ratio)
        assert not (keep & ~occupied).any()
        for b in range(2):
            n = int(occupied[b].sum())
            assert int(keep[b].sum()) == math.floor((1 - ratio) * n + 0.5)
            # and they are the best-scoring occupied cells
            kept, dropped = scores[b][keep[b]], scores[b][occupied[b] & ~keep[b]]
            if len(kept) and len(dropped):
                assert kept.min() >= dropped.max()


def test_occupied_design_ranks_tokens_by_occupied_cells_and_keeps_exact_ratios():
    torch.manual_seed(0)
    model = MJPModel(TINY, "det", design=MJPDesign(cells="occupied")).eval()
    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    with torch.no_grad():
        out = model(batch, 0.5, mode="hard")
    assert out.drop.voxels == pytest.approx(0.5, abs=1e-3) and out.drop.tokens == pytest.approx(0.5, abs=1e-3)
    voxels = model.voxelize(batch)
    occupied = cell_occupancy(model.index_multiplier.voxel_cells(voxels.coords), 1, TINY.model.predictor_grid)
    geometry = model.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
    cells = model.index_multiplier.frustum_cells(geometry.points)  # (1, 6, T, D)
    sees = ((cells >= 0) & occupied.reshape(-1)[cells.clamp(min=0)]).any(dim=-1)  # token crosses an occupied cell
    kept = out.keep.tokens
    assert int(sees.sum()) >= int(kept.sum())  # enough such tokens for the claim below
    assert not (kept & ~sees).any()


# ---------------------------------------------------------------------------- foreground target
def test_heatmap_target_equals_hand_computed_gaussian_for_one_box():
    # 0.5 m cells over +-8 m; box 2 m wide, 4 m long: CenterPoint's radius 2.4 cells -> 2, here
    # enlarged x2 -> int(4.8) = 4, sigma = (2 * 4 + 1) / 6 = 1.5.
    box = torch.tensor([[0.3, 0.3, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]])
    heat = box_heatmap([box], (-8.0, -8.0, -1.0, 8.0, 8.0, 1.0), (32, 32), radius_scale=2.0)[0]
    g = lambda dx, dy: math.exp(-(dx * dx + dy * dy) / (2 * 1.5**2))  # noqa: E731
    assert heat[16, 16].item() == 1.0  # the centre cell (floor(8.3 / 0.5) = 16)
    assert heat[16, 17].item() == pytest.approx(g(1, 0), rel=1e-6)
    assert heat[18, 19].item() == pytest.approx(g(3, 2), rel=1e-6)  # row = y offset 2, column = x offset 3
    assert heat[16, 20].item() == pytest.approx(g(4, 0), rel=1e-6)
    assert heat[16, 21].item() == 0.0 and heat[11, 16].item() == 0.0  # beyond radius 4
    assert int((heat > 0).sum()) == 81
    # CenterPoint's own radius (no enlargement): 2
    plain = box_heatmap([box], (-8.0, -8.0, -1.0, 8.0, 8.0, 1.0), (32, 32), radius_scale=1.0)[0]
    assert int((plain > 0).sum()) == 25 and plain[16, 19].item() == 0.0


def test_map_foreground_samples_the_raster_at_cell_centres():
    raster = torch.zeros(1, 6, 4, 4)  # seg grid +-4 m at 2 m
    raster[0, 1, 1, 3] = 1.0  # y in [-2, 0), x in [2, 4)
    raster[0, 0, 0, 0] = 1.0  # y, x in [-4, -2): no cell centre of the coarse grid falls there
    fg = map_foreground(raster, 4.0, 2.0, (-8.0, -8.0, -1.0, 8.0, 8.0, 1.0), (4, 4))  # 4 m cells over +-8
    expected = torch.zeros(1, 4, 4)
    expected[0, 1, 2] = 1.0  # the cell centred at (2, -2)
    assert torch.equal(fg, expected)


def test_supervision_losses_on_hand_built_values():
    a, b = torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, 2)
    assert weighted_consistency_loss(a, b, torch.full((1, 2, 2), 3.0)).item() == pytest.approx(consistency_loss(a, b).item())
    weight = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]])
    b[0, :, 0, 0] = 3.0  # only the weighted location counts: error 9
    assert weighted_consistency_loss(a, b, weight).item() == pytest.approx(9.0)
    scores = torch.zeros(1, 2, 1, 2)  # sigmoid 0.5 everywhere
    assert heatmap_loss(scores, torch.tensor([[[1.0, 0.0]]])).item() == pytest.approx(0.25)


def test_distillation_loss_is_the_binary_kl_of_the_class_outputs():
    teacher = torch.tensor([[0.0, 2.0]])  # p = 0.5, sigmoid(2)
    student = torch.tensor([[0.0, -1.0]])
    p, q = torch.sigmoid(teacher), torch.sigmoid(student)
    kl = p * torch.log(p / q) + (1 - p) * torch.log((1 - p) / (1 - q))
    assert distillation_loss(student, teacher).item() == pytest.approx(kl.mean().item(), rel=1e-6)
    assert distillation_loss(teacher, teacher).item() == pytest.approx(0.0, abs=1e-7)
    # Det: every task group's heatmap counts, the regression maps do not.
    det_student = [{"heatmap": student, "reg": torch.ones(1, 2)}, {"heatmap": teacher, "reg": torch.zeros(1, 2)}]
    det_teacher = [{"heatmap": teacher, "reg": torch.zeros(1, 2)}, {"heatmap": teacher, "reg": torch.ones(1, 2)}]
    assert distillation_loss(det_student, det_teacher).item() == pytest.approx(kl.mean().item() / 2, rel=1e-6)
    # The teacher is a detached reference: only the student gets a gradient.
    s, t = student.clone().requires_grad_(), teacher.clone().requires_grad_()
    distillation_loss(s, t).backward()
    assert t.grad is None and s.grad is not None and s.grad.abs().sum() > 0


def test_options_added_later_keep_earlier_runs_keys():
    heat = mjp_variant("mjp_heatmap").design
    assert "distill_weight" not in heat.to_dict()  # as the dict was before the option existed
    assert MJPDesign.from_dict(heat.to_dict()) == heat
    tuned = MJPDesign(supervision="distill", distill_weight=0.5)
    assert tuned.to_dict()["distill_weight"] == 0.5 and MJPDesign.from_dict(tuned.to_dict()) == tuned
    assert TrainSpec(TINY, design=tuned).key != TrainSpec(TINY, design=MJPDesign(supervision="distill")).key


# ---------------------------------------------------------------------------- MACs
def test_lidar_predictor_macs_are_its_convs():
    torch.manual_seed(0)
    model = MJPModel(TINY, "det", design=MJPDesign(predictor_input="lidar", lidar_channels=16)).eval()
    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    with torch.no_grad():
        report = count_macs(model, _forward_fn(0.5, "hard", "topk"), _tensors_of(batch))
    cells = 32 * 32
    convs = cells * (9 * 7 * 16 + 9 * 16 * 16 + 16 * 4)
    batch_norms = 2 * 16 * cells  # elements through the two BatchNorms, 2 MACs each (fvcore's estimate)
    assert report.unsupported_ops == {}
    # The density map is a bincount and log1p: no MACs, so the predictor's count is its convs'.
    assert report.by_module["predictor"] == convs + 2 * batch_norms
    camera = count_macs(MJPModel(TINY, "det").eval(), _forward_fn(0.5, "hard", "topk"), _tensors_of(batch))
    fused = count_macs(MJPModel(TINY, "det", design=MJPDesign(predictor_input="camera+lidar")).eval(),
                       _forward_fn(0.5, "hard", "topk"), _tensors_of(batch))
    assert fused.by_module["predictor"] > camera.by_module["predictor"] > report.by_module["predictor"] > 0


# ---------------------------------------------------------------------------- training, registry
@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return training_samples(tmp_path_factory.mktemp("cache"), PRESET)


@pytest.fixture(scope="module")
def anchors(tmp_path_factory, data):
    root = tmp_path_factory.mktemp("anchors")
    result = train_mjp(TrainSpec(PRESET, "det", 0.5), root / "mjp", root, *data, stop_after=1)
    return root, result.anchor


@pytest.mark.parametrize("name", VARIANT_NAMES)
def test_each_variant_trains_every_stage_on_the_shared_anchor(tmp_path, data, anchors, name):
    root, anchor = anchors
    design = mjp_variant(name).design
    spec = TrainSpec(PRESET, "det", 0.5, design=design)
    result = train_mjp(spec, tmp_path / name, root, *data)
    expected = [2, 4] if design.schedule == "ada3d" else [2, 3, 4]  # Ada3D's schedule has no stage 3
    assert result.anchor == anchor and result.stages_skipped == [1] and result.stages_run == expected
    drop = result.final_eval["drop"]
    assert drop["voxels"] == pytest.approx(0.5, abs=0.01) and drop["tokens"] == pytest.approx(0.5, abs=0.01)
    assert result.model.design == design
    # The run's checkpoint names its design, and rebuilds the same model.
    blob = torch.load(tmp_path / name / "stage4.pt", weights_only=False)
    assert blob["spec"]["design"] == design.to_dict() and blob["spec_key"] == spec.key
    assert load_checkpoint_model(tmp_path / name).design == design


@pytest.mark.parametrize("name, stages", [("mjp_heatmap", [1, 2, 3, 4]), ("mjp_ada3d_long", [1, 2, 4])])
def test_heatmap_variants_train_for_segmentation_on_the_map_foreground(tmp_path, data, name, stages):
    spec = TrainSpec(PRESET, "seg", 0.3, design=mjp_variant(name).design)
    result = train_mjp(spec, tmp_path / "run", tmp_path / "anchors", *data)
    assert result.stages_run == stages and "mIoU" in result.final_eval["metrics"]
    assert result.final_eval["drop"]["voxels"] == pytest.approx(0.3, abs=0.05)


def test_design_enters_the_run_key_but_not_the_anchor():
    paper = TrainSpec(TINY)
    assert "design" not in paper.to_dict()  # the paper's runs keep their keys and checkpoints
    keys = {paper.key}
    for variant in MJP_VARIANTS:
        spec = TrainSpec(TINY, design=variant.design)
        assert spec.to_dict()["design"] == variant.design.to_dict()
        keys.add(spec.key)
        # Same initial weights outside the predictor as the paper's model: whichever run creates
        # the shared anchor, it starts from the same point.
        a, b = build_model(paper).state_dict(), build_model(spec).state_dict()
        rest = [k for k in a if not k.startswith("predictor.")]
        assert rest == [k for k in b if not k.startswith("predictor.")]
        assert all(torch.equal(a[k], b[k]) for k in rest)
    assert len(keys) == len(MJP_VARIANTS) + 1


def test_variants_are_registered_mjp_methods_and_mjp_stays_the_paper():
    assert METHODS["mjp"].design.is_paper and METHODS["mjp_std"].design.is_paper
    for name in ("mjp_lidar", "mjp_fusedin", "mjp_heatmap"):
        assert name in METHODS and isinstance(METHODS[name], MJPPruner)
    assert METHODS["mjp_lidar"].design.predictor_input == "lidar"
    assert METHODS["mjp_fusedin"].design.predictor_input == "camera+lidar"
    heat = METHODS["mjp_heatmap"].design
    assert (heat.predictor_input, heat.supervision, heat.cells) == ("lidar", "heatmap", "occupied")
    assert METHODS["mjp_distill"].design.supervision == "distill"
    assert all(v.name.startswith("mjp_") for v in MJP_VARIANTS)


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, valid",
    [
        ({"predictor_input": "radar"}, PREDICTOR_INPUTS),
        ({"supervision": "focal"}, SUPERVISIONS),
        ({"cells": "dense"}, CELL_SCOPES),
    ],
)
def test_bad_option_names_raise_input_error_naming_the_valid_ones(kwargs, valid):
    field = next(iter(kwargs))
    with pytest.raises(InputError) as err:
        MJPDesign(**kwargs)
    message = str(err.value)
    assert message.startswith(f"{field}: must be one of") and all(v in message for v in valid) and "\n" not in message


@pytest.mark.parametrize("source", ["boxes", "heatmap", "map"])
def test_a_predictor_that_would_read_ground_truth_at_inference_is_refused(source):
    with pytest.raises(InputError, match="would need ground truth at inference"):
        MJPDesign(predictor_input=source)


def test_other_bad_values_and_unknown_stored_options():
    with pytest.raises(InputError, match="radius_scale"):
        MJPDesign(radius_scale=0)
    with pytest.raises(InputError, match="lidar_channels"):
        MJPDesign(lidar_channels=0)
    with pytest.raises(InputError, match="distill_weight"):
        MJPDesign(supervision="distill", distill_weight=-1.0)
    with pytest.raises(InputError, match="unknown option 'colour'"):
        MJPDesign.from_dict({"colour": "red"})
    with pytest.raises(InputError, match="design"):
        TrainSpec(TINY, design="lidar")
    with pytest.raises(InputError, match="unknown MJP method 'random'"):
        mjp_variant("random")


def test_cli_rejects_an_unknown_variant_with_exit_2(tmp_path):
    result = runner.invoke(app, ["train", "--preset", "tiny", "--method", "mjp_radar", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2, result.output
    assert "unknown MJP method 'mjp_radar'" in result.output and "mjp_heatmap" in result.output
    assert "Traceback" not in result.output
    measured = runner.invoke(app, ["measure", "--preset", "tiny", "--method", "mjp_radar", "--repeats", "0"])
    assert measured.exit_code == 2 and "unknown MJP method" in measured.output


def test_the_design_sweep_spec_loads():
    from mjpbench.sweep.spec import load_spec

    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    runs = load_spec(sweeps / "mjp_design.toml").runs()
    assert {k.method for k in runs} >= {"mjp", "anchor_ft", "random_cells", *VARIANT_NAMES}
    assert {k.seed for k in runs} == {0, 1, 2} and {k.ratio for k in runs} == {0.5} and {k.task for k in runs} == {"det"}
    seg = load_spec(sweeps / "seg_core.toml").runs()
    assert {(k.method, k.ratio) for k in seg} >= {(m, r) for m in ("mjp_ada3d_floor", "mjp_ada3d_sample") for r in (0.3, 0.5)}
    assert {k.task for k in seg} == {"seg"}


@pytest.mark.parametrize("name", ["mjp_camheat", "mjp_heatmap"])
def test_heatmap_stage_2_skips_the_backbones_with_the_full_forwards_loss_and_gradients(data, anchors, name):
    from mjpbench.train.losses import sparsity_loss
    from mjpbench.train.trainer import _heatmap_term, _set_trainable, _stage_losses, load_anchor

    spec = TrainSpec(PRESET, "det", 0.5, design=mjp_variant(name).design)
    model = build_model(spec)
    load_anchor(model, anchors[1])
    _set_trainable(model, 2)
    batch = collate([data[0][0], data[0][1]], PRESET)

    def predictor_grads():
        grads = [p.grad.clone() for p in model.predictor.parameters()]
        model.zero_grad(set_to_none=True)
        return grads

    torch.manual_seed(3)
    fast = _stage_losses(model, model, 2, batch, spec)
    fast["total"].backward()
    fast_grads = predictor_grads()
    torch.manual_seed(3)  # the same Gumbel noise on the cell logits
    full = model(batch, ratio=0.5, mode="soft")
    reference = _heatmap_term(model, spec, full.cell_scores, batch) + spec.weights.beta * sparsity_loss(full.keep, 0.5)
    reference.backward()
    assert set(fast) == {"total", "heat", "sparse"}
    assert torch.allclose(fast["total"], reference, rtol=1e-6, atol=0)
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-8) for a, b in zip(fast_grads, predictor_grads()))
    # Only the predictor ran: the backbones saw no gradient and no forward was needed.
    assert all(p.grad is None for n, p in model.named_parameters() if not n.startswith("predictor."))


def test_stage_3_with_predictor_grad_target_trains_the_predictor_on_its_heatmap_alone(data, anchors):
    from mjpbench.train.losses import sparsity_loss
    from mjpbench.train.trainer import _heatmap_term, _set_trainable, _stage_losses, load_anchor

    design = mjp_variant("mjp_heatmap").design
    assert design.predictor_grad == "target"
    spec = TrainSpec(PRESET, "det", 0.5, design=design)
    model = build_model(spec)
    load_anchor(model, anchors[1])
    _set_trainable(model, 3)
    batch = collate([data[0][0], data[0][1]], PRESET)

    torch.manual_seed(5)
    terms = _stage_losses(model, model, 3, batch, spec)
    terms["total"].backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    model.zero_grad(set_to_none=True)
    assert {"task", "cons", "heat", "sparse", "penalty"} <= set(terms)
    # The backbones learn from the task under the predictor's masks ...
    assert any(n.startswith("sparse_encoder.") and g.abs().sum() > 0 for n, g in grads.items())
    # ... and the predictor's gradient is exactly that of its own terms (same noise: same seed).
    torch.manual_seed(5)
    with torch.no_grad():
        model(batch, mode="off")  # the stage's unpruned reference forward comes first
    chosen = model(batch, ratio=0.5, mode="soft", selection_only=True)
    (_heatmap_term(model, spec, chosen.cell_scores, batch) + spec.weights.beta * sparsity_loss(chosen.keep, 0.5)).backward()
    for name, p in model.predictor.named_parameters():
        assert torch.allclose(grads[f"predictor.{name}"], p.grad, rtol=1e-5, atol=1e-8), name


def test_predictor_grad_target_needs_a_target_of_the_predictors_own():
    with pytest.raises(InputError, match="predictor_grad: 'target' needs supervision 'heatmap'"):
        MJPDesign(predictor_grad="target")
    with pytest.raises(InputError, match="predictor_grad: must be one of all, target"):
        MJPDesign(predictor_grad="some")
    assert "predictor_grad" not in MJPDesign(supervision="heatmap").to_dict()  # "all": earlier runs keep their keys


def test_ada3d_schedule_trains_the_predictor_alone_then_the_backbones_for_the_controls_budget(tmp_path, data, anchors):
    from mjpbench.methods.finetune import finetune_budget
    from mjpbench.methods.registry import RunContext

    root, _ = anchors
    preset = replace(PRESET, train=replace(PRESET.train, stage_iters=(1, 2, 3, 4)))
    design = mjp_variant("mjp_ada3d").design
    assert (design.predictor_input, design.supervision, design.cells, design.schedule) == ("lidar", "heatmap", "occupied", "ada3d")
    spec = TrainSpec(preset, "det", 0.5, design=design)
    assert [stage_iterations(spec, k) for k in (1, 2, 3, 4)] == [1, 2, 0, 9] and finetune_budget(preset) == 9
    paper = TrainSpec(preset, "det", 0.5, design=mjp_variant("mjp_heatmap").design)
    assert [stage_iterations(paper, k) for k in (1, 2, 3, 4)] == [1, 2, 3, 4]
    events = []
    ctx = RunContext(preset=preset, task="det", ratio=0.5, views=1, seed=0, selection="topk", run_dir=tmp_path / "run",
                     anchors=root, train_data=data[0], val_data=data[1], on_event=events.append)
    pruned = METHODS["mjp_ada3d"].build(ctx)
    # stage 2 (the predictor), then stage 4 for the control's 9 iterations; no stage 3 and no file for it
    assert [(e.stage, e.total) for e in events if e.kind == "start"] == [(2, 2), (4, 9)]
    assert not (tmp_path / "run" / "stage3.pt").exists()
    # the task loss alone in stage 4 (no penalty: no unpruned forward)
    blob = torch.load(tmp_path / "run" / "stage4.pt", weights_only=False)
    assert set(blob["history"][-1]) == {"step", "lr", "total", "task"}
    # stage 4 trains the backbones only: the predictor (weights and BN statistics) is stage 2's
    after_2 = torch.load(tmp_path / "run" / "stage2.pt", weights_only=False)["model"]
    moved = [k for k in after_2 if not torch.equal(after_2[k], blob["model"][k])]
    assert moved and not any(k.startswith("predictor.") for k in moved)
    info = pruned.info
    assert (info["backbone_iters"], info["predictor_iters"], info["finetune_iters"]) == (9, 2, 11)
    assert info["design.schedule"] == "ada3d" and pruned.mode == "hard"


def test_the_ada3d_schedule_is_a_later_option_and_has_no_stage_3_gradient_choice():
    assert "schedule" not in MJPDesign().to_dict() and MJPDesign.from_dict({}).schedule == "paper"
    assert MJPDesign(schedule="ada3d").to_dict()["schedule"] == "ada3d"
    with pytest.raises(InputError, match="schedule: must be one of paper, ada3d"):
        MJPDesign(schedule="fast")
    with pytest.raises(InputError, match="predictor_grad: schedule 'ada3d' has no stage 3"):
        MJPDesign(supervision="heatmap", predictor_grad="target", schedule="ada3d")


def test_predictor_scale_multiplies_stage_2_alone_and_is_a_later_option():
    preset = replace(PRESET, train=replace(PRESET.train, stage_iters=(1, 2, 3, 4)))
    base = mjp_variant("mjp_ada3d").design
    longer = replace(base, predictor_scale=4)
    assert [stage_iterations(TrainSpec(preset, "det", 0.5, design=longer), k) for k in (1, 2, 3, 4)] == [1, 8, 0, 9]
    paper_longer = MJPDesign(supervision="heatmap", predictor_scale=3)
    assert [stage_iterations(TrainSpec(preset, "det", 0.5, design=paper_longer), k) for k in (1, 2, 3, 4)] == [1, 6, 3, 4]
    # 1 (the preset's budget) is not stored, so every earlier run keeps its key
    assert "predictor_scale" not in base.to_dict() and longer.to_dict()["predictor_scale"] == 4
    assert TrainSpec(preset, "det", 0.5, design=base).key != TrainSpec(preset, "det", 0.5, design=longer).key
    assert MJPDesign.from_dict(longer.to_dict()) == longer
    for bad in (0, -1, 2.5, True, "4"):
        with pytest.raises(InputError, match="predictor_scale: must be a whole number >= 1"):
            MJPDesign(predictor_scale=bad)
