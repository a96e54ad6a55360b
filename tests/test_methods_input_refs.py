"""Input-pruning references (random, random cells, geometric, LiDAR density, feature magnitude,
oracle) on the tiny preset: exact realized ratios
per sample and modality, hand-built geometry, the oracle's ground-truth-first guarantee, and the
`keep_policy` hook (r = 0 is the anchor bit for bit)."""

from __future__ import annotations

import math

import pytest
import torch
from _model_fixtures import TINY, synthetic_sample

from mjpbench.errors import InputError
from mjpbench.methods import input_refs as refs
from mjpbench.object_voxels import points_in_boxes, points_in_each_box
from mjpbench.model.batch import collate
from mjpbench.model.keep import keep_count
from mjpbench.model.mjp_model import MJPModel


@pytest.fixture(scope="module")
def setup():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = MJPModel(TINY, "det").eval()
    samples = [synthetic_sample(0), synthetic_sample(1)]
    batch = collate(samples, TINY, with_targets=False)
    return model, samples, batch, model.voxelize(batch)


def _policies(model, samples):
    return {
        "random": refs.RandomKeep(model, seed=0),
        "random_cells": refs.RandomCellsKeep(model, seed=0),
        "geometric": refs.GeometricKeep(model),
        "lidar_density": refs.DensityKeep(model),
        "feature_magnitude": refs.MagnitudeKeep(model),
        "oracle": refs.OracleKeep(model, refs.build_truth(samples, model.cfg.point_range)),
    }


@pytest.mark.parametrize("ratio", [0.0, 0.3, 0.5, 0.8])
def test_every_reference_realizes_exactly_r_per_sample_and_modality(setup, ratio):
    model, samples, batch, voxels = setup
    owner = voxels.coords[:, 0]
    for name, policy in _policies(model, samples).items():
        keep = policy(batch, voxels, ratio)
        for b in range(2):
            n = int((owner == b).sum())
            assert int(keep.voxels[owner == b].sum()) == keep_count(n, ratio), name
            n_tok = keep.tokens[b].numel()
            assert int(keep.tokens[b].sum()) == keep_count(n_tok, ratio), name


def test_policy_hook_drives_the_hard_forward_and_r0_is_the_anchor(setup):
    model, samples, batch, _ = setup
    with torch.no_grad():
        anchor = model(batch, mode="off").tensors()
        model.keep_policy = refs.GeometricKeep(model)
        try:
            zero = model(batch, 0.0, mode="hard")
            half = model(batch, 0.5, mode="hard")
        finally:
            model.keep_policy = None
    assert zero.cell_scores is None and half.cell_scores is None  # the predictor never ran
    for a, z in zip(anchor, zero.tensors()):
        assert torch.equal(a, z)
    assert abs(half.drop.voxels - 0.5) < 1e-3 and abs(half.drop.tokens - 0.5) < 1e-9


def test_random_is_reproducible_per_sample_and_changes_with_the_seed(setup):
    model, samples, batch, voxels = setup
    a = refs.RandomKeep(model, seed=0)(batch, voxels, 0.5)
    b = refs.RandomKeep(model, seed=0)(batch, voxels, 0.5)
    c = refs.RandomKeep(model, seed=1)(batch, voxels, 0.5)
    assert torch.equal(a.voxels, b.voxels) and torch.equal(a.tokens, b.tokens)
    assert not torch.equal(a.voxels, c.voxels)
    # The mask of a sample does not depend on its batch neighbours (eval and measurement agree).
    single = collate([samples[1]], TINY, with_targets=False)
    alone = refs.RandomKeep(model, seed=0)(single, model.voxelize(single), 0.5)
    assert torch.equal(alone.tokens[0], a.tokens[1])


def test_random_cells_drops_whole_predictor_cells_and_is_reproducible(setup):
    model, samples, batch, voxels = setup
    keep = refs.RandomCellsKeep(model, seed=0)(batch, voxels, 0.5)
    again = refs.RandomCellsKeep(model, seed=0)(batch, voxels, 0.5)
    assert torch.equal(keep.voxels, again.voxels) and torch.equal(keep.tokens, again.tokens)
    # Every voxel of a cell shares the cell's score, so a cell is kept or dropped as a whole
    # (except the one boundary cell that top-k may split).
    cells = model.index_multiplier.voxel_cells(voxels.coords)
    mixed = 0
    for cell in torch.unique(cells):
        decisions = keep.voxels[cells == cell]
        mixed += int(decisions.any() and not decisions.all())
    assert mixed <= 2  # at most one split cell per sample
    assert not torch.equal(keep.voxels, refs.RandomKeep(model, seed=0)(batch, voxels, 0.5).voxels)


def test_geometric_scores_near_low_first_and_lower_rows_first():
    centres = torch.tensor([[1.0, 0.0, -1.0], [10.0, 0.0, -1.0], [1.0, 0.0, 5.0], [0.0, 2.0, 0.0]], dtype=torch.float64)
    scores = refs.geometric_voxel_scores(centres, max_range=10.0)
    assert scores.tolist() == pytest.approx([-0.1, -1.0, -2.1, -0.2])
    rows = refs._row_scores(1, 1, (3, 3), torch.device("cpu")).reshape(3, 3)
    assert rows[2, 1] == 1.0 and rows[0, 1] == 0.0  # bottom centre best, top (sky) row worst
    assert rows[2, 0] < rows[2, 1] and rows[1, 0] > rows[0, 2]


def test_points_in_rotated_boxes_with_margin():
    # A 2 m wide (w), 4 m long (l), 2 m high box at the origin, heading 90 degrees: long along y.
    box = torch.tensor([[0.0, 0.0, 0.0, 2.0, 4.0, 2.0, math.pi / 2, 0.0, 0.0]], dtype=torch.float64)
    pts = torch.tensor([[0.0, 1.9, 0.0], [1.9, 0.0, 0.0], [0.9, 0.0, 0.0], [1.4, 0.0, 0.0], [0.0, 0.0, 1.2]], dtype=torch.float64)
    assert points_in_boxes(pts, box, 0.0).tolist() == [True, False, True, False, False]
    assert points_in_boxes(pts, box, 0.5).tolist() == [True, False, True, True, True]
    # Box by box: a second box 2.5 m along x (x from 1.5 to 3.5) holds the second point only.
    two = torch.cat([box, box + torch.tensor([[2.5, 0, 0, 0, 0, 0, 0, 0, 0]], dtype=torch.float64)])
    assert points_in_each_box(pts, two, 0.0).tolist() == [[True, False], [False, True], [True, False], [False, False], [False, False]]
    assert points_in_each_box(pts, two[:0], 0.0).shape == (5, 0)
    corners = refs.box_corners(box, 0.0)[0]
    assert corners[:, 0].abs().max().item() == pytest.approx(1.0) and corners[:, 1].abs().max().item() == pytest.approx(2.0)


def test_oracle_keeps_every_voxel_in_gt_boxes_when_r_allows(setup):
    model, samples, batch, voxels = setup
    truth = refs.build_truth(samples, model.cfg.point_range)
    oracle = refs.OracleKeep(model, truth, margin=1.0)
    centres = refs.voxel_centres(model, voxels)
    owner = voxels.coords[:, 0]
    vital = torch.zeros(len(voxels), dtype=torch.bool)
    for b, s in enumerate(samples):
        mine = owner == b
        vital[mine] = points_in_boxes(centres[mine], truth[refs.cloud_key(s.points)].boxes.double(), 1.0)
    per_sample = [int(vital[owner == b].sum()) for b in range(2)]
    sizes = [int((owner == b).sum()) for b in range(2)]
    assert all(v > 0 for v in per_sample)
    # Largest ratio that still keeps every vital voxel of both samples.
    allowed = min(1.0 - v / n for v, n in zip(per_sample, sizes)) - 0.01
    keep = oracle(batch, voxels, allowed)
    assert bool(keep.voxels[vital].all())
    # When r does not allow it, only vital voxels are kept.
    tight = oracle(batch, voxels, 0.99)
    assert bool(vital[tight.voxels].all())


def test_oracle_marks_tokens_where_boxes_project_and_refuses_unknown_samples(setup):
    model, samples, batch, voxels = setup
    oracle = refs.OracleKeep(model, refs.build_truth(samples[:1], model.cfg.point_range))
    single = collate(samples[:1], TINY, with_targets=False)
    keep = oracle(single, model.voxelize(single), 0.9)
    # Kept tokens at a high ratio are GT tokens: the projection marks some in the front camera.
    assert int(keep.tokens.sum()) > 0
    with pytest.raises(InputError, match="oracle: no ground truth"):
        oracle(batch, voxels, 0.5)


def _rotated(sample, degrees: float = 90.0):
    """`sample` as a training batch sees it after augmentation: rotated about z (cloud, boxes, map)."""
    from mjpbench.data.augment import transform_sample

    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    a = torch.eye(4, dtype=torch.float64).numpy()
    a[:2, :2] = [[c, -s], [s, c]]
    return transform_sample(sample, a)


def test_oracle_reads_an_augmented_training_batchs_own_targets(setup):
    """A finetuning batch's clouds are augmented, so no table holds them: the oracle takes the boxes
    the batch carries, which moved with the cloud, and keeps every voxel inside them."""
    model, samples, _, _ = setup
    oracle = refs.OracleKeep(model, refs.build_truth(samples, model.cfg.point_range), margin=1.0)
    moved = _rotated(samples[0])
    batch = collate([moved], TINY, with_targets=True)
    assert refs.cloud_key(batch.points[0]) not in oracle.truth
    voxels = model.voxelize(batch)
    vital = points_in_boxes(refs.voxel_centres(model, voxels), batch.gt_boxes[0].double(), 1.0)
    assert 0 < int(vital.sum()) < len(voxels)
    keep = oracle(batch, voxels, 1.0 - int(vital.sum()) / len(voxels) - 0.01)
    assert bool(keep.voxels[vital].all())
    unrotated = points_in_boxes(refs.voxel_centres(model, voxels), oracle.truth[refs.cloud_key(samples[0].points)].boxes.double(), 1.0)
    assert not torch.equal(vital, unrotated)  # the table's boxes would have pointed elsewhere


def _assert_map_voxels_come_first(oracle, model, batch, voxels, truth):
    """At r = 0.5 the seg oracle keeps every map voxel, or keeps nothing but map voxels."""
    on_map = oracle._important_voxels(refs.voxel_centres(model, voxels), truth)
    assert 0 < int(on_map.sum()) < len(voxels)
    keep = oracle(batch, voxels, 0.5)
    if int(on_map.sum()) <= keep_count(len(voxels), 0.5):
        assert bool(keep.voxels[on_map].all())
    else:
        assert bool(on_map[keep.voxels].all())


def test_seg_oracle_reads_an_augmented_training_batchs_map():
    torch.manual_seed(0)
    model = MJPModel(TINY, "seg").eval()
    sample = synthetic_sample(0)
    oracle = refs.OracleKeep(model, refs.build_truth([sample], model.cfg.point_range), margin=0.0)
    batch = collate([_rotated(sample)], TINY, with_targets=True)
    voxels = model.voxelize(batch)
    truth = oracle._truth(batch, 0)
    cfg = model.cfg
    assert truth.map_origin == (-cfg.seg_range, -cfg.seg_range, cfg.seg_resolution)
    assert (truth.map_layers == (batch.bev_map[0].numpy() > 0.5)).all()
    _assert_map_voxels_come_first(oracle, model, batch, voxels, truth)


def test_seg_oracle_prefers_map_elements():
    torch.manual_seed(0)
    model = MJPModel(TINY, "seg").eval()
    sample = synthetic_sample(0)
    assert sample.bev_map is not None
    batch = collate([sample], TINY, with_targets=False)
    voxels = model.voxelize(batch)
    oracle = refs.OracleKeep(model, refs.build_truth([sample], model.cfg.point_range), margin=0.0)
    truth = oracle.truth[refs.cloud_key(sample.points)]
    _assert_map_voxels_come_first(oracle, model, batch, voxels, truth)


def test_every_reference_at_r0_is_the_anchor_and_gflops_fall_as_r_rises(setup):
    from mjpbench.measure.run import measure_model

    model, samples, batch, _ = setup
    with torch.no_grad():
        anchor = model(batch, mode="off").tensors()
    one = [samples[0]]
    try:
        for name, policy in _policies(model, samples).items():
            model.keep_policy = policy
            with torch.no_grad():
                zero = model(batch, 0.0, mode="hard").tensors()
            assert all(torch.equal(a, z) for a, z in zip(anchor, zero)), name
            low, high = (measure_model(TINY, "det", r, model=model, loaded=one, latency=False, counter="torch").flops.gflops
                         for r in (0.2, 0.7))
            assert low > high, name
    finally:
        model.keep_policy = None


# Hand-built clouds for the two content rules: tiny cells are 3.2 x 3.2 x 4 m (x, y from -51.2,
# z from -8), voxels 0.4 m. Four cells, all in slab k = 1 (z in [-4, 0)), row i and column j:
# A (16, 16) holds voxels A1 and A2, B (16, 17) one, C (17, 16) one, D (16, 18) two.
# Every point sits near its voxel's centre, -51.2 + 0.4 (k + 0.5), far from any face.
VOXEL_AT = {"A1": (0.2, 0.2, -1.8), "A2": (1.0, 0.2, -1.8), "B": (4.2, 0.2, -1.8), "C": (0.2, 4.2, -1.8),
            "D1": (7.0, 0.2, -1.8), "D2": (8.2, 0.2, -1.8)}


def _cloud(points_per_voxel: dict[str, int], intensity: dict[str, float]) -> torch.Tensor:
    rows = []
    for name, n in points_per_voxel.items():
        x, y, z = VOXEL_AT[name]
        for k in range(n):  # spread inside the voxel, never across its faces
            rows.append([x + 0.01 * k, y + 0.01 * k, z, intensity.get(name, 0.0), 0.0])
    return torch.tensor(rows, dtype=torch.float32)


def _voxel_names(voxels) -> list[str]:
    names = {}
    for name, (x, y, z) in VOXEL_AT.items():
        names[(int((z + 8.0) // 0.4), int((y + 51.2) // 0.4), int((x + 51.2) // 0.4))] = name
    return [names[tuple(c[1:].tolist())] for c in voxels.coords]


def _kept_voxels(batch, voxels, keep) -> set[str]:
    return {n for n, k in zip(_voxel_names(voxels), keep.voxels) if k}


def _hand_batch(setup, cloud):
    from dataclasses import replace

    model, samples, _, _ = setup
    batch = replace(collate(samples[:1], TINY, with_targets=False), points=[cloud])
    return model, batch, model.voxelize(batch)


def test_cell_ranks_order_by_value_with_ties_to_the_lower_cell_index():
    values = torch.tensor([[[[3.0, 1.0], [3.0, 7.0]]]])  # (B, Z, H, W) = (1, 1, 2, 2)
    assert refs.cell_ranks(values).flatten().tolist() == [3.0, 1.0, 2.0, 4.0]


def test_lidar_density_keeps_the_densest_cells_whole(setup):
    """Points per cell: A 4 + 2 = 6, B 3, C 3, D 1 + 1 = 2. r = 0.5 of six voxels keeps three: A's
    two and B, which ties with C and wins by the lower cell index (i W + j: 16 * 32 + 17 < 17 * 32 + 16)."""
    cloud = _cloud({"A1": 4, "A2": 2, "B": 3, "C": 3, "D1": 1, "D2": 1}, {})
    model, batch, voxels = _hand_batch(setup, cloud)
    density = refs.lidar_density(batch.points, model.cfg.point_range, model.cfg.predictor_grid)
    assert density.shape == (1, 4, 32, 32) and density.sum() == 14
    assert [density[0, 1, 16, 16].item(), density[0, 1, 16, 17].item(), density[0, 1, 17, 16].item(),
            density[0, 1, 16, 18].item()] == [6.0, 3.0, 3.0, 2.0]
    policy = refs.DensityKeep(model)
    assert _kept_voxels(batch, voxels, policy(batch, voxels, 0.5)) == {"A1", "A2", "B"}
    assert _kept_voxels(batch, voxels, policy(batch, voxels, 1 / 6)) == {"A1", "A2", "B", "C", "D1"}
    # More points in one voxel of D (5) make D the densest cell: D's two voxels and A1 at r = 0.5
    # (A before B; A1 before A2 within the cell by voxel order).
    denser = _cloud({"A1": 4, "A2": 2, "B": 3, "C": 3, "D1": 5, "D2": 2}, {})
    model, batch, voxels = _hand_batch(setup, denser)
    assert _kept_voxels(batch, voxels, refs.DensityKeep(model)(batch, voxels, 0.5)) == {"D1", "D2", "A1"}


def test_density_tokens_rank_by_the_densest_cell_along_their_frustum(setup):
    cloud = _cloud({"A1": 4, "A2": 2, "B": 3, "C": 3, "D1": 1, "D2": 1}, {})
    model, batch, voxels = _hand_batch(setup, cloud)
    density = refs.lidar_density(batch.points, model.cfg.point_range, model.cfg.predictor_grid).flatten()
    geometry = model.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
    cells = model.index_multiplier.frustum_cells(geometry.points)[0]  # (N, T, D)
    # Per token, by hand: (the largest density its frustum reaches, then the lowest cell index with it).
    key = []
    for cam in cells.tolist():
        for tok in cam:
            inside = [c for c in tok if c >= 0]
            best = max((density[c].item() for c in inside), default=-1.0)
            key.append((best, -min((c for c in inside if density[c].item() == best), default=10**9)))
    order = sorted(range(len(key)), key=lambda t: (-key[t][0], -key[t][1], t))
    for ratio in (0.3, 0.5, 0.9):
        keep = refs.DensityKeep(model)(batch, voxels, ratio).tokens[0].reshape(-1)
        n = keep_count(keep.numel(), ratio)
        expected = torch.zeros_like(keep)
        expected[order[:n]] = True
        assert torch.equal(keep, expected), ratio


def test_feature_magnitude_scores_a_cell_by_its_strongest_voxel(setup):
    """One point per voxel, so the VFE feature is the point (x, y, z, intensity, ring) and its
    magnitude is mean |f|: A1 (0.2 + 0.2 + 1.8 + 100) / 5 = 20.44, A2 0.6, B 11.24, C 7.24, D1 5.8,
    D2 6.04. Cells by their best voxel: A 20.44, B 11.24, C 7.24, D 6.04. r = 0.5 keeps A's two voxels
    (A2, the weakest voxel, rides with A1) and B; keeping four adds C, not the stronger D2."""
    cloud = _cloud(dict.fromkeys(VOXEL_AT, 1), {"A1": 100.0, "B": 50.0, "C": 30.0, "D1": 20.0, "D2": 20.0})
    model, batch, voxels = _hand_batch(setup, cloud)
    assert sorted(_voxel_names(voxels)) == sorted(VOXEL_AT)
    magnitude = dict(zip(_voxel_names(voxels), refs.voxel_magnitude(model, voxels).tolist()))
    assert magnitude == pytest.approx({"A1": 20.44, "A2": 0.6, "B": 11.24, "C": 7.24, "D1": 5.8, "D2": 6.04}, abs=1e-4)
    cell = refs.cell_magnitude(model, voxels)
    assert cell[0, 1, 16, 16].item() == pytest.approx(20.44, abs=1e-4) and cell[0, 0].max().item() == -1.0
    policy = refs.MagnitudeKeep(model)
    assert _kept_voxels(batch, voxels, policy(batch, voxels, 0.5)) == {"A1", "A2", "B"}
    assert _kept_voxels(batch, voxels, policy(batch, voxels, 1 / 3)) == {"A1", "A2", "B", "C"}


def test_density_and_magnitude_build_end_to_end_through_a_spec(tmp_path):
    """Both run as methods from a TOML spec: anchor, finetuned on their own masks (hard path, the
    stage 2-4 budget), evaluated and measured, one row each with exact drops and the object figures."""
    from mjpbench.store import load_rows
    from mjpbench.sweep.runner import run_sweep
    from mjpbench.sweep.spec import load_spec

    torch.set_num_threads(1)
    spec_path = tmp_path / "refs.toml"
    spec_path.write_text('''name = "refs"
preset = "tiny"
methods = ["lidar_density", "feature_magnitude"]
ratios = [0.5]
[budget]
iters = [1, 1, 1, 1]
train_samples = 2
val_samples = 1
[measure]
samples = 1
repeats = 1
''')
    summary = run_sweep(load_spec(spec_path), tmp_path / "store", tmp_path / "work")
    assert summary.failed == 0, [r.get("error") for r in summary.rows]
    rows = load_rows(tmp_path / "store").set_index("method")
    for name in ("lidar_density", "feature_magnitude"):
        row = rows.loc[name]
        assert row["ratio_realized_voxels"] == pytest.approx(0.5, abs=1e-3), name
        assert row["ratio_realized_tokens"] == pytest.approx(0.5), name
        assert row["info.finetune_iters"] == 3, name
        assert 0.0 <= row["object_voxels_kept"] <= 1.0 and 0.0 <= row["object_tokens_kept"] <= 1.0, name
