"""MJP's coverage floor (`MJPDesign.coverage_floor`): a fixed uniform draw of the kept units goes
first, the predictor's ranking fills the rest of the budget."""

from __future__ import annotations

import pytest
import torch
from _model_fixtures import TINY, synthetic_sample

from mjpbench.errors import InputError
from mjpbench.methods.input_refs import RandomKeep
from mjpbench.methods import METHODS
from mjpbench.model.batch import collate
from mjpbench.model.design import NAMED_DESIGNS, MJPDesign
from mjpbench.model.keep import select_keep
from mjpbench.model.mjp_model import COVERAGE_FLOOR_SEED, MJPModel
from mjpbench.model.unit_draw import uniform_unit_draws
from mjpbench.train.trainer import TrainSpec


def _model(floor: float) -> MJPModel:
    torch.manual_seed(0)
    design = MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied", coverage_floor=floor)
    return MJPModel(TINY, "seg", design=design).eval()


def _selected(model: MJPModel, batch, ratio: float):
    with torch.no_grad():
        return model.select_inputs(batch, ratio, mode="hard")


def test_uniform_draws_are_fixed_per_sample_whatever_its_batch():
    one = collate([synthetic_sample(0)], TINY, with_targets=False)
    two = collate([synthetic_sample(1), synthetic_sample(0)], TINY, with_targets=False)
    model = _model(0.0)
    alone = model.voxelize(one).coords[:, 0]
    v1, t1 = uniform_unit_draws(one.points, alone, 6, 4, seed=3)
    owner = model.voxelize(two).coords[:, 0]
    v2, t2 = uniform_unit_draws(two.points, owner, 6, 4, seed=3)
    assert torch.equal(v2[owner == 1], v1) and torch.equal(t2[1], t1[0])  # sample 0 draws the same in either batch
    assert not torch.equal(uniform_unit_draws(one.points, alone, 6, 4, seed=4)[1], t1)  # another seed, another draw
    assert ((0 <= v1) & (v1 < 1)).all() and t1.shape == (1, 6, 4)


def test_the_floor_units_are_kept_and_the_predictor_fills_the_rest_of_the_budget():
    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    ratio, floor = 0.5, 0.5
    model = _model(floor)
    chosen = _selected(model, batch, ratio)
    voxels, keep = chosen.voxels, chosen.keep
    n_vox = len(voxels)
    # the floor: a quarter of the voxels (half of the kept half), by the fixed uniform draw
    n_tok = model.camera_backbone.num_tokens
    draw, tok_draw = uniform_unit_draws(batch.points, voxels.coords[:, 0], 6, n_tok, COVERAGE_FLOOR_SEED)
    floor_vox = select_keep(draw, 1 - floor * (1 - ratio), "topk", voxels.coords[:, 0])
    floor_tok = select_keep(tok_draw, 1 - floor * (1 - ratio), "topk", None)
    assert int(floor_vox.sum()) == round(0.25 * n_vox)
    assert keep.voxels[floor_vox].all() and keep.tokens[floor_tok].all()
    assert int(keep.voxels.sum()) == round(0.5 * n_vox)  # the budget is unchanged
    # the other kept voxels are the predictor's best among the rest: the unfloored model's ranking
    plain = _model(0.0)
    cells = plain.index_multiplier.voxel_cells(voxels.coords)  # flat cell index per voxel
    with torch.no_grad():
        scores = plain.cell_scores(batch)
    voxel_scores = scores.reshape(-1)[cells]  # a voxel lies in an occupied cell: its cell's logit
    rest = keep.voxels & ~floor_vox
    assert voxel_scores[rest].min() >= voxel_scores[~keep.voxels].max()
    # with the floor, more cells keep some of their voxels than with whole cells alone
    whole = _selected(plain, batch, ratio).keep.voxels
    assert len(torch.unique(cells[keep.voxels])) > len(torch.unique(cells[whole]))


def test_floor_zero_is_the_design_without_it_and_the_draw_differs_from_random_thinning():
    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    plain, zero = _selected(_model(0.0), batch, 0.5), _selected(_model(0.0), batch, 0.5)
    assert torch.equal(plain.keep.voxels, zero.keep.voxels)
    # the whole budget as floor would be random thinning; the floored design is not its draw
    model = _model(0.5)
    random = RandomKeep(model, seed=0)(batch, model.voxelize(batch), 0.5)
    assert not torch.equal(random.voxels, _selected(model, batch, 0.5).keep.voxels)


def test_the_floor_is_a_later_option_and_bad_values_are_refused():
    assert "coverage_floor" not in MJPDesign().to_dict()
    floored = NAMED_DESIGNS["mjp_ada3d_floor"]
    assert floored.coverage_floor == 0.5 and floored.to_dict()["coverage_floor"] == 0.5
    assert MJPDesign.from_dict(floored.to_dict()) == floored
    assert METHODS["mjp_ada3d_floor"].design == floored
    base = NAMED_DESIGNS["mjp_ada3d_long"]
    assert TrainSpec(TINY, design=floored).key != TrainSpec(TINY, design=base).key
    for bad in (-0.1, 1.0, "half", True):
        with pytest.raises(InputError, match=r"^coverage_floor: must be a share of the kept units in \[0, 1\)"):
            MJPDesign(coverage_floor=bad)


# ---------------------------------------------------------------------------- Gumbel-top-k sampling
def _sampled(temperature: float) -> MJPModel:
    torch.manual_seed(0)
    design = MJPDesign(predictor_input="lidar", supervision="heatmap", cells="occupied",
                       sampling_temperature=temperature)
    return MJPModel(TINY, "seg", design=design).eval()


def test_gumbel_top_k_runs_from_the_cells_top_k_to_the_noise_alone():
    from mjpbench.model.mjp_model import SAMPLING_NOISE_SEED

    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    plain = _model(0.0)
    voxels = plain.voxelize(batch)
    cells = plain.index_multiplier.voxel_cells(voxels.coords)
    with torch.no_grad():
        logit = plain.cell_scores(batch).reshape(-1)[cells]  # each voxel's cell logit
    n_tok = plain.camera_backbone.num_tokens
    u, tok_u = uniform_unit_draws(batch.points, voxels.coords[:, 0], 6, n_tok, SAMPLING_NOISE_SEED)
    # T very large: the logits vanish beside the noise, so the kept units are the noise's top-k
    hot = _selected(_sampled(1e6), batch, 0.5).keep
    assert torch.equal(hot.voxels, select_keep(u, 0.5, "topk", voxels.coords[:, 0]))
    assert torch.equal(hot.tokens, select_keep(tok_u, 0.5, "topk", None))
    # T very small: the cells' top-k (the noise only orders the voxels of the boundary cell)
    cold = _selected(_sampled(1e-6), batch, 0.5).keep.voxels
    assert logit[cold].min() >= logit[~cold].max() - 1e-5  # cells within float error of each other may swap
    assert int(cold.sum()) == int(hot.voxels.sum()) == round(0.5 * len(voxels))
    # in between: a cell keeps a share of its voxels, more of them the higher its logit
    mid = _selected(_sampled(1.0), batch, 0.5).keep.voxels
    touched = {name: len(torch.unique(cells[mask])) for name, mask in (("cold", cold), ("mid", mid))}
    assert touched["mid"] > touched["cold"]
    assert logit[mid].mean() > logit[~mid].mean()
    assert not torch.equal(mid, hot.voxels) and not torch.equal(mid, cold)


def test_the_sampling_temperature_is_a_later_option_and_bad_values_are_refused():
    assert "sampling_temperature" not in MJPDesign().to_dict()
    tuned = MJPDesign(sampling_temperature=0.5)
    assert MJPDesign.from_dict(tuned.to_dict()) == tuned and tuned.to_dict()["sampling_temperature"] == 0.5
    for bad in (-1.0, float("nan"), float("inf"), "hot", True):
        with pytest.raises(InputError, match=r"^sampling_temperature: must be a number >= 0"):
            MJPDesign(sampling_temperature=bad)
