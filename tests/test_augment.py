"""Training-time aids: a global transform keeps points in their boxes, pixels under their points
and map cells under their positions; CBGS balances classes; exact hand-built cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _model_fixtures import synthetic_sample

from mjpbench.data.augment import GlobalAugment, class_balanced_indices, draw_transform, transform_sample
from mjpbench.model.batch import rasterize_map


def _similarity(angle: float, scale: float, mirror_x: bool) -> np.ndarray:
    a = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    a[:3, :3] = scale * np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([-1.0 if mirror_x else 1.0, 1.0, 1.0])
    return a


def _inside(points: np.ndarray, boxes) -> np.ndarray:
    """(P, M) whether each point lies in each box (yaw-aligned test)."""
    d = points[:, None, :3] - boxes.center[None]
    c, s = np.cos(boxes.yaw)[None], np.sin(boxes.yaw)[None]
    along = d[..., 0] * c + d[..., 1] * s
    across = -d[..., 0] * s + d[..., 1] * c
    return (np.abs(along) <= boxes.size[None, :, 1] / 2) & (np.abs(across) <= boxes.size[None, :, 0] / 2) & (
        np.abs(d[..., 2]) <= boxes.size[None, :, 2] / 2)


@pytest.mark.parametrize("angle, scale, mirror", [(0.3, 1.07, False), (-0.39, 0.92, True), (math.pi, 1.0, True)])
def test_points_stay_in_their_boxes_and_under_their_pixels(angle: float, scale: float, mirror: bool) -> None:
    sample = synthetic_sample(0)
    a = _similarity(angle, scale, mirror)
    moved = transform_sample(sample, a)
    inside = _inside(sample.points.astype(np.float64), sample.boxes)
    assert inside.any()
    # float32 points: allow the boundary cases to differ, not more
    assert (_inside(moved.points.astype(np.float64), moved.boxes) == inside).mean() > 0.999
    assert np.allclose(moved.boxes.size, sample.boxes.size * scale)
    cam, cam_moved = sample.cameras[0], moved.cameras[0]
    pts = np.c_[sample.points[:, :3].astype(np.float64), np.ones(len(sample.points))]
    pts_moved = np.c_[moved.points[:, :3].astype(np.float64), np.ones(len(sample.points))]
    before = pts @ cam.lidar_to_image.T
    after = pts_moved @ cam_moved.lidar_to_image.T
    front = before[:, 2] > 1.0
    assert np.allclose(after[front, :2] / after[front, 2:3], before[front, :2] / before[front, 2:3], atol=1e-2)
    # the ego frame is where it was
    assert np.allclose(pts_moved[:, :3] @ moved.lidar_to_ego[:3, :3].T + moved.lidar_to_ego[:3, 3],
                       pts[:, :3] @ sample.lidar_to_ego[:3, :3].T + sample.lidar_to_ego[:3, 3], atol=1e-3)


def test_heading_and_velocity_follow_a_mirror_and_a_rotation_exactly() -> None:
    sample = synthetic_sample(1)
    boxes = sample.boxes
    mirrored = transform_sample(sample, _similarity(0.0, 1.0, True)).boxes  # x -> -x
    assert np.allclose(np.cos(mirrored.yaw), -np.cos(boxes.yaw)) and np.allclose(np.sin(mirrored.yaw), np.sin(boxes.yaw))
    known = ~np.isnan(boxes.velocity[:, 0])
    assert np.allclose(mirrored.velocity[known], boxes.velocity[known] * [-1, 1])
    turned = transform_sample(sample, _similarity(math.pi / 2, 2.0, False)).boxes
    assert np.allclose(np.cos(turned.yaw), -np.sin(boxes.yaw), atol=1e-12)
    assert np.allclose(turned.velocity[known], 2 * np.c_[-boxes.velocity[known, 1], boxes.velocity[known, 0]])
    assert np.isnan(turned.velocity[~known]).all()


def test_the_map_target_moves_with_the_sample() -> None:
    sample = synthetic_sample(2)
    assert sample.bev_map is not None
    # A quarter turn maps the seg grid onto itself: the target is the original turned by 90°.
    moved = transform_sample(sample, _similarity(math.pi / 2, 1.0, False))
    base = rasterize_map(sample.bev_map, 51.2, 1.6).numpy()
    turned = rasterize_map(moved.bev_map, 51.2, 1.6).numpy()
    # cell (i, j) at (x_j, y_i) in the new frame came from (y_i, -x_j): row S-1-j, column i
    assert np.array_equal(turned, np.rot90(base, k=-1, axes=(1, 2)))
    assert base.sum() > 0


def test_drawn_transforms_are_similarities_in_range_and_seeded() -> None:
    aug = GlobalAugment()
    mats = [draw_transform(np.random.default_rng(7), aug) for _ in range(2)]
    assert np.array_equal(mats[0], mats[1])
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = draw_transform(rng, aug)
        s = np.cbrt(abs(np.linalg.det(a[:3, :3])))
        assert 0.9 <= s <= 1.1 and a[2, 2] == pytest.approx(s)
        r = a[:3, :3] / s
        assert np.allclose(r @ r.T, np.eye(3))


def test_cbgs_gives_each_class_about_an_equal_share() -> None:
    # 90 samples with cars, 10 with a bicycle (5 of them also with a car)
    sets = [{"car"}] * 85 + [{"car", "bicycle"}] * 5 + [{"bicycle"}] * 5
    idx = class_balanced_indices(sets, np.random.default_rng(0))
    # total (sample, class) pairs = 90 + 10 = 100; each class gets int(n * 0.5 / (n / 100)) = 50 draws
    assert len(idx) == 100
    with_bicycle = sum("bicycle" in sets[i] for i in idx)
    assert with_bicycle >= 50  # the bicycle draws, plus car draws that hold one
    assert idx == class_balanced_indices(sets, np.random.default_rng(0))
    assert class_balanced_indices([set(), set()], np.random.default_rng(0)) == [0, 1]


def test_the_training_stream_draws_every_transform_and_keeps_a_processes_share() -> None:
    from dataclasses import replace

    from mjpbench.presets import TINY
    from mjpbench.train.data_stream import TrainingStream

    data = [synthetic_sample(i) for i in range(3)]
    plain = TrainingStream(data, TINY.train, "det")
    assert plain.samples([2, 0], np.random.default_rng(0)) == [data[2], data[0]]
    assert plain.epoch(np.random.default_rng(1)) == np.random.default_rng(1).permutation(3).tolist()
    aided = TrainingStream(data, replace(TINY.train, augment=True, class_balanced=True), "det")
    whole = aided.samples([2, 0, 1], np.random.default_rng(5))
    share = aided.samples([2, 0, 1], np.random.default_rng(5), positions=[1, 2])
    assert all(np.array_equal(a.points, b.points) for a, b in zip(whole[1:], share))
    assert not np.array_equal(whole[0].points, data[2].points)
    epoch = aided.epoch(np.random.default_rng(3))
    assert set(epoch) <= {0, 1, 2} and epoch == aided.epoch(np.random.default_rng(3))
    assert TrainingStream(data, replace(TINY.train, class_balanced=True), "seg").class_sets is None


def test_a_scene_dataset_reads_its_class_sets_once(tmp_path) -> None:
    from dataclasses import replace

    from mjpbench.data.dataset import SceneDataset
    from mjpbench.presets import TINY
    from mjpbench.train.data_stream import TrainingStream

    data = SceneDataset.synthetic(TINY, 0, "train", 2, cache_dir=tmp_path)
    expected = [set(data[i].boxes.names) for i in range(2)]
    cfg = replace(TINY.train, class_balanced=True)
    first = TrainingStream(data, cfg, "det").class_sets
    assert first == expected and TrainingStream(data, cfg, "det").class_sets is first
