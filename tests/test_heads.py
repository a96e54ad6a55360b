"""CenterPoint targets, losses, decoding and NMS; the segmentation head and its loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mjpbench.data.classes import DETECTION_CLASSES, MAP_LAYERS
from mjpbench.model.heads.centerpoint import (
    TASK_GROUPS,
    CenterPointHead,
    GridSpec,
    build_targets,
    circle_nms,
    gaussian_radius,
)
from mjpbench.model.heads.det_output import default_attribute, to_ego_records
from mjpbench.model.heads.segmentation import BEVGridTransform, SegmentationHead, sigmoid_focal_loss

GRID = GridSpec.from_range((-51.2, -51.2, -8, 51.2, 51.2, 8), (128, 128))  # 0.8 m cells


def test_gaussian_radius_matches_centerpoint_formula():
    # CenterPoint on a 4.5 x 2 m car at 0.8 m cells: (h, w) = (2.5, 5.625) cells
    r = gaussian_radius(2.0 / 0.8, 4.5 / 0.8, 0.1)
    h, w, o = 2.5, 5.625, 0.1
    b3, c3 = -2 * o * (h + w), (o - 1) * w * h
    r3 = (b3 + math.sqrt(b3 * b3 - 4 * 4 * o * c3)) / 2
    b1, c1 = h + w, w * h * (1 - o) / (1 + o)
    r1 = (b1 + math.sqrt(b1 * b1 - 4 * c1)) / 2
    assert r == pytest.approx(min(r1, r3, (2 * (h + w) + math.sqrt(4 * (h + w) ** 2 - 16 * (1 - o) * w * h)) / 2))


def test_targets_for_a_hand_placed_box():
    # car centre at x = 10.0, y = -5.0: column (10+51.2)/0.8 = 76.5 -> 76, row 57.75 -> 57
    box = torch.tensor([[10.0, -5.0, 0.7, 2.0, 4.5, 1.6, 0.5, 3.0, -1.0]])
    t = build_targets([box], [torch.tensor([0])], GRID, [torch.tensor([True])])
    heat = t.heatmaps[0][0, 0]
    assert heat[57, 76] == 1.0 and heat.eq(1).sum() == 1
    assert heat[57, 78] > 0 and heat[57, 79] == 0  # radius max(2, int(r)) = 2 cells
    assert t.indices[0][0, 0] == 57 * 128 + 76 and t.masks[0][0].sum() == 1
    expected = [0.5, 0.75, 0.7, math.log(2.0), math.log(4.5), math.log(1.6), math.sin(0.5), math.cos(0.5), 3.0, -1.0]
    torch.testing.assert_close(t.boxes[0][0, 0], torch.tensor(expected))
    # other groups are empty; velocity weight 0.2 per the code weights
    assert all(h.sum() == 0 for h in t.heatmaps[1:])
    assert t.weights[0][0, 0, 8:].tolist() == pytest.approx([0.2, 0.2])


def test_unknown_velocity_gets_zero_weight_and_group_channel_is_the_class():
    box = torch.tensor([[0.1, 0.1, 0.0, 0.6, 0.7, 1.8, 0.0, 0.0, 0.0], [20.0, 20.0, 0.0, 0.4, 0.4, 1.0, 0.0, 0.0, 0.0]])
    labels = torch.tensor([DETECTION_CLASSES.index("pedestrian"), DETECTION_CLASSES.index("traffic_cone")])
    t = build_targets([box], [labels], GRID, [torch.tensor([False, True])])
    g = [i for i, grp in enumerate(TASK_GROUPS) if "pedestrian" in grp][0]
    assert t.heatmaps[g][0, 0, 64, 64] == 1 and t.heatmaps[g][0, 1, 89, 89] == 1
    assert t.weights[g][0, 0, 8:].tolist() == [0, 0] and t.weights[g][0, 1, 8:].tolist() == pytest.approx([0.2, 0.2])


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


def _perfect_preds(boxes: torch.Tensor, labels: torch.Tensor, grid: GridSpec) -> list[dict[str, torch.Tensor]]:
    """Raw head maps that encode the targets exactly: heatmap logits 0.99 at peaks, -inf-ish elsewhere."""
    t = build_targets([boxes], [labels], grid)
    preds = []
    for g, group in enumerate(TASK_GROUPS):
        heat = torch.full((1, len(group), grid.height, grid.width), -20.0)
        heat[t.heatmaps[g] == 1] = _logit(0.99)
        maps = torch.zeros(1, 10, grid.height * grid.width)
        for k in range(int(t.masks[g].sum())):
            maps[0, :, t.indices[g][0, k]] = t.boxes[g][0, k]
        maps = maps.view(1, 10, grid.height, grid.width)
        preds.append({"reg": maps[:, 0:2], "height": maps[:, 2:3], "dim": maps[:, 3:6], "rot": maps[:, 6:8], "vel": maps[:, 8:10], "heatmap": heat})
    return preds


def test_decode_of_encoded_targets_recovers_the_boxes():
    boxes = torch.tensor(
        [
            [10.0, -5.0, 0.7, 2.0, 4.5, 1.6, 0.5, 3.0, -1.0],
            [-30.3, 22.1, 1.2, 2.9, 11.0, 3.5, -2.0, 0.0, 0.5],
            [5.5, 5.5, 0.3, 0.6, 0.7, 1.8, 3.0, 0.5, 0.0],
        ]
    )
    labels = torch.tensor([0, 3, 8])  # car, bus, pedestrian
    head = CenterPointHead(16, GRID)
    out = head.decode(_perfect_preds(boxes, labels, GRID))
    got_boxes, scores, got_labels = out[0]
    assert len(got_boxes) == 3
    order = [int(torch.nonzero(got_labels == l)[0]) for l in labels]
    torch.testing.assert_close(got_boxes[order], boxes, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(scores, torch.full((3,), 0.99), atol=1e-5, rtol=0)


def test_score_threshold_drops_weak_peaks():
    boxes = torch.tensor([[10.0, -5.0, 0.7, 2.0, 4.5, 1.6, 0.5, 3.0, -1.0]])
    preds = _perfect_preds(boxes, torch.tensor([0]), GRID)
    preds[0]["heatmap"][preds[0]["heatmap"] > 0] = _logit(0.05)
    assert len(CenterPointHead(16, GRID).decode(preds)[0][0]) == 0


def test_circle_nms_on_overlapping_boxes():
    centers = torch.tensor([[0.0, 0.0], [1.0, 1.0], [1.5, 0.0], [10.0, 0.0], [10.0, 2.5]])
    scores = torch.tensor([0.5, 0.9, 0.4, 0.8, 0.7])
    # radius^2 = 4: box 1 (best) suppresses 0 (d2=2) and 2 (d2=1.25); box 3 keeps, 4 (d2=6.25) keeps
    assert circle_nms(centers, scores, 4.0, 83).tolist() == [1, 3, 4]
    assert circle_nms(centers, scores, 4.0, 2).tolist() == [1, 3]
    assert circle_nms(centers, scores, 0.5, 83).tolist() == [1, 3, 4, 0, 2]


def test_losses_are_finite_positive_and_lower_for_perfect_predictions():
    boxes = torch.tensor([[10.0, -5.0, 0.7, 2.0, 4.5, 1.6, 0.5, 3.0, -1.0], [5.5, 5.5, 0.3, 0.6, 0.7, 1.8, 3.0, 0.5, 0.0]])
    labels = torch.tensor([0, 8])
    grid = GridSpec.from_range((-51.2, -51.2, -8, 51.2, 51.2, 8), (32, 32))
    torch.manual_seed(0)
    head = CenterPointHead(8, grid)
    preds = head(torch.randn(2, 8, 32, 32))
    losses = head.loss(preds, [boxes, boxes[:0]], [labels, labels[:0]])
    assert torch.isfinite(losses["loss"]) and losses["loss"] > 0
    losses["loss"].backward()
    assert head.shared[0].weight.grad.abs().sum() > 0
    perfect = head.loss(_perfect_preds(boxes, labels, grid), [boxes], [labels])
    assert perfect["bbox_0"] < 1e-6 and perfect["loss"] < losses["loss"]


def test_ego_records_rotate_position_heading_velocity_and_pick_attributes():
    l2e = np.eye(4)
    l2e[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # LiDAR rotated +90 deg about z in ego
    l2e[:3, 3] = [1.0, 0.0, 1.8]
    boxes = torch.tensor([[2.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 1.0, 0.0]])
    rec = to_ego_records(boxes, torch.tensor([0.7]), torch.tensor([0]), l2e, "s")[0]
    assert rec["translation"] == pytest.approx((1.0, 2.0, 1.8))
    assert rec["velocity"] == pytest.approx((0.0, 1.0), abs=1e-12)
    assert rec["rotation"] == pytest.approx((math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)))
    assert rec["detection_name"] == "car" and rec["attribute_name"] == "vehicle.moving"
    assert default_attribute("car", (0.1, 0.0)) == "vehicle.parked"
    assert default_attribute("pedestrian", (0.0, 0.0)) == "pedestrian.standing"
    assert default_attribute("bus", (0.0, 0.0)) == "vehicle.stopped"
    assert default_attribute("bicycle", (1.0, 0.0)) == "cycle.with_rider"
    assert default_attribute("barrier", (1.0, 0.0)) == ""


def test_grid_transform_samples_cell_centres():
    # input: 4x4 cells of 1 m over [-2, 2)^2 whose value is the x of the cell centre
    x = torch.tensor([-1.5, -0.5, 0.5, 1.5]).expand(1, 1, 4, 4).clone()
    t = BEVGridTransform((-2, -2, 2, 2), 1.0, 0.5)  # output centres -0.75, -0.25, 0.25, 0.75
    out = t(x)
    assert out.shape == (1, 1, 4, 4)
    torch.testing.assert_close(out[0, 0, 0], torch.tensor([-0.75, -0.25, 0.25, 0.75]))
    # and y runs along rows
    out_y = t(x.transpose(2, 3).contiguous())
    torch.testing.assert_close(out_y[0, 0, :, 0], torch.tensor([-0.75, -0.25, 0.25, 0.75]))


def test_seg_head_shapes_and_focal_loss():
    head = SegmentationHead(8, (-51.2, -51.2, 51.2, 51.2), 50.0, 0.5)
    logits = head(torch.randn(1, 8, 16, 16))
    assert logits.shape == (1, len(MAP_LAYERS), 200, 200)
    target = (torch.rand_like(logits) > 0.5).float()
    losses = head.loss(logits, target)
    assert torch.isfinite(losses["loss"]) and losses["loss"] > 0 and len(losses) == len(MAP_LAYERS) + 1
    # hand value: logit 0, target 1 -> 0.25 * ln 2 * 0.5^2
    assert sigmoid_focal_loss(torch.zeros(1), torch.ones(1)).item() == pytest.approx(0.25 * math.log(2) * 0.25)
