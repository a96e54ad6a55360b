"""Which camera tokens look at what the task is about, and the share of them pruning kept
(`object_tokens_kept`, the camera side of `object_voxels_kept`).

A token (patch) of one camera is an *object token* of a sample when:

* det: its viewing frustum meets a ground-truth box. The frustum of a patch is the pyramid of
  rays from the camera centre through the patch's pixel square, so it meets a box exactly when
  the patch square and the box's image overlap. The box's image is computed exactly: the box
  (a convex solid) is clipped at the near plane z_cam = `NEAR` (the part behind the camera is cut
  off by the 12 edges' crossings, so a box beside or around the camera is handled too), its
  remaining vertices are projected and their convex hull is the image; a patch counts when the
  hull and the patch square share interior (separating-axis test; touching along an edge or a
  corner does not count). Nothing is sampled, and no far limit applies (`box_targets` already
  keeps only boxes inside the point range). Occlusion is ignored: a box hidden behind another
  still makes its patches object tokens, as a box's voxels count whether or not they are seen.
* seg: it shows a map element. Map elements are painted on the road, so a patch shows one when
  a point of the road it looks at lies on a map layer. Sampled, not exact: the point where the
  ray through the patch centre meets the ground, and the centre of every map-raster cell on a
  layer, placed on the ground and projected (so an element thinner than a patch, such as a
  divider, still marks the patches it crosses). The ground is the ego frame's z = 0 plane
  (nuScenes' ego frame sits on the road; our world is flat), carried into the LiDAR frame with
  the sample's `lidar_to_ego`. Occlusion is ignored here too. (A token's LSS frustum would not
  do: along its whole depth range nearly every ray passes over some map element in BEV, so
  every token would count and the figure would be 1 - r for any rule.)

Margins (det only) are 0 by default, as for object voxels. `object_tokens_kept` is then, over the
evaluated samples, kept object tokens / object tokens (1.0 when nothing is pruned or no token is
an object token); random token pruning keeps 1 - r of them in expectation.

Example (one camera at the origin looking along +x, a 2 m cube 10 m ahead):
    >>> import math, torch
    >>> k = torch.tensor([[10.0, 0, 8], [0, 10.0, 8], [0, 0, 1]])
    >>> cam_to_lidar = torch.tensor([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
    >>> box = torch.tensor([[10.0, 0, 0, 2, 2, 2, 0, 0, 0]])
    >>> box_tokens(box, k[None], torch.eye(3)[None], cam_to_lidar[None], (4, 4), 4).int()[0].reshape(4, 4).tolist()
    [[0, 0, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 0]]
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import Tensor

from mjpbench.model.camera.frustum import token_frustum_points
from mjpbench.object_voxels import Truth, points_on_map

# Near plane (metres along the camera axis) at which a box is clipped before projecting.
NEAR = 0.1
# The 12 edges of a box, as pairs of `box_corners` indices (corners differ in one sign).
_EDGES: tuple[tuple[int, int], ...] = tuple(
    (a, b) for a, b in itertools.combinations(range(8), 2) if bin(a ^ b).count("1") == 1
)


def box_corners(boxes: Tensor, margin: float) -> Tensor:
    """(M, 8, 3) corners of the boxes (x, y, z, w, l, h, yaw, ...) grown by `margin`; corner
    k has sign bits (x, y, z) = (k >> 2, k >> 1, k) & 1 in the box frame."""
    signs = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=boxes.dtype)
    half = torch.stack([boxes[:, 4] / 2 + margin, boxes[:, 3] / 2 + margin, boxes[:, 5] / 2 + margin], 1)
    local = signs[None] * half[:, None]
    cos, sin = torch.cos(boxes[:, 6])[:, None], torch.sin(boxes[:, 6])[:, None]
    x = local[..., 0] * cos - local[..., 1] * sin
    y = local[..., 0] * sin + local[..., 1] * cos
    return torch.stack([x, y, local[..., 2]], -1) + boxes[:, None, :3]


def lidar_to_camera(points: Tensor, camera_to_lidar: Tensor) -> Tensor:
    """LiDAR-frame points (..., 3) -> camera-frame points (..., 3), float64."""
    lidar_to_cam = torch.linalg.inv(camera_to_lidar.to(torch.float64))
    return points.to(torch.float64) @ lidar_to_cam[:3, :3].T + lidar_to_cam[:3, 3]


def camera_to_pixels(cam: Tensor, intrinsics: Tensor, img_aug: Tensor) -> Tensor:
    """Camera-frame points (..., 3) with z > 0 -> input-image pixels (..., 2)."""
    uv1 = cam @ intrinsics.to(torch.float64).T
    uv1 = uv1 / uv1[..., 2:3].clamp(min=1e-6)
    pix = uv1 @ img_aug.to(torch.float64).T
    return pix[..., :2] / pix[..., 2:3]


def project(points: Tensor, intrinsics: Tensor, img_aug: Tensor, camera_to_lidar: Tensor) -> tuple[Tensor, Tensor]:
    """LiDAR-frame points (..., 3) -> input-image pixels (..., 2) and camera depth (...)."""
    cam = lidar_to_camera(points, camera_to_lidar)
    return camera_to_pixels(cam, intrinsics, img_aug), cam[..., 2]


def clipped_box_vertices(corners_cam: Tensor, near: float = NEAR) -> Tensor:
    """(K, 3) vertices of a box (8 camera-frame corners) clipped to z >= `near`: the corners in
    front and the points where edges cross the near plane; (0, 3) when the box is all behind."""
    z = corners_cam[:, 2]
    points = [corners_cam[z >= near]]
    for a, b in _EDGES:
        za, zb = float(z[a]), float(z[b])
        if (za < near) != (zb < near):
            t = (near - za) / (zb - za)
            points.append((corners_cam[a] + t * (corners_cam[b] - corners_cam[a]))[None])
    return torch.cat(points, 0)


def convex_hull(points: Tensor) -> Tensor:
    """(H, 2) convex hull of (K, 2) points, counter-clockwise, no repeated or collinear vertices
    (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points.tolist()})
    if len(pts) <= 2:
        return torch.tensor(pts, dtype=torch.float64).reshape(-1, 2)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return torch.tensor(lower[:-1] + upper[:-1], dtype=torch.float64)


def patches_overlapping(polygon: Tensor, token_grid: tuple[int, int], patch_size: int) -> Tensor:
    """(fH, fW) bool: the patch square [j p, (j+1) p) x [i p, (i+1) p) and the convex `polygon`
    (H, 2, counter-clockwise, in pixels) share interior (separating-axis theorem)."""
    f_h, f_w = token_grid
    p = float(patch_size)
    x0 = torch.arange(f_w, dtype=torch.float64)[None, :] * p
    y0 = torch.arange(f_h, dtype=torch.float64)[:, None] * p
    if polygon.shape[0] < 3:  # a degenerate image (a point or a segment) has no interior
        return torch.zeros(f_h, f_w, dtype=torch.bool)
    lo, hi = polygon.min(0).values, polygon.max(0).values
    # Axes of the squares: the polygon's bounding box must overlap the square's interior.
    out = (lo[0] < x0 + p) & (hi[0] > x0) & (lo[1] < y0 + p) & (hi[1] > y0)
    if not bool(out.any()):
        return out
    # Axes of the polygon: each edge's outward normal n; the square is outside the polygon when
    # even its corner deepest along -n lies on or beyond the edge.
    for a, b in zip(polygon, polygon.roll(-1, 0)):
        nx, ny = float(b[1] - a[1]), float(a[0] - b[0])  # outward for a counter-clockwise polygon
        deepest_x = x0 + (p if nx < 0 else 0.0)
        deepest_y = y0 + (p if ny < 0 else 0.0)
        out &= nx * (deepest_x - float(a[0])) + ny * (deepest_y - float(a[1])) < 0
    return out


def tokens_of_each_box(
    boxes: Tensor,
    intrinsics: Tensor,
    img_aug: Tensor,
    camera_to_lidar: Tensor,
    token_grid: tuple[int, int],
    patch_size: int,
    margin: float = 0.0,
) -> Tensor:
    """(M, N, T) bool for one sample's N cameras: the token's frustum meets box m of the (M, 9)
    boxes (LiDAR frame) grown by `margin`. Calibration tensors are (N, ...)."""
    f_h, f_w = token_grid
    n_cam = intrinsics.shape[0]
    out = torch.zeros(boxes.shape[0], n_cam, f_h, f_w, dtype=torch.bool)
    if boxes.numel() == 0:
        return out.reshape(boxes.shape[0], n_cam, f_h * f_w)
    corners = box_corners(boxes.detach().cpu().to(torch.float64), margin)
    for c in range(n_cam):
        intr, aug, c2l = intrinsics[c].cpu(), img_aug[c].cpu(), camera_to_lidar[c].cpu()
        cam = lidar_to_camera(corners, c2l)  # (M, 8, 3)
        for k in torch.nonzero((cam[:, :, 2] >= NEAR).any(1)).squeeze(1).tolist():
            vertices = clipped_box_vertices(cam[k])
            hull = convex_hull(camera_to_pixels(vertices, intr, aug))
            out[k, c] = patches_overlapping(hull, token_grid, patch_size)
    return out.reshape(boxes.shape[0], n_cam, f_h * f_w)


def box_tokens(
    boxes: Tensor,
    intrinsics: Tensor,
    img_aug: Tensor,
    camera_to_lidar: Tensor,
    token_grid: tuple[int, int],
    patch_size: int,
    margin: float = 0.0,
) -> Tensor:
    """(N, T) bool for one sample's N cameras: the token's frustum meets one of the (M, 9) boxes
    (LiDAR frame) grown by `margin` (module docstring, det; `tokens_of_each_box`, any box; none
    where there are no boxes)."""
    return tokens_of_each_box(boxes, intrinsics, img_aug, camera_to_lidar, token_grid, patch_size, margin).any(0)


def ground_plane(lidar_to_ego: Tensor) -> tuple[Tensor, float]:
    """(n (3,), d): a LiDAR-frame point p is on the ground (ego z = 0) when n . p + d = 0."""
    m = lidar_to_ego.detach().cpu().to(torch.float64)
    return m[2, :3], float(m[2, 3])


def map_tokens(
    truth: Truth,
    lidar_to_ego: Tensor,
    intrinsics: Tensor,
    img_aug: Tensor,
    camera_to_lidar: Tensor,
    token_grid: tuple[int, int],
    patch_size: int,
) -> Tensor:
    """(N, T) bool for one sample's N cameras: the patch shows a map element (module docstring,
    seg). Calibration tensors are (N, ...), `lidar_to_ego` (4, 4)."""
    f_h, f_w = token_grid
    n_cam = intrinsics.shape[0]
    out = torch.zeros(n_cam, f_h, f_w, dtype=torch.bool)
    if truth.map_layers is None:
        return out.reshape(n_cam, f_h * f_w)
    normal, offset = ground_plane(lidar_to_ego)
    # Map-cell centres on a layer, lifted onto the ground plane.
    x_min, y_min, res = truth.map_origin
    rows, cols = torch.from_numpy(truth.map_layers.any(axis=0)).nonzero(as_tuple=True)
    x = x_min + (cols.to(torch.float64) + 0.5) * res
    y = y_min + (rows.to(torch.float64) + 0.5) * res
    z = -(normal[0] * x + normal[1] * y + offset) / normal[2]
    cells = torch.stack([x, y, z], 1)
    # One point on each patch-centre ray, at camera depth 1 (the frustum's own geometry).
    on_ray = token_frustum_points(intrinsics[None].cpu(), img_aug[None].cpu(), camera_to_lidar[None].cpu(), token_grid,
                                  patch_size, (1.0, 2.0, 1.0))[0, :, :, 0].to(torch.float64)  # (N, T, 3)
    for c in range(n_cam):
        intr, aug, c2l = intrinsics[c].cpu(), img_aug[c].cpu(), camera_to_lidar[c].cpu()
        pix, depth = project(cells, intr, aug, c2l)
        col = torch.floor(pix[:, 0] / patch_size).long()
        row = torch.floor(pix[:, 1] / patch_size).long()
        ok = (depth > NEAR) & (col >= 0) & (col < f_w) & (row >= 0) & (row < f_h)
        out[c, row[ok], col[ok]] = True
        origin = c2l[:3, 3].to(torch.float64)
        direction = on_ray[c] - origin  # (T, 3), unit camera depth
        rate = direction @ normal
        reach = -(origin @ normal + offset) / torch.where(rate == 0, torch.full_like(rate, -1e-12), rate)
        hits = reach > NEAR  # the ray meets the ground in front of the camera
        seen = torch.zeros(f_h * f_w, dtype=torch.bool)
        if bool(hits.any()):
            ground = origin + reach[hits, None] * direction[hits]
            seen[hits] = points_on_map(ground, truth, 0.0)
        out[c] |= seen.reshape(f_h, f_w)
    return out.reshape(n_cam, f_h * f_w)


def object_token_mask(
    task: str,
    truths: Sequence[Truth],
    intrinsics: Tensor,
    img_aug: Tensor,
    camera_to_lidar: Tensor,
    token_grid: tuple[int, int],
    patch_size: int,
    lidar_to_ego: Tensor | None = None,
    margin: float = 0.0,
) -> Tensor:
    """(B, N, T) bool over a batch's tokens: the object tokens of each sample (`truths[b]`).

    Calibration tensors are (B, N, ...); seg also needs `lidar_to_ego` (B, 4, 4) for the ground
    plane; `margin` grows the boxes (det).
    """
    masks = []
    for b, truth in enumerate(truths):
        if task == "det":
            masks.append(box_tokens(truth.boxes, intrinsics[b], img_aug[b], camera_to_lidar[b], token_grid,
                                    patch_size, margin))
        else:
            if lidar_to_ego is None:
                raise ValueError("object_token_mask: seg needs lidar_to_ego")
            masks.append(map_tokens(truth, lidar_to_ego[b], intrinsics[b], img_aug[b], camera_to_lidar[b], token_grid,
                                    patch_size))
    return torch.stack(masks)
