"""Camera tokens scored at the road (`MJPDesign.token_cells = "ground"`): hand-built rays and cells."""

from __future__ import annotations

import pytest
import torch

from mjpbench.errors import InputError
from mjpbench.model.design import MJPDesign
from mjpbench.model.index_multiplier import NO_CELL_LOGIT, IndexMultiplier

# A 4 x 4 x 2 cell grid over x, y in [0, 8), z in [-2, 2): 2 m cells, slabs [-2, 0) and [0, 2).
RANGE = (0.0, 0.0, -2.0, 8.0, 8.0, 2.0)


def _multiplier() -> IndexMultiplier:
    return IndexMultiplier(RANGE, (1.0, 1.0, 1.0), (4, 4, 2))


def _scores() -> torch.Tensor:
    # Cell (k, i, j) holds the logit 100 k + 10 i + j, so a score names its cell.
    k, i, j = torch.meshgrid(torch.arange(2), torch.arange(4), torch.arange(4), indexing="ij")
    return (100 * k + 10 * i + j).float()[None]


def _ray(start: tuple[float, float, float], end: tuple[float, float, float], samples: int = 5) -> torch.Tensor:
    a, b = torch.tensor(start), torch.tensor(end)
    return torch.stack([a + (b - a) * t for t in torch.linspace(0, 1, samples)])


def test_a_ray_takes_the_cell_where_it_meets_the_road():
    # The road is LiDAR z = -1 (lidar_to_ego lifts z by 1). The first ray falls from z = 1 at
    # (0.5, 0.5) to z = -2 at (6.5, 3.5): it meets z = -1 two thirds along, at (4.5, 2.5), cell
    # row 1, column 2 of slab 0 (logit 12). Along its frustum the max would be slab 1's cells.
    rays = torch.stack([
        _ray((0.5, 0.5, 1.0), (6.5, 3.5, -2.0)),
        _ray((0.5, 0.5, 1.0), (7.5, 7.5, 1.5)),  # rises: never meets the road -> no cell
        _ray((0.5, 0.5, -1.5), (7.5, 7.5, -1.8)),  # starts below the road -> no cell
        _ray((1.0, 1.0, 1.0), (13.0, 1.0, -1.5)),  # meets the road at x = 10.6, outside the grid
    ])[None, None]  # (B=1, N=1, T=4, D=5, 3)
    lidar_to_ego = torch.eye(4)[None]
    lidar_to_ego[0, 2, 3] = 1.0
    got = _multiplier().ground_token_scores(_scores(), rays, lidar_to_ego)
    assert got[0, 0].tolist() == [12.0, NO_CELL_LOGIT, NO_CELL_LOGIT, NO_CELL_LOGIT]
    # The paper's scoring takes the max along the frustum instead: the first ray crosses slab 1.
    ray_max = _multiplier().token_scores(_scores(), _multiplier().frustum_cells(rays))
    assert ray_max[0, 0, 0].item() > 100


def test_forward_scores_tokens_at_the_road_only_when_asked():
    multiplier = _multiplier()
    rays = _ray((0.5, 0.5, 1.0), (6.5, 3.5, -2.0))[None, None, None]
    lidar_to_ego = torch.eye(4)[None]
    lidar_to_ego[0, 2, 3] = 1.0
    coords = torch.tensor([[0, 2, 3, 5]])  # batch, z, y, x voxel (2 per cell and axis) -> cell (k 1, i 1, j 2)
    voxels, tokens = multiplier(_scores(), coords, frustum_points=rays, road_from=lidar_to_ego)
    assert voxels.tolist() == [112.0] and tokens.tolist() == [[[12.0]]]
    _, along_ray = multiplier(_scores(), coords, frustum_points=rays)
    assert along_ray.item() > 100


def test_each_batch_item_uses_its_own_road():
    rays = _ray((0.5, 0.5, 1.0), (6.5, 3.5, -2.0))[None, None, None].repeat(2, 1, 1, 1, 1)
    lidar_to_ego = torch.eye(4).repeat(2, 1, 1)
    lidar_to_ego[0, 2, 3] = 1.0  # road at z = -1: meets it at (4.5, 2.5)
    lidar_to_ego[1, 2, 3] = -0.5  # road at z = 0.5: a sixth along, (1.5, 1.0) -> slab 1, row 0, column 0
    scores = torch.cat([_scores(), _scores() + 1000])  # item 1's cells read 1000 more
    got = _multiplier().ground_token_scores(scores, rays, lidar_to_ego)
    assert got[:, 0, 0].tolist() == [12.0, 1100.0]


def test_unknown_token_cells_lists_the_valid_ones():
    with pytest.raises(InputError, match="token_cells: must be one of ray, ground"):
        MJPDesign(token_cells="max")


def test_the_default_leaves_run_hashes_alone():
    assert "token_cells" not in MJPDesign().to_dict()
    assert MJPDesign(token_cells="ground").to_dict()["token_cells"] == "ground"
    assert MJPDesign.from_dict({"token_cells": "ground"}).token_cells == "ground"


def test_a_model_scoring_tokens_at_the_road_keeps_the_tokens_whose_road_cell_ranks_highest():
    from _model_fixtures import TINY, synthetic_sample
    from mjpbench.model.batch import collate
    from mjpbench.model.mjp_model import MJPModel

    torch.manual_seed(0)
    model = MJPModel(TINY, "seg", design=MJPDesign(token_cells="ground")).eval()
    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    with torch.no_grad():
        out = model(batch, 0.5, mode="hard")
        scores = model.cell_scores(batch)
    assert out.drop.tokens == pytest.approx(0.5, abs=1e-3)
    geometry = model.view_transform.geometry(batch.intrinsics, batch.img_aug, batch.camera_to_lidar)
    road = model.index_multiplier.ground_token_scores(scores, geometry.points, batch.lidar_to_ego).flatten()
    kept = out.keep.tokens.flatten()
    assert road[kept].min() >= road[~kept].max()  # top-k by the road cell's logit
    assert (road > NO_CELL_LOGIT).any() and (road == NO_CELL_LOGIT).any()  # some rays see the road, some the sky
