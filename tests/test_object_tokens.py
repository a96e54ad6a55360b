"""Object tokens (`mjpbench.object_tokens`): exact patches for hand-built cameras, boxes and map
rasters, and `object_tokens_kept` in `evaluate_model` (1.0 unpruned, the exact kept share of a
hand-made token mask)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mjpbench.object_tokens import box_tokens, convex_hull, map_tokens, patches_overlapping, tokens_of_each_box
from mjpbench.object_voxels import Truth

# One 16 x 16 px camera at the LiDAR origin looking along +x (camera z = LiDAR x, camera x =
# -LiDAR y, camera y = -LiDAR z), focal 10 px, principal point (8, 8): a 4 x 4 grid of 4 px patches.
K = torch.tensor([[10.0, 0.0, 8.0], [0.0, 10.0, 8.0], [0.0, 0.0, 1.0]])
CAM_TO_LIDAR = torch.tensor([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
GRID, PATCH = (4, 4), 4


def _box(x, y, z, w, l, h, yaw=0.0):
    return torch.tensor([[x, y, z, w, l, h, yaw, 0.0, 0.0]], dtype=torch.float64)


def _tokens(boxes):
    return box_tokens(boxes, K[None], torch.eye(3)[None], CAM_TO_LIDAR[None], GRID, PATCH)[0].reshape(4, 4).int().tolist()


def test_a_box_ahead_marks_the_patches_its_image_covers():
    # A 2 m cube 10 m ahead: its near face spans u, v in 8 +- 10/9, the four centre patches.
    assert _tokens(_box(10.0, 0.0, 0.0, 2.0, 2.0, 2.0)) == [[0, 0, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 0]]
    # 1 m cube 10 m ahead and 2.5 m to the right (LiDAR -y): u in 8 + 10 (2.5 +- 0.5) / (10 -+ 0.5),
    # [10.1, 11.58], and v in 8 +- 0.53: column 2, rows 1 and 2.
    assert _tokens(_box(10.0, -2.5, 0.0, 1.0, 1.0, 1.0)) == [[0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 0]]
    # Behind the camera: no patch; no box: no patch.
    assert _tokens(_box(-10.0, 0.0, 0.0, 2.0, 2.0, 2.0)) == [[0] * 4] * 4
    assert _tokens(torch.zeros(0, 9, dtype=torch.float64)) == [[0] * 4] * 4
    # A margin grows the box: 3 m more on every side, the near face at 6 m spans 8 +- 40/6, every patch.
    grown = box_tokens(_box(10.0, 0.0, 0.0, 2.0, 2.0, 2.0), K[None], torch.eye(3)[None], CAM_TO_LIDAR[None], GRID, PATCH,
                       margin=3.0)
    assert grown.all()


def test_tokens_of_each_box_are_each_box_alone_and_their_union_is_box_tokens():
    ahead, right, behind = _box(10.0, 0.0, 0.0, 2.0, 2.0, 2.0), _box(10.0, -2.5, 0.0, 1.0, 1.0, 1.0), _box(-10.0, 0.0, 0.0, 2.0, 2.0, 2.0)
    boxes = torch.cat([ahead, right, behind])
    per = tokens_of_each_box(boxes, K[None], torch.eye(3)[None], CAM_TO_LIDAR[None], GRID, PATCH)
    assert per.shape == (3, 1, 16)
    assert [per[m, 0].reshape(4, 4).int().tolist() for m in range(3)] == [_tokens(ahead), _tokens(right), _tokens(behind)]
    assert torch.equal(per.any(0), box_tokens(boxes, K[None], torch.eye(3)[None], CAM_TO_LIDAR[None], GRID, PATCH))
    assert tokens_of_each_box(boxes[:0], K[None], torch.eye(3)[None], CAM_TO_LIDAR[None], GRID, PATCH).shape == (0, 1, 16)


def test_a_box_around_the_camera_plane_is_clipped_not_dropped():
    """A box reaching from behind the camera to 7.5 m ahead, on the left: the part in front of
    the near plane projects to a wedge far into the left of the image. The corners in front are
    its far face alone (u in [2.53, 4.93], v in [6.27, 9.2]: rows 1-2 of columns 0-1); the wedge's
    upper edge, v = 6.27 + 0.565 (u - 4.93), also enters patch (0, 0) (v = 3.48 at u = 0) while its
    lower edge, v = 9.2 - 0.391 (u - 4.93), stays above row 3 (v = 11.13 at u = 0). A dense
    sampling of the box's inside agrees."""
    box = _box(2.25, 3.2, 0.2, 1.8, 10.5, 2.2)  # x in [-3, 7.5], y in [2.3, 4.1], z in [-0.9, 1.3]
    got = torch.tensor(_tokens(box), dtype=torch.bool)
    lin = [torch.linspace(-0.4999, 0.4999, 41, dtype=torch.float64) for _ in range(3)]
    gx, gy, gz = torch.meshgrid(*lin, indexing="ij")
    pts = torch.stack([2.25 + 10.5 * gx.reshape(-1), 3.2 + 1.8 * gy.reshape(-1), 0.2 + 2.2 * gz.reshape(-1)], 1)
    pts = pts[pts[:, 0] > 0.1]
    u = 8 + 10 * (-pts[:, 1]) / pts[:, 0]
    v = 8 + 10 * (-pts[:, 2]) / pts[:, 0]
    ok = (u >= 0) & (u < 16) & (v >= 0) & (v < 16)
    sampled = torch.zeros(4, 4, dtype=torch.bool)
    sampled[(v[ok] // 4).long(), (u[ok] // 4).long()] = True
    assert torch.equal(got, sampled)
    assert got.int().tolist() == [[1, 0, 0, 0], [1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0]]


def test_patch_overlap_is_exact_for_a_rotated_image():
    # A diamond |u - 8| + |v - 8| < 5: its bounding box [3, 13]^2 reaches every patch, the diamond
    # itself misses the four corner patches (nearest point (4, 4): 4 + 4 = 8 > 5).
    diamond = convex_hull(torch.tensor([[13.0, 8.0], [8.0, 13.0], [3.0, 8.0], [8.0, 3.0], [8.0, 8.0]]))
    assert diamond.shape == (4, 2)  # the interior point is not a vertex
    assert patches_overlapping(diamond, GRID, PATCH).int().tolist() == [
        [0, 1, 1, 0], [1, 1, 1, 1], [1, 1, 1, 1], [0, 1, 1, 0]]
    # Touching a patch along its edge is no overlap: the square [4, 8]^2 marks exactly one patch.
    square = convex_hull(torch.tensor([[4.0, 4.0], [8.0, 4.0], [8.0, 8.0], [4.0, 8.0]]))
    assert patches_overlapping(square, GRID, PATCH).int().tolist() == [
        [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]


def test_seg_tokens_show_map_elements_on_the_ground():
    """The camera 2 m above a flat road: the ray through patch (2, 1)'s centre (u, v = 6, 10)
    meets the ground at (10, 2), on a 2 x 2 m element; a 1 m divider cell at (30.5, -0.5) is hit
    by no patch-centre ray but projects to (8.16, 8.66), into patch (2, 2)."""
    layers = np.zeros((1, 16, 32), dtype=bool)  # 1 m cells, x in [0, 32), y in [-8, 8)
    layers[0, 9:11, 9:11] = True  # x in [9, 11), y in [1, 3)
    layers[0, 7, 30] = True  # x in [30, 31), y in [-1, 0)
    truth = Truth(torch.zeros(0, 9), layers, (0.0, -8.0, 1.0))
    lidar_to_ego = torch.eye(4, dtype=torch.float64)
    lidar_to_ego[2, 3] = 2.0  # the sensor 2 m above the ego frame's ground
    got = map_tokens(truth, lidar_to_ego, K[None], torch.eye(3)[None], CAM_TO_LIDAR[None], GRID, PATCH)
    assert got[0].reshape(4, 4).int().tolist() == [[0, 0, 0, 0], [0, 0, 0, 0], [0, 1, 1, 0], [0, 0, 0, 0]]
    # Without map layers no token shows an element.
    assert not map_tokens(Truth(torch.zeros(0, 9), None), lidar_to_ego, K[None], torch.eye(3)[None], CAM_TO_LIDAR[None],
                          GRID, PATCH).any()


@pytest.mark.parametrize("task", ["det", "seg"])
def test_object_tokens_kept_counts_the_kept_share_of_object_tokens(task):
    from _model_fixtures import TINY, synthetic_sample

    from mjpbench.evaluation import evaluate_model
    from mjpbench.model.batch import collate
    from mjpbench.model.mjp_model import KeepMasks, MJPModel
    from mjpbench.object_tokens import object_token_mask
    from mjpbench.object_voxels import build_truth, cloud_key

    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = MJPModel(TINY, task).eval()
    samples = [synthetic_sample(0)]
    assert evaluate_model(model, samples, mode="off").drop["object_tokens_kept"] == 1.0
    batch = collate(samples, TINY, with_targets=False)
    truth = build_truth(samples, model.cfg.point_range)
    backbone = model.camera_backbone
    vital = object_token_mask(task, [truth[cloud_key(batch.points[0])]], batch.intrinsics, batch.img_aug,
                              batch.camera_to_lidar, backbone.token_grid, backbone.patch_size, batch.lidar_to_ego)
    n_tok = backbone.num_tokens
    assert 0 < int(vital.sum()) < vital.numel()
    alternate = (torch.arange(6 * n_tok) % 2 == 0).reshape(1, 6, n_tok)
    n_vox = len(model.voxelize(batch))
    model.keep_policy = lambda b, v, r: KeepMasks(voxels=torch.ones(n_vox, dtype=torch.bool), tokens=alternate)
    got = evaluate_model(model, samples, ratio=0.5, mode="hard").drop["object_tokens_kept"]
    assert got == int((vital & alternate).sum()) / int(vital.sum())
    assert not math.isnan(got)
