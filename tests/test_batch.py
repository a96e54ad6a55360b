"""`collate`: image augmentation matrix, normalisation, calibration, targets and map raster."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mjpbench.data.classes import CAMERAS, IGNORED_CLASS, MAP_LAYERS
from mjpbench.data.sample import Boxes, CameraView, MapRaster, Sample
from mjpbench.errors import InputError
from mjpbench.model.batch import IMAGENET_MEAN, IMAGENET_STD, collate, image_aug_matrix, rasterize_map
from mjpbench.presets import SMALL


def _sample(native=(320, 180), with_map=True) -> Sample:
    w, h = native
    cams = []
    for k, name in enumerate(CAMERAS):
        img = np.zeros((h, w, 3), dtype=np.uint8)
        img[:, :, 0] = 255  # pure red, so normalised values are known exactly
        l2c = np.eye(4)
        l2c[:3, 3] = (k, 2.0 * k, -1.0)
        intr = np.array([[100.0 + k, 0, w / 2], [0, 100.0 + k, h / 2], [0, 0, 1]])
        cams.append(CameraView(name, img, intr, l2c, np.eye(4), np.eye(4)))
    boxes = Boxes(
        center=np.array([[10.0, -5.0, 0.5], [0.0, 0.0, 0.0], [60.0, 0.0, 0.0], [-3.0, 4.0, 1.0]]),
        size=np.array([[2.0, 4.5, 1.6], [1, 1, 1], [1, 1, 1], [0.6, 0.7, 1.8]]),
        yaw=np.array([0.3, 0.0, 0.0, -1.0]),
        velocity=np.array([[1.0, 2.0], [0, 0], [0, 0], [np.nan, np.nan]]),
        names=["car", IGNORED_CLASS, "truck", "pedestrian"],
        attributes=["vehicle.moving", "", "vehicle.parked", "pedestrian.standing"],
        num_pts=np.array([10, 1, 1, 5]),
    )
    bev = None
    if with_map:
        layers = np.zeros((len(MAP_LAYERS), 512, 512), dtype=bool)
        layers[0, :256, :] = True  # drivable area: y < 0
        layers[5, :, 302] = True  # a one-cell-wide divider column covering x in [9.2, 9.4)
        bev = MapRaster(layers, x_min=-51.2, y_min=-51.2, resolution=0.2)
    pts = np.arange(20, dtype=np.float32).reshape(4, 5)
    return Sample("tok", cams, pts, np.eye(4), np.eye(4), boxes, bev)


def test_image_aug_matrix_resizes_to_width_and_crops_the_top():
    aug = image_aug_matrix((1600, 900), (1408, 512))
    # 900 * 0.88 = 792 rows after the resize; the top 280 are cut.
    np.testing.assert_allclose(aug, [[0.88, 0, 0], [0, 0.88, -280.0], [0, 0, 1]])
    bottom_right = aug @ np.array([1600.0, 900.0, 1.0])
    np.testing.assert_allclose(bottom_right, [1408, 512, 1])


def test_image_too_short_for_the_input_is_an_input_error():
    with pytest.raises(InputError, match="input_size"):
        image_aug_matrix((1600, 200), (1408, 512))


def test_collate_shapes_normalisation_and_calibration():
    s = _sample()
    batch = collate([s, s], SMALL)
    assert batch.images.shape == (2, 6, 3, 96, 256)
    red = torch.tensor([(1 - IMAGENET_MEAN[0]) / IMAGENET_STD[0], -IMAGENET_MEAN[1] / IMAGENET_STD[1]])
    torch.testing.assert_close(batch.images[1, 3, :2, 50, 100], red)
    torch.testing.assert_close(batch.intrinsics[0, 2], torch.tensor(s.cameras[2].intrinsic, dtype=torch.float32))
    # camera_to_lidar inverts lidar_to_camera
    prod = batch.camera_to_lidar[0, 4] @ torch.tensor(s.cameras[4].lidar_to_camera, dtype=torch.float32)
    torch.testing.assert_close(prod, torch.eye(4))
    # 320x180 -> 256x144, crop 48 from the top
    torch.testing.assert_close(batch.img_aug[0, 0], torch.tensor([[0.8, 0, 0], [0, 0.8, -48.0], [0, 0, 1]]))
    assert torch.equal(batch.points[0], torch.from_numpy(s.points))


def test_targets_drop_ignored_and_out_of_range_and_zero_nan_velocity():
    batch = collate([_sample()], SMALL)
    boxes, labels, valid = batch.gt_boxes[0], batch.gt_labels[0], batch.gt_velocity_valid[0]
    assert labels.tolist() == [0, 8]  # car, pedestrian; ignored and the truck at x=60 dropped
    torch.testing.assert_close(boxes[0], torch.tensor([10.0, -5.0, 0.5, 2.0, 4.5, 1.6, 0.3, 1.0, 2.0]))
    torch.testing.assert_close(boxes[1, 7:], torch.zeros(2))
    assert valid.tolist() == [True, False]


def test_map_raster_sampled_at_seg_cell_centres():
    s = _sample()
    # small preset seg grid: +-51.2 m at 0.8 m -> 128 x 128
    grid = rasterize_map(s.bev_map, 51.2, 0.8)
    assert grid.shape == (6, 128, 128)
    assert grid[0, :64].min() == 1 and grid[0, 64:].max() == 0
    # seg cell centres are -50.8 + 0.8 j: only j = 75 (centre 9.2 m) falls in the divider's raster column
    cols = torch.nonzero(grid[5].sum(0)).flatten().tolist()
    assert cols == [75]
    assert grid[5, :, 75].min() == 1
    # a grid larger than the raster is zero outside it
    big = rasterize_map(s.bev_map, 60.0, 1.0)
    # centres -59.5 + j: inside the raster for 9 <= j <= 110; drivable (y < 0) for rows 9..59
    assert big[0, :, :9].max() == 0 and big[0, :, 111:].max() == 0
    assert big[0, 9:60, 9:111].min() == 1 and big[0, 60:].max() == 0


def test_collate_without_map_leaves_bev_map_none_and_to_moves_tensors():
    batch = collate([_sample(with_map=False)], SMALL)
    assert batch.bev_map is None
    moved = batch.to("cpu")
    assert torch.equal(moved.gt_boxes[0], batch.gt_boxes[0]) and moved.images.device.type == "cpu"
    assert moved.tokens == ("tok",)
