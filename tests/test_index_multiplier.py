"""Index multiplier: voxels take their cell's score, tokens the max over their frustum's cells."""

from __future__ import annotations

import pytest
import torch

from mjpbench.errors import InputError
from mjpbench.model.camera.frustum import token_frustum_points
from mjpbench.model.index_multiplier import NO_CELL_LOGIT, IndexMultiplier, nesting_ratio, point_cell_index
from mjpbench.presets import PAPER, SMALL

RANGE = (-51.2, -51.2, -8.0, 51.2, 51.2, 8.0)


@pytest.mark.parametrize("preset", [PAPER, SMALL], ids=["paper", "small"])
def test_both_presets_nest_eight_by_eight_by_five(preset) -> None:  # noqa: ANN001
    m = preset.model
    assert nesting_ratio(m.point_range, m.voxel_size, m.predictor_grid) == (8, 8, 5)


def test_grids_that_do_not_nest_are_rejected() -> None:
    with pytest.raises(InputError, match=r"^predictor_grid: "):
        nesting_ratio(RANGE, (0.1, 0.1, 0.2), (100, 128, 16))
    with pytest.raises(InputError, match=r"^voxel_size: "):
        nesting_ratio(RANGE, (0.3, 0.1, 0.2), (128, 128, 16))


def test_voxels_take_the_score_of_their_cell() -> None:
    grid = (4, 4, 2)  # (W, H, Z) cells of 25.6 x 25.6 x 8 m
    mult = IndexMultiplier(RANGE, (3.2, 3.2, 4.0), grid)  # 32 x 32 x 4 voxels, 8 x 8 x 2 per cell
    assert mult.voxels_per_cell == (8, 8, 2)
    scores = torch.arange(2 * 2 * 4 * 4, dtype=torch.float32).view(2, 2, 4, 4)  # (B, Z, H, W)
    coords = torch.tensor(
        [
            [0, 0, 0, 0],  # batch 0, cell (z0, y0, x0)
            [0, 3, 7, 9],  # z 3 -> slab 1, y 7 -> row 0, x 9 -> col 1
            [1, 1, 31, 31],  # batch 1, slab 0, row 3, col 3
        ]
    )
    voxel_scores, _ = mult(scores, coords, frustum_cells=torch.full((2, 1, 1, 1), -1))
    assert voxel_scores.tolist() == [0.0, float(1 * 16 + 0 * 4 + 1), float(32 + 0 + 3 * 4 + 3)]


def test_tokens_take_the_max_over_in_grid_frustum_samples() -> None:
    mult = IndexMultiplier(RANGE, (3.2, 3.2, 4.0), (4, 4, 2))
    scores = torch.full((1, 2, 4, 4), -3.0)
    scores[0, 1, 2, 3] = 5.0  # the cell x in [25.6, 51.2), y in [0, 25.6), z in [0, 8)
    scores[0, 0, 2, 2] = 1.0  # x in [0, 25.6), y in [0, 25.6), z in [-8, 0)
    points = torch.tensor(
        [
            [
                [
                    [[30.0, 1.0, 1.0], [10.0, 1.0, -1.0], [99.0, 0.0, 0.0]],  # crosses both: 5
                    [[10.0, 1.0, -1.0], [10.0, 1.0, 9.0], [-60.0, 0.0, 0.0]],  # z = 9 is out: 1
                    [[0.0, 0.0, 20.0], [70.0, 0.0, 0.0], [0.0, 60.0, 0.0]],  # sky: no cell
                    [[-40.0, -40.0, -7.0], [-40.0, -40.0, -7.0], [-40.0, -40.0, -7.0]],  # -3
                ]
            ]
        ]
    )  # (B=1, N=1, T=4, D=3, 3)
    _, token_scores = mult(scores, torch.zeros(0, 4, dtype=torch.int64), points)
    assert token_scores.shape == (1, 1, 4)
    assert token_scores.tolist() == [[[5.0, 1.0, NO_CELL_LOGIT, -3.0]]]


def test_point_cell_index_matches_the_score_layout() -> None:
    pts = torch.tensor([[[-51.2, -51.2, -8.0], [51.1, 51.1, 7.9], [0.0, 0.0, 8.0]]])
    index = point_cell_index(pts, RANGE, (128, 128, 16))
    assert index.tolist() == [[0, 16 * 128 * 128 - 1, -1]]


def test_real_frusta_pick_the_cell_the_camera_looks_at() -> None:
    # A camera at (1.1, 0, 1.5) looking along +x; the token on its optical axis sees cells along
    # y = 0, z = 1.5. Raising one cell 20 m ahead raises that token's score and no token far off-axis.
    k = torch.tensor([[100.0, 0.0, 120.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]]).expand(1, 1, 3, 3)
    c2l = torch.eye(4)
    c2l[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c2l[:3, 3] = torch.tensor([1.1, 0.0, 1.5])
    points = token_frustum_points(k, torch.eye(3).expand(1, 1, 3, 3), c2l.expand(1, 1, 4, 4), (6, 16), 16, (1.0, 52.0, 2.0))
    mult = IndexMultiplier(RANGE, SMALL.model.voxel_size, SMALL.model.predictor_grid)  # 1.6 x 1.6 x 2 m cells
    scores = torch.full((1, 8, 64, 64), -1.0)
    scores[0, 4, 32, int((21.1 + 51.2) // 1.6)] = 7.0  # z [0, 2), y [0, 1.6), x around 21.1 m
    _, token_scores = mult(scores, torch.zeros(0, 4, dtype=torch.int64), points)
    assert float(token_scores[0, 0, 2 * 16 + 7]) == 7.0
    assert float(token_scores[0, 0, 0]) == -1.0  # top-left token looks elsewhere
