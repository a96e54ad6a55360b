"""MJPModel: module names, r = 0 == off, realized ratios, soft == hard, losses, bad input."""

from __future__ import annotations

import pytest
import torch

from _model_fixtures import TINY, synthetic_sample
from mjpbench.errors import InputError
from mjpbench.model.batch import collate
from mjpbench.model.mjp_model import KeepMasks, MJPModel

NAMES = ("predictor", "index_multiplier", "camera_backbone", "view_transform", "voxel_encoder", "sparse_encoder", "fuser", "bev_encoder", "head")


@pytest.fixture(scope="module")
def batch():
    return collate([synthetic_sample(0), synthetic_sample(1)], TINY)


@pytest.fixture(scope="module")
def det_model():
    torch.manual_seed(0)
    return MJPModel(TINY, "det").eval()


@pytest.fixture(scope="module")
def runs(det_model, batch):
    """Forward passes shared by several tests (each costs a second or more on a busy CPU)."""
    cache = {}

    def get(name, ratio=0.0, **kwargs):
        if name not in cache:
            with torch.no_grad():
                cache[name] = det_model(batch, ratio, **kwargs)
        return cache[name]

    return get


def test_top_level_modules_are_the_nine_named_ones(det_model):
    assert tuple(name for name, _ in det_model.named_children()) == NAMES


def test_ratio_zero_is_identical_to_pruning_off(runs):
    off = runs("off", mode="off")
    zero = runs("zero", 0.0)
    assert off.keep is None and zero.keep is not None and zero.cell_scores is not None
    assert zero.drop.voxels == 0 and zero.drop.tokens == 0
    assert len(zero.tensors()) == len(off.tensors()) + 1  # + the predictor's cell scores
    for a, b in zip(off.tensors(), zero.tensors()):
        assert torch.equal(a, b)


@pytest.mark.parametrize("ratio", [0.3, 0.5])
def test_topk_realized_fractions_within_one_percent(det_model, batch, runs, ratio):
    out = runs(f"r{ratio}", ratio)
    assert abs(out.drop.voxels - ratio) < 0.01 and abs(out.drop.tokens - ratio) < 0.01
    # per sample, too: selection happens per sample and modality
    keep_v = out.keep.voxels
    voxel_batch = det_model.voxelize(batch).coords[:, 0]
    for b in range(batch.batch_size):
        assert abs(1 - keep_v[voxel_batch == b].double().mean().item() - ratio) < 0.01
        assert abs(1 - out.keep.tokens[b].double().mean().item() - ratio) < 0.01
    assert 0 < out.drop.points < 1


def test_soft_path_equals_hard_path_for_the_same_binary_masks(det_model, batch, runs):
    hard = runs("r0.5", 0.5)
    with torch.no_grad():
        masks = KeepMasks(voxels=hard.keep.voxels.float(), tokens=hard.keep.tokens.float())
        soft = det_model(batch, keep=masks, mode="soft")
        hard_given = det_model(batch, keep=hard.keep, mode="hard")
    for a, b in zip(hard.tensors(), hard_given.tensors()):
        assert torch.equal(a, b)
    for a, b in zip(hard.tensors(), soft.tensors()):
        torch.testing.assert_close(a, b, atol=2e-5, rtol=1e-4)
    assert soft.drop.voxels == hard.drop.voxels and soft.drop.points == hard.drop.points


def test_pruning_changes_the_output_and_threshold_keeps_nonnegative_logits(det_model, batch, runs):
    off, pruned = runs("off", mode="off"), runs("r0.5", 0.5)
    thr = runs("thr", 0.0, selection="threshold")
    with torch.no_grad():
        voxels = det_model.voxelize(batch)
        geometry = det_model.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
        v_scores, t_scores = det_model.index_multiplier(thr.cell_scores, voxels.coords, frustum_points=geometry.points)
    assert not torch.equal(off.bev, pruned.bev)
    assert torch.equal(thr.keep.voxels, v_scores >= 0) and torch.equal(thr.keep.tokens, t_scores >= 0)
    assert thr.drop.tokens == pytest.approx(1 - thr.keep.tokens.double().mean().item())
    assert thr.drop.voxels == pytest.approx(1 - thr.keep.voxels.double().mean().item())


def test_soft_training_loss_reaches_the_predictor(batch):
    torch.manual_seed(1)
    model = MJPModel(TINY, "det").train()
    out = model(batch, 0.5, mode="soft")
    losses = model.loss(out, batch)
    assert torch.isfinite(losses["loss"]) and losses["loss"] > 0
    losses["loss"].backward()
    assert model.predictor.cell_head[-1].weight.grad.abs().sum() > 0
    assert model.camera_backbone.patch_embed.proj.weight.grad.abs().sum() > 0
    assert model.sparse_encoder.conv_input[0].weight.grad.abs().sum() > 0


def test_training_noise_at_cells_keeps_whole_cells_together(batch):
    """Soft training masks perturb the cell logits (noise_at = "cell"), so voxels of one cell share
    a decision as at inference; per-unit noise ("unit") splits cells."""
    torch.manual_seed(2)
    model = MJPModel(TINY, "det").train()
    voxels = model.voxelize(batch)
    cells = model.index_multiplier.voxel_cells(voxels.coords)

    def split_cells(noise_at: str) -> int:
        model.noise_at = noise_at
        torch.manual_seed(3)
        with torch.no_grad():
            keep = model(batch, 0.5, mode="soft").keep.voxels > 0.5
        return sum(int(keep[cells == c].any() and not keep[cells == c].all()) for c in torch.unique(cells))

    assert split_cells("cell") <= 2  # at most the top-k boundary cell of each sample
    assert split_cells("unit") > 10


def test_standardized_soft_scores_keep_the_same_units_and_pass_gradient_to_more_cells(batch):
    torch.manual_seed(4)
    model = MJPModel(TINY, "det").eval()
    with torch.no_grad():  # eval mode: no noise, so soft masks are the hard top-k masks
        raw = model(batch, 0.5, mode="soft").keep
        model.standardize_soft_scores = True
        std = model(batch, 0.5, mode="soft").keep
    assert torch.equal(raw.voxels > 0.5, std.voxels > 0.5) and torch.equal(raw.tokens > 0.5, std.tokens > 0.5)
    # Logits scaled up as training makes them: the raw relaxation passes a gradient to a few
    # boundary cells only, the standardised one to a broad band of them.
    with torch.no_grad():
        model.predictor.cell_head[-1].weight.mul_(1e3)
        model.predictor.cell_head[-1].bias.mul_(1e3)
    reached = {}
    for flag in (False, True):
        model.standardize_soft_scores = flag
        out = model(batch, 0.5, mode="soft")
        out.cell_scores.retain_grad()
        out.keep.voxels.sum().backward()
        g = out.cell_scores.grad.abs()
        reached[flag] = int((g > 1e-3 * g.max()).sum())
    assert reached[True] > 5 * reached[False]


def test_seg_model_loss_and_prediction_shapes(batch):
    torch.manual_seed(2)
    model = MJPModel(TINY, "seg", views=2).eval()
    with torch.no_grad():
        out = model(batch, 0.3)
        probs = model.predict(out)
    side = round(2 * TINY.model.seg_range / TINY.model.seg_resolution)
    assert probs.shape == (2, 6, side, side) and 0 <= probs.min() and probs.max() <= 1
    assert batch.bev_map is not None
    assert torch.isfinite(model.loss(out, batch)["loss"])


def test_det_predict_gives_boxes_per_sample(det_model, runs):
    dets = det_model.predict(runs("r0.5", 0.5))
    assert len(dets) == 2
    for boxes, scores, labels in dets:
        assert boxes.shape[1] == 9 and len(boxes) == len(scores) == len(labels) <= 500
        assert (scores[:-1] >= scores[1:]).all()


@pytest.mark.parametrize(
    "kwargs, field",
    [({"task": "track"}, "task"), ({"views": 0}, "views"), ({"views": 7}, "views")],
)
def test_bad_construction_names_the_field(kwargs, field):
    with pytest.raises(InputError, match=f"^{field}:"):
        MJPModel(TINY, **kwargs)


@pytest.mark.parametrize("ratio", [1.0, -0.1, float("nan")])
def test_bad_ratio_is_an_input_error(det_model, batch, ratio):
    with pytest.raises(InputError, match="^ratio:"):
        det_model(batch, ratio)


def test_bad_mode_and_mask_shape(det_model, batch):
    with pytest.raises(InputError, match="^mode:"):
        det_model(batch, 0.5, mode="medium")
    with pytest.raises(InputError, match="^keep.voxels:"):
        det_model(batch, keep=KeepMasks(voxels=torch.ones(3, dtype=torch.bool)))


def test_paper_preset_builds_with_bevfusion_widths():
    from mjpbench.presets import PAPER

    model = MJPModel(PAPER, "det")
    assert tuple(name for name, _ in model.named_children()) == NAMES
    # camera BEV 80 + LiDAR BEV 128 x 4 height slabs (16 m at 0.2 m) -> 256 fused channels
    assert model.fuser.net[0].in_channels == 80 + model.sparse_encoder.out_channels
    assert model.fuser.net[0].out_channels == 256 and model.bev_encoder.out_channels == 512
    assert model.camera_backbone.token_grid == (32, 88)
