"""LSS view transform: frustum geometry by hand and on the real nuScenes CAM_FRONT, pooling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mjpbench.model.camera.frustum import depth_values, token_frustum_points, token_pixel_centres
from mjpbench.model.camera.lss import LSSTransform, bev_cell_index

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"
RANGE = (-51.2, -51.2, -8.0, 51.2, 51.2, 8.0)
PATCH = 16
GRID = (6, 16)  # small preset: 256x96 input

# A camera looking along LiDAR +x, mounted at (1.1, 0, 1.5) (1.1 keeps the frustum points of
# the 2 m bins off the 1.6 m BEV cell edges): camera z -> LiDAR x, camera x -> -y,
# camera y -> -z.
FORWARD = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _forward_camera(batch: int = 1, cams: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    # Principal point (120, 40) is the centre of token (row 2, column 7): ((7.5 * 16), (2.5 * 16)).
    k = torch.tensor([[100.0, 0.0, 120.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    c2l = torch.eye(4)
    c2l[:3, :3] = FORWARD
    c2l[:3, 3] = torch.tensor([1.1, 0.0, 1.5])
    return (
        k.expand(batch, cams, 3, 3).clone(),
        torch.eye(3).expand(batch, cams, 3, 3).clone(),
        c2l.expand(batch, cams, 4, 4).clone(),
    )


def test_depth_values_follow_bevfusion_arange() -> None:
    assert depth_values((1.0, 60.0, 0.5)).numel() == 118
    assert depth_values((1.0, 52.0, 2.0)).tolist() == [1.0 + 2 * i for i in range(26)]


def test_token_centres_are_patch_centres_row_major() -> None:
    centres = token_pixel_centres((2, 3), 16)
    assert centres.tolist() == [[8, 8], [24, 8], [40, 8], [8, 24], [24, 24], [40, 24]]


def test_optical_axis_token_lands_on_the_camera_x_axis() -> None:
    k, aug, c2l = _forward_camera()
    points = token_frustum_points(k, aug, c2l, GRID, PATCH, (1.0, 52.0, 2.0))
    assert points.shape == (1, 1, 96, 26, 3)
    axis = points[0, 0, 2 * 16 + 7]  # token (2, 7)
    depths = depth_values((1.0, 52.0, 2.0))
    expected = torch.stack([1.1 + depths, torch.zeros(26), torch.full((26,), 1.5)], dim=-1)
    assert torch.allclose(axis, expected, atol=1e-5)
    # One token to the right (u + 16 px) at depth d: 16/100 * d metres to the camera's right = -y.
    right = points[0, 0, 2 * 16 + 8]
    assert torch.allclose(right[:, 1], -0.16 * depths, atol=1e-5)


def test_image_augmentation_is_undone() -> None:
    # The native image is 4x larger; the input is a 0.25 resize cropped by 10 px at the top.
    k, _, c2l = _forward_camera()
    k_native = k.clone()
    k_native[..., 0, 0] = k_native[..., 1, 1] = 400.0
    k_native[..., 0, 2] = 120.0 * 4
    k_native[..., 1, 2] = (40.0 + 10.0) * 4
    aug = torch.tensor([[0.25, 0.0, 0.0], [0.0, 0.25, -10.0], [0.0, 0.0, 1.0]]).expand(1, 1, 3, 3)
    ref = token_frustum_points(k, torch.eye(3).expand(1, 1, 3, 3), c2l, GRID, PATCH, (1.0, 52.0, 2.0))
    got = token_frustum_points(k_native, aug, c2l, GRID, PATCH, (1.0, 52.0, 2.0))
    assert torch.allclose(got, ref, atol=1e-4)


def _front_rig() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CAM_FRONT (K, lidar_to_camera, lidar_to_image) from expected.json and a small-preset aug."""
    expected_file = SAMPLE / "expected.json"
    if not expected_file.exists():
        pytest.skip(f"real nuScenes sample not found at {SAMPLE}")
    front = json.loads(expected_file.read_text())["CAM_FRONT"]
    # Small-preset input: resize 1600x900 by 0.16 to 256x144, keep the bottom 96 rows.
    aug = np.array([[0.16, 0.0, 0.0], [0.0, 0.16, -48.0], [0.0, 0.0, 1.0]])
    return np.array(front["camera_intrinsic"]), np.array(front["lidar_to_camera"]), np.array(front["lidar_to_image"]), aug


def test_real_cam_front_lift_is_the_inverse_of_projection() -> None:
    k, lidar_to_camera, lidar_to_image, aug = _front_rig()
    c2l = np.linalg.inv(lidar_to_camera)
    as_t = lambda a, n: torch.tensor(a, dtype=torch.float32).expand(1, 1, n, n)  # noqa: E731
    points = token_frustum_points(as_t(k, 3), as_t(aug, 3), as_t(c2l, 4), GRID, PATCH, (1.0, 52.0, 2.0))

    # Every lifted point projects (with expected.json's own lidar_to_image) back onto its token
    # centre at its bin depth.
    flat = points[0, 0].reshape(-1, 3).double().numpy()
    proj = lidar_to_image @ np.c_[flat, np.ones(len(flat))].T
    depth = proj[2]
    native_uv = proj[:2] / depth
    input_uv = (aug[:2, :2] @ native_uv + aug[:2, 2:3]).T.reshape(96, 26, 2)
    centres = token_pixel_centres(GRID, PATCH).double().numpy()
    assert np.allclose(input_uv, centres[:, None, :], atol=1e-2)
    assert np.allclose(depth.reshape(96, 26), depth_values((1.0, 52.0, 2.0)).numpy()[None, :], atol=1e-4)

    # A LiDAR point 20 m ahead (nuScenes LIDAR_TOP: +y is forward) is recovered by lifting the
    # token at its pixel with the nearest depth bin: within half a bin along the ray plus the
    # token's half-diagonal sideways.
    target = np.array([2.0, 20.0, -1.0])
    p = lidar_to_image @ np.r_[target, 1.0]
    u, v = (aug[:2, :2] @ (p[:2] / p[2]) + aug[:2, 2])
    token = int(v // PATCH) * GRID[1] + int(u // PATCH)
    bins = depth_values((1.0, 52.0, 2.0)).numpy()
    nearest = int(np.argmin(np.abs(bins - p[2])))
    lifted = points[0, 0, token, nearest].double().numpy()
    focal_input = k[0, 0] * 0.16
    lateral = (PATCH / 2) * np.sqrt(2) / focal_input * p[2]
    assert np.linalg.norm(lifted - target) <= 1.0 + lateral  # 1.0 = half the 2 m bin


def test_bev_cell_index_layout_and_range() -> None:
    pts = torch.tensor([[[-51.2, -51.2, 0.0], [0.0, 0.0, 0.0], [51.19, -51.0, 7.9], [0.0, 0.0, 8.0], [52.0, 0, 0]]])
    index = bev_cell_index(pts, RANGE, (64, 64))
    # cell 1.6 m: (0, 0) -> 0; (0, 0) -> row 32, col 32; x=51.19 -> col 63, y=-51 -> row 0; z=8 out.
    assert index.tolist() == [[0, 32 * 64 + 32, 63, -1, -1]]


def _lss(out_channels: int = 4) -> LSSTransform:
    torch.manual_seed(0)
    return LSSTransform(8, out_channels, (1.0, 52.0, 2.0), (64, 64), RANGE, GRID, PATCH)


def test_pooling_of_one_token_by_hand() -> None:
    # Uniform depth, constant features: the optical-axis token puts c/D into the cells its 26
    # depth points reach; points past x = 51.2 are dropped.
    lss = _lss()
    with torch.no_grad():
        lss.depthnet.weight.zero_()
        lss.depthnet.bias.zero_()
        lss.depthnet.bias[26:] = torch.tensor([1.0, 2.0, 3.0, 4.0])
    geometry = lss.geometry(*_forward_camera())
    keep = torch.zeros(1, 96, dtype=torch.bool)
    keep[0, 2 * 16 + 7] = True
    with torch.no_grad():
        bev = lss(torch.randn(1, 96, 8), geometry, keep, hard=True)
    assert bev.shape == (1, 4, 64, 64)
    expected = torch.zeros(64)
    for d in depth_values((1.0, 52.0, 2.0)).tolist():
        x = 1.1 + d
        if x < 51.2:
            expected[int((x + 51.2) // 1.6)] += 1.0 / 26
    assert torch.allclose(bev[0, 0, 32], expected, atol=1e-6)
    assert torch.allclose(bev[0, 3, 32], 4 * expected, atol=1e-6)
    assert float(bev[0, :, :32].abs().sum() + bev[0, :, 33:].abs().sum()) == 0.0


def test_hard_equals_soft_and_no_mask_equals_all_ones() -> None:
    lss = _lss(6)
    geometry = lss.geometry(*_forward_camera(batch=2, cams=3))
    tokens = torch.randn(6, 96, 8, generator=torch.Generator().manual_seed(3))
    keep = torch.rand(2, 3, 96, generator=torch.Generator().manual_seed(4)) > 0.5
    with torch.no_grad():
        hard = lss(tokens, geometry, keep, hard=True)
        soft = lss(tokens, geometry, keep.float(), hard=False)
        plain = lss(tokens, geometry)
        ones = lss(tokens, geometry, torch.ones(6, 96), hard=True)
    assert hard.shape == (2, 6, 64, 64)
    assert torch.allclose(hard, soft, atol=1e-5)
    assert torch.allclose(plain, ones, atol=1e-6)
    assert not torch.allclose(plain, hard)


def test_soft_path_passes_gradient_to_keep_weights() -> None:
    lss = _lss()
    geometry = lss.geometry(*_forward_camera())
    weights = torch.ones(1, 96, requires_grad=True)
    lss(torch.randn(1, 96, 8), geometry, weights, hard=False).sum().backward()
    assert weights.grad is not None and float(weights.grad[0, 2 * 16 + 7].abs()) > 0


def test_camera_branch_trained_softly_matches_hard_skipping() -> None:
    # DeiT + LSS in train mode with straight-through top-k weights: the forward pass equals hard
    # removal of the same tokens, and the task gradient reaches the token scores.
    from mjpbench.model.camera.deit import DeiT
    from mjpbench.model.keep import select_keep, straight_through_keep

    torch.manual_seed(5)
    deit = DeiT((256, 96), PATCH, dim=8, depth=1, num_heads=2).train()
    lss = _lss().train()
    geometry = lss.geometry(*_forward_camera(batch=1, cams=2))
    images = torch.randn(2, 3, 96, 256)
    scores = torch.randn(1, 2, 96, requires_grad=True)
    weights = straight_through_keep(scores, 0.5, temperature=0.5).reshape(2, 96)
    soft = lss(deit(images, weights, hard=False)[0], geometry, weights, hard=False)
    hard_keep = select_keep(scores.detach(), 0.5).reshape(2, 96)
    hard = lss(deit(images, hard_keep, hard=True)[0], geometry, hard_keep, hard=True)
    assert float(hard.detach().abs().sum()) > 0
    assert torch.allclose(soft, hard, atol=1e-5)
    soft.square().sum().backward()
    assert scores.grad is not None and float(scores.grad.abs().sum()) > 0
