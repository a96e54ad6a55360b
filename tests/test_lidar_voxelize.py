"""Hard voxelization and the mean VFE: exact values on hand-built clouds, a loop reference, the real sample."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from mjpbench.errors import InputError
from mjpbench.model.lidar import MeanVFE, Voxels, grid_shape, voxelize
from mjpbench.presets import PAPER, SMALL


SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"

# 2 x 2 x 2 grid of 0.5 m voxels over [0, 1)^3; every coordinate below is exact in float32.
UNIT_RANGE = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
HALF = (0.5, 0.5, 0.5)


def _cloud(rows: list[list[float]]) -> torch.Tensor:
    """Points (N, 5): x, y, z plus intensity = row number and a constant fifth column."""
    return torch.tensor([r + [float(i), 7.0] for i, r in enumerate(rows)], dtype=torch.float32)


def reference_voxelize(points: list[torch.Tensor], point_range, voxel_size, max_points: int, max_voxels=None):
    """mmcv's hard voxelization written as its CPU loop: one point at a time."""
    nz, ny, nx = grid_shape(point_range, voxel_size)
    coords, feats, p2v = [], [], []
    for b, cloud in enumerate(points):
        seen: dict[tuple[int, int, int], int] = {}
        first_of_sample = len(coords)
        for p in cloud.tolist():
            f32 = np.float32
            c = [math.floor(f32(f32(p[a]) - f32(point_range[a])) / f32(voxel_size[a])) for a in range(3)]
            if not (0 <= c[0] < nx and 0 <= c[1] < ny and 0 <= c[2] < nz):
                p2v.append(-1)
                continue
            key = (c[2], c[1], c[0])
            if key not in seen:
                if max_voxels is not None and len(coords) - first_of_sample >= max_voxels:
                    p2v.append(-1)
                    continue
                seen[key] = len(coords)
                coords.append([b, *key])
                feats.append([])
            v = seen[key]
            if len(feats[v]) < max_points:
                feats[v].append(p)
                p2v.append(v)
            else:
                p2v.append(-1)
    return coords, feats, p2v


def test_hand_built_cloud_exact_voxels():
    pts = _cloud(
        [
            [0.25, 0.25, 0.25],  # voxel (z0, y0, x0) -- first voxel
            [0.75, 0.25, 0.25],  # (0, 0, 1)
            [0.0, 0.375, 0.375],  # (0, 0, 0): x exactly on the lower bound is inside
            [1.0, 0.25, 0.25],  # x exactly on the upper bound: outside
            [-0.125, 0.25, 0.25],  # below the range
            [0.25, 0.75, 0.625],  # (1, 1, 0)
            [0.125, 0.125, 0.125],  # (0, 0, 0) again: third point, beyond max_points = 2
        ]
    )
    v = voxelize([pts], UNIT_RANGE, HALF, max_points=2)
    assert v.spatial_shape == (2, 2, 2)
    assert v.batch_size == 1
    assert v.coords.dtype == torch.int64
    assert v.coords.tolist() == [[0, 0, 0, 0], [0, 0, 0, 1], [0, 1, 1, 0]]
    assert v.num_points.tolist() == [2, 1, 1]
    assert v.point_to_voxel.tolist() == [0, 1, 0, -1, -1, 2, -1]
    assert v.features.shape == (3, 2, 5)
    # First max_points points in input order; padding rows are zero.
    assert torch.equal(v.features[0], pts[[0, 2]])
    assert torch.equal(v.features[1, 0], pts[1])
    assert torch.equal(v.features[1, 1], torch.zeros(5))
    assert torch.equal(v.features[2, 0], pts[5])
    assert v.num_kept_points == 4


def test_batch_voxels_are_grouped_by_sample_and_indexed_globally():
    a = _cloud([[0.75, 0.75, 0.75], [0.25, 0.25, 0.25]])
    b = _cloud([[0.25, 0.25, 0.25], [5.0, 0.0, 0.0], [0.25, 0.25, 0.75]])
    v = voxelize([a, b], UNIT_RANGE, HALF, max_points=4)
    assert v.batch_size == 2
    assert v.coords.tolist() == [[0, 1, 1, 1], [0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0]]
    assert v.point_to_voxel.tolist() == [0, 1, 2, -1, 3]


def test_max_voxels_keeps_the_first_voxels_of_each_sample():
    a = _cloud([[0.25, 0.25, 0.25], [0.75, 0.25, 0.25], [0.25, 0.75, 0.25]])
    b = _cloud([[0.75, 0.75, 0.75], [0.25, 0.25, 0.25]])
    v = voxelize([a, b], UNIT_RANGE, HALF, max_points=4, max_voxels=2)
    assert v.coords.tolist() == [[0, 0, 0, 0], [0, 0, 0, 1], [1, 1, 1, 1], [1, 0, 0, 0]]
    assert v.point_to_voxel.tolist() == [0, 1, -1, 2, 3]


def test_matches_loop_reference_on_random_clouds():
    gen = torch.Generator().manual_seed(3)
    point_range = (-2.0, -2.0, -1.0, 2.0, 2.0, 1.0)
    voxel_size = (0.4, 0.4, 0.5)
    # Few cells for many points, so voxels overflow max_points; some points fall outside.
    clouds = [torch.rand(400, 5, generator=gen) * 5.0 - 2.5 for _ in range(2)]
    for max_voxels in (None, 40):
        v = voxelize(clouds, point_range, voxel_size, max_points=3, max_voxels=max_voxels)
        coords, feats, p2v = reference_voxelize(clouds, point_range, voxel_size, 3, max_voxels)
        assert v.coords.tolist() == coords
        assert v.num_points.tolist() == [len(f) for f in feats]
        assert v.point_to_voxel.tolist() == p2v
        for i, rows in enumerate(feats):
            assert torch.equal(v.features[i, : len(rows)], torch.tensor(rows))
            assert not v.features[i, len(rows) :].any()


def test_select_drops_voxels_and_their_points():
    pts = _cloud([[0.25, 0.25, 0.25], [0.75, 0.25, 0.25], [0.25, 0.375, 0.25], [0.25, 0.75, 0.75]])
    v = voxelize([pts], UNIT_RANGE, HALF, max_points=4)
    assert v.point_to_voxel.tolist() == [0, 1, 0, 2]
    kept = v.select(torch.tensor([False, True, True]))
    assert len(kept) == 2
    assert kept.coords.tolist() == v.coords[1:].tolist()
    assert torch.equal(kept.features, v.features[1:])
    assert kept.num_points.tolist() == [1, 1]
    assert kept.point_to_voxel.tolist() == [-1, 0, -1, 1]
    assert kept.num_kept_points == 2
    with pytest.raises(ValueError, match="bool"):
        v.select(torch.tensor([1, 0, 1]))


def test_empty_and_fully_outside_clouds():
    v = voxelize([torch.zeros(0, 5), torch.full((3, 5), 9.0)], UNIT_RANGE, HALF, max_points=2)
    assert len(v) == 0
    assert v.features.shape == (0, 2, 5)
    assert v.point_to_voxel.tolist() == [-1, -1, -1]


def test_grid_shapes_of_the_presets():
    assert grid_shape(PAPER.model.point_range, PAPER.model.voxel_size) == (80, 1024, 1024)
    assert grid_shape(SMALL.model.point_range, SMALL.model.voxel_size) == (40, 512, 512)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_points": 0}, "max_points"),
        ({"voxel_size": (0.1, -0.1, 0.2)}, "voxel_size"),
        ({"voxel_size": (0.1, 0.2)}, "voxel_size"),
        ({"point_range": (1.0, 0.0, 0.0, 0.0, 1.0, 1.0)}, "point_range"),
        ({"max_voxels": 0}, "max_voxels"),
    ],
)
def test_bad_settings_raise_input_error_naming_the_field(kwargs, field):
    args = {"point_range": UNIT_RANGE, "voxel_size": HALF, "max_points": 2} | kwargs
    with pytest.raises(InputError, match=f"^{field}:"):
        voxelize([torch.zeros(1, 5)], **args)


def test_bad_points_raise_input_error():
    with pytest.raises(InputError, match="^points:"):
        voxelize([torch.zeros(4, 2)], UNIT_RANGE, HALF, max_points=2)
    with pytest.raises(InputError, match="^points:"):
        voxelize([], UNIT_RANGE, HALF, max_points=2)


def test_mean_vfe_averages_stored_points_and_applies_keep_weight():
    pts = _cloud([[0.25, 0.25, 0.25], [0.125, 0.375, 0.25], [0.75, 0.25, 0.25]])
    v = voxelize([pts], UNIT_RANGE, HALF, max_points=4)
    sparse = MeanVFE()(v)
    expected0 = (pts[0] + pts[1]) / 2
    assert torch.allclose(sparse.features[0], expected0)
    assert torch.equal(sparse.features[1], pts[2])
    assert sparse.weight is None
    assert sparse.coords is v.coords and sparse.spatial_shape == (2, 2, 2)
    soft = MeanVFE()(v, keep_weight=torch.tensor([1.0, 0.0]))
    assert torch.allclose(soft.features[0], expected0)
    assert torch.equal(soft.features[1], torch.zeros(5))
    assert soft.weight.tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="keep_weight"):
        MeanVFE()(v, keep_weight=torch.ones(3))


def _real_points() -> torch.Tensor:
    files = sorted((SAMPLE / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))
    if not files:
        pytest.skip(f"real nuScenes sample not found at {SAMPLE}")
    return torch.from_numpy(np.fromfile(files[0], dtype=np.float32).reshape(-1, 5))


def test_real_sample_voxel_counts():
    pts = _real_points()
    assert pts.shape == (34688, 5)
    cfg = PAPER.model
    v = voxelize([pts], cfg.point_range, cfg.voxel_size, cfg.max_points_per_voxel)
    # 16,965 with mmcv's float32 arithmetic; DESIGN.md's 16,964 comes from float64, where one
    # point on a cell boundary lands in a neighbouring (already occupied) voxel.
    assert len(v) == 16965
    inside = int(((pts[:, :3] >= -51.2) & (pts[:, :3] < torch.tensor([51.2, 51.2, 8.0]))).all(1).sum())
    assert inside == 33922
    # Every voxel stores min(points in it, 10); the stored points are exactly the mapped ones.
    assert int(v.num_points.sum()) == v.num_kept_points
    assert int(v.num_points.max()) == 10
    assert torch.equal(torch.bincount(v.point_to_voxel[v.point_to_voxel >= 0], minlength=len(v)), v.num_points)
