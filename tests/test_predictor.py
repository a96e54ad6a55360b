"""Pruning index predictor: view selection, geometry of the cell sampling, output, view checks."""

from __future__ import annotations

import pytest
import torch

from mjpbench.data.classes import CAMERAS
from mjpbench.errors import InputError
from mjpbench.model.predictor import PruningIndexPredictor, cell_centres, check_views

RANGE = (-51.2, -51.2, -8.0, 51.2, 51.2, 8.0)
IMAGE = (128, 64)  # (W, H): a 4 x 2 feature map at stride 32
GRID = (16, 16, 4)  # (W, H, Z) cells of 6.4 x 6.4 x 4 m


def _predictor(views: int) -> PruningIndexPredictor:
    torch.manual_seed(0)
    return PruningIndexPredictor(views, (1, 1, 1, 1), (8, 8, 16, 16), GRID, RANGE, IMAGE, neck_channels=4, embed_channels=4, hidden_channels=8)


def _rig(batch: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Six cameras at the origin, yawed by 60 degrees each; CAM_FRONT looks along LiDAR +x."""
    k = torch.tensor([[60.0, 0.0, 64.0], [0.0, 60.0, 32.0], [0.0, 0.0, 1.0]])
    base = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam -> lidar
    c2l = torch.eye(4).repeat(6, 1, 1)
    for i in range(6):
        yaw = torch.tensor(i * torch.pi / 3)
        rz = torch.tensor([[torch.cos(yaw), -torch.sin(yaw), 0.0], [torch.sin(yaw), torch.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        c2l[i, :3, :3] = rz @ base
    return (
        k.expand(batch, 6, 3, 3).clone(),
        torch.eye(3).expand(batch, 6, 3, 3).clone(),
        c2l.expand(batch, 6, 4, 4).clone(),
    )


@pytest.mark.parametrize("bad", [0, 7, -1, 1.5, True, "2"])
def test_view_count_outside_one_to_six_is_an_input_error(bad: object) -> None:
    with pytest.raises(InputError, match=r"^views: "):
        check_views(bad)
    with pytest.raises(InputError, match=r"^views: "):
        PruningIndexPredictor(bad, (1,), (8,), GRID, RANGE, IMAGE)  # type: ignore[arg-type]


def test_views_follow_the_predictor_order_front_first() -> None:
    picked = [[CAMERAS[i] for i in _predictor(v).view_index] for v in (1, 2, 6)]
    assert picked[0] == ["CAM_FRONT"]
    assert picked[1] == ["CAM_FRONT", "CAM_BACK"]
    assert sorted(picked[2]) == sorted(CAMERAS)


def test_cell_centres_order_and_values() -> None:
    centres = cell_centres(RANGE, (2, 2, 2))
    assert centres.shape == (8, 3)
    expected = [[-25.6, -25.6, -4.0], [25.6, -25.6, -4.0], [-25.6, 25.6, -4.0], [25.6, 25.6, -4.0]]
    expected += [[x, y, 4.0] for x, y, _ in expected]  # x fastest (W), then y (H), then z (Z)
    assert torch.allclose(centres, torch.tensor(expected, dtype=torch.float64))


def test_sampling_grid_puts_the_optical_axis_at_the_image_centre() -> None:
    predictor = _predictor(1)
    norm, visible = predictor.sampling_grid(*_rig())
    centres = predictor.centres
    ahead = ((centres[:, 0] - 28.8).abs() < 1e-4) & ((centres[:, 1] - 3.2).abs() < 1e-4) & ((centres[:, 2] - 2.0).abs() < 1e-4)
    index = int(torch.nonzero(ahead)[0])
    # Cell centre (28.8, 3.2, 2.0): u = 64 - 60 * 3.2 / 28.8, v = 32 - 60 * 2 / 28.8.
    u, v = 64 - 60 * 3.2 / 28.8, 32 - 60 * 2.0 / 28.8
    assert torch.allclose(norm[0, 0, index], torch.tensor([u / 128 * 2 - 1, v / 64 * 2 - 1]), atol=1e-5)
    assert bool(visible[0, 0, index])
    behind = centres[:, 0] < 0
    assert not bool(visible[0, 0][behind].any())


def test_output_shape_and_gradients_for_one_and_six_views() -> None:
    images = torch.randn(2, 6, 3, IMAGE[1], IMAGE[0])
    for views in (1, 6):
        predictor = _predictor(views)
        logits = predictor(images, *_rig(2))
        assert logits.shape == (2, 4, 16, 16)  # (B, Z, H, W)
        logits.sum().backward()
        assert predictor.trunk.stem[0].weight.grad is not None
        assert float(predictor.trunk.stem[0].weight.grad.abs().sum()) > 0


def test_only_cells_a_used_view_sees_depend_on_the_images() -> None:
    predictor = _predictor(1).eval()
    rig = _rig()
    images = torch.randn(1, 6, 3, IMAGE[1], IMAGE[0], generator=torch.Generator().manual_seed(1))
    changed = images.clone()
    changed[:, 0] = torch.randn(1, 3, IMAGE[1], IMAGE[0], generator=torch.Generator().manual_seed(2))
    changed[:, 3] += 5.0  # CAM_BACK is not used with one view
    with torch.no_grad():
        before = predictor(images, *rig)
        after = predictor(changed, *rig)
        _, visible = predictor.sampling_grid(*rig)
    seen = visible[0, 0].view(4, 16, 16)
    # The residual BEV conv starts at zero, so an unseen cell depends on its embedding only.
    assert torch.equal(before[0][~seen], after[0][~seen])
    assert not torch.allclose(before[0][seen], after[0][seen])
    assert bool(seen.any()) and not bool(seen.all())


def test_input_scale_shrinks_the_trunk_input_but_not_the_output() -> None:
    torch.manual_seed(0)
    half = PruningIndexPredictor(1, (1, 1, 1, 1), (8, 8, 16, 16), GRID, RANGE, IMAGE, 4, 4, 8, input_scale=0.5)
    seen: list[tuple[int, ...]] = []
    half.trunk.stem.register_forward_hook(lambda module, args, out: seen.append(tuple(args[0].shape)))
    logits = half(torch.randn(1, 6, 3, IMAGE[1], IMAGE[0]), *_rig())
    assert seen == [(1, 3, IMAGE[1] // 2, IMAGE[0] // 2)]
    assert logits.shape == (1, 4, 16, 16)
    with pytest.raises(InputError, match=r"^input_scale: "):
        PruningIndexPredictor(1, (1,), (8,), GRID, RANGE, IMAGE, input_scale=0.0)


def test_sampling_grid_is_reused_for_the_same_calibration_and_recomputed_for_another() -> None:
    predictor = _predictor(2)
    intrinsics, img_aug, camera_to_lidar = _rig(batch=2)
    first = predictor.sampling_grid(intrinsics, img_aug, camera_to_lidar)
    again = predictor.sampling_grid(intrinsics.clone(), img_aug.clone(), camera_to_lidar.clone())
    assert again[0] is first[0]  # served from the cache
    used = list(predictor.view_index)
    fresh = predictor._project(intrinsics[:, used], img_aug[:, used], camera_to_lidar[:, used])
    assert torch.equal(first[0], fresh[0]) and torch.equal(first[1], fresh[1])
    moved = img_aug.clone()
    moved[..., 0, 2] += 8.0  # a crop shifted by 8 pixels: another calibration
    shifted = predictor.sampling_grid(intrinsics, moved, camera_to_lidar)
    assert not torch.equal(shifted[0], first[0])


def test_pointwise_mlp_equals_the_conv3d_layers() -> None:
    from mjpbench.model.predictor import _pointwise_mlp

    predictor = _predictor(1)
    x = torch.randn(2, predictor.cell_head[0].in_channels, 3, 4, 5, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(_pointwise_mlp(predictor.cell_head, x), predictor.cell_head(x), rtol=1e-5, atol=1e-6)
