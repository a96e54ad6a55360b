"""Contact sheet of one sample: six camera images with projected boxes, a BEV view of the LiDAR
points with box outlines and headings, and the map layers when the sample has them.

Library code: every function returns or draws into matplotlib objects and never saves or shows.
The figure is a bare `matplotlib.figure.Figure` (no pyplot), so no global backend state is touched.

Pruning overlays (for `scenes show --checkpoint/--ratio`): `token_keep` dims the image patches a
pruner dropped and `point_keep` greys the LiDAR points it dropped. Both default to None (nothing
dropped).

Example:
    >>> fig = contact_sheet(sample)  # doctest: +SKIP
    >>> fig.savefig("sheet.png")  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.gridspec import GridSpec
from matplotlib.patches import Patch

from mjpbench.data.classes import DETECTION_CLASSES, IGNORED_CLASS, MAP_LAYERS
from mjpbench.data.geometry import apply_transform, boxes_in_image
from mjpbench.data.sample import Boxes, CameraView, MapRaster, Sample

# Panel order: the front cameras left to right as a driver sees them, the back ones below.
CAMERA_GRID: tuple[tuple[str, ...], ...] = (
    ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"),
    ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"),
)

CLASS_COLORS: dict[str, str] = {
    "car": "#ff9e00",
    "truck": "#ff6100",
    "construction_vehicle": "#e9c46a",
    "bus": "#ff1f5b",
    "trailer": "#b5651d",
    "barrier": "#8c8c8c",
    "motorcycle": "#af58ba",
    "bicycle": "#dc4cdc",
    "pedestrian": "#0072ff",
    "traffic_cone": "#00cd6c",
    IGNORED_CLASS: "#ffffff",
}

MAP_COLORS: dict[str, tuple[float, float, float]] = {
    "drivable_area": (0.65, 0.65, 0.65),
    "ped_crossing": (0.98, 0.55, 0.38),
    "walkway": (0.55, 0.63, 0.80),
    "stop_line": (0.91, 0.16, 0.54),
    "carpark_area": (0.65, 0.85, 0.33),
    "divider": (1.00, 0.85, 0.18),
}

# Edges of `Boxes.corners()`: bottom face, top face, verticals. The front face (+l) is corners
# 0, 3, 4, 7; a cross on it marks the heading in the images.
BOX_EDGES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (2, 3), (3, 0),
    (4, 5), (5, 6), (6, 7), (7, 4),
    (0, 4), (1, 5), (2, 6), (3, 7),
    (0, 7), (3, 4),
)  # fmt: skip
NEAR_PLANE = 0.1  # metres in front of the camera where edges are clipped


def box_color(name: str) -> str:
    return CLASS_COLORS.get(name, "#ffffff")


def camera_box_segments(camera: CameraView, boxes: Boxes) -> tuple[np.ndarray, list[str]]:
    """Image-space segments (S, 2, 2) of the box edges in front of `camera`, and their class names.

    Boxes are kept by the devkit's BoxVisibility.ANY rule; each edge is clipped to the near plane
    in camera space before projection, so an edge that passes behind the camera does not fold over
    the image.
    """
    corners = boxes.corners()
    keep = boxes_in_image(corners, camera.lidar_to_camera, camera.intrinsic, camera.size)
    segments: list[np.ndarray] = []
    names: list[str] = []
    for m in np.flatnonzero(keep):
        cam = apply_transform(camera.lidar_to_camera, corners[m])
        for a, b in BOX_EDGES:
            p, q = cam[a].copy(), cam[b].copy()
            if p[2] < NEAR_PLANE and q[2] < NEAR_PLANE:
                continue
            if p[2] < NEAR_PLANE or q[2] < NEAR_PLANE:
                t = (NEAR_PLANE - p[2]) / (q[2] - p[2])
                clipped = p + t * (q - p)
                p, q = (clipped, q) if p[2] < NEAR_PLANE else (p, clipped)
            pix = np.stack([p, q]) @ camera.intrinsic.T
            segments.append(pix[:, :2] / pix[:, 2:3])
            names.append(boxes.names[m])
    return np.array(segments).reshape(-1, 2, 2), names


def draw_camera(
    ax: Axes,
    camera: CameraView,
    boxes: Boxes,
    token_keep: np.ndarray | None = None,
    token_extent: tuple[float, float, float, float] | None = None,
) -> None:
    """The image with its projected boxes; dropped patches dimmed when `token_keep` is given.

    `token_keep` is a (rows, cols) bool grid of kept patch tokens covering `token_extent` =
    (x0, x1, y0, y1) in this image's pixels (default: the whole image). A model that resizes and
    crops the image passes the crop window here, so the grid lines up with the raw image.
    """
    width, height = camera.size
    ax.imshow(camera.image, extent=(0, width, height, 0), interpolation="antialiased")
    if token_keep is not None:
        x0, x1, y0, y1 = token_extent if token_extent is not None else (0, width, 0, height)
        shade = np.zeros((*token_keep.shape, 4))
        shade[..., 3] = np.where(token_keep, 0.0, 0.65)
        ax.imshow(shade, extent=(x0, x1, y1, y0), interpolation="nearest")
    segments, names = camera_box_segments(camera, boxes)
    if len(segments):
        ax.add_collection(LineCollection(segments, colors=[box_color(n) for n in names], linewidths=1.0))
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    shown = int(boxes_in_image(boxes.corners(), camera.lidar_to_camera, camera.intrinsic, camera.size).sum())
    ax.set_title(f"{camera.name}  ({shown} boxes)", fontsize=9)
    ax.set_axis_off()


def draw_bev(
    ax: Axes,
    points: np.ndarray,
    boxes: Boxes,
    point_keep: np.ndarray | None = None,
    view_range: float = 51.2,
    z_range: tuple[float, float] = (-3.0, 3.0),
) -> None:
    """Top view of the LiDAR frame (x right, y up: nuScenes' LIDAR_TOP looks along +y): points
    coloured by height, box outlines with a heading tick; dropped points grey when `point_keep`."""
    xyz = points[:, :3]
    kept = np.ones(len(xyz), dtype=bool) if point_keep is None else np.asarray(point_keep, dtype=bool)
    if (~kept).any():
        ax.scatter(xyz[~kept, 0], xyz[~kept, 1], s=0.3, c="#555555", linewidths=0, rasterized=True)
    sc = ax.scatter(
        xyz[kept, 0], xyz[kept, 1], s=0.3, c=xyz[kept, 2], cmap="viridis",
        vmin=z_range[0], vmax=z_range[1], linewidths=0, rasterized=True,
    )  # fmt: skip
    if len(boxes):
        corners = boxes.corners()[:, :4, :2]  # bottom face
        outlines = np.concatenate([corners, corners[:, :1]], axis=1)
        front = (corners[:, 0] + corners[:, 3]) / 2
        heading = np.stack([boxes.center[:, :2], front], axis=1)
        colors = [box_color(n) for n in boxes.names]
        ax.add_collection(LineCollection(outlines, colors=colors, linewidths=0.9))
        ax.add_collection(LineCollection(heading, colors=colors, linewidths=0.9))
    ax.plot([0], [0], marker="^", color="red", markersize=6)
    ax.set_xlim(-view_range, view_range)
    ax.set_ylim(-view_range, view_range)
    ax.set_aspect("equal")
    ax.set_facecolor("black")
    ax.set_title(f"LiDAR BEV: {len(points):,} points ({int(kept.sum()):,} kept), {len(boxes)} boxes", fontsize=9)
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.figure.colorbar(sc, ax=ax, fraction=0.04, pad=0.01, label="z (m)")


def map_image(bev_map: MapRaster) -> np.ndarray:
    """(H, W, 3) float RGB composite of the map layers, later layers painted over earlier ones."""
    rgb = np.zeros((*bev_map.layers.shape[1:], 3))
    for layer, name in zip(bev_map.layers, MAP_LAYERS):
        rgb[layer] = MAP_COLORS[name]
    return rgb


def draw_map(ax: Axes, bev_map: MapRaster | None, boxes: Boxes, view_range: float = 51.2) -> None:
    """Map layers in the LiDAR frame with the box outlines on top, or a note when there are none."""
    if bev_map is None:
        ax.text(0.5, 0.5, "no map raster\n(real nuScenes dataroots carry none)", ha="center", va="center", transform=ax.transAxes)
        ax.set_title("map layers", fontsize=9)
        ax.set_axis_off()
        return
    h, w = bev_map.layers.shape[1:]
    extent = (bev_map.x_min, bev_map.x_min + w * bev_map.resolution, bev_map.y_min, bev_map.y_min + h * bev_map.resolution)
    ax.imshow(map_image(bev_map), extent=extent, origin="lower", interpolation="nearest")
    if len(boxes):
        corners = boxes.corners()[:, :4, :2]
        ax.add_collection(
            LineCollection(np.concatenate([corners, corners[:, :1]], axis=1), colors="black", linewidths=0.6)
        )
    ax.legend(handles=[Patch(color=MAP_COLORS[n], label=n) for n in MAP_LAYERS], loc="upper right", fontsize=7)
    ax.set_xlim(-view_range, view_range)
    ax.set_ylim(-view_range, view_range)
    ax.set_aspect("equal")
    ax.set_title("map layers", fontsize=9)
    ax.tick_params(labelsize=7)


def draw_scores(
    ax: Axes, score_map: np.ndarray, extent: tuple[float, float, float, float], boxes: Boxes, view_range: float = 51.2
) -> None:
    """The predictor's BEV cell scores (logits, max over height cells) with the box outlines; the
    colour scale spans the 2nd..98th percentile, since top-k selection uses only their order."""
    lo, hi = np.percentile(score_map, [2, 98]) if score_map.size else (0.0, 1.0)
    image = ax.imshow(score_map, origin="lower", extent=extent, cmap="magma", vmin=float(lo), vmax=float(max(hi, lo + 1e-6)),
                      interpolation="nearest")
    for corners in boxes.corners()[:, :4, :2]:
        ring = np.vstack([corners, corners[:1]])
        ax.plot(ring[:, 0], ring[:, 1], color="#00e5ff", linewidth=0.7)
    ax.set_xlim(-view_range, view_range)
    ax.set_ylim(-view_range, view_range)
    ax.set_aspect("equal")
    ax.set_title("predictor cell score (logit, max over height)", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.figure.colorbar(image, ax=ax, shrink=0.6)


def contact_sheet(
    sample: Sample,
    token_keep: Mapping[str, np.ndarray] | None = None,
    token_extent: Mapping[str, tuple[float, float, float, float]] | None = None,
    point_keep: np.ndarray | None = None,
    title: str | None = None,
    view_range: float = 51.2,
    score_map: np.ndarray | None = None,
    score_extent: tuple[float, float, float, float] | None = None,
) -> Figure:
    """The whole sheet for one sample; `token_keep`/`token_extent` are keyed by camera name.

    With `score_map` ((H, W) in [0, 1], rows along y, covering `score_extent` = (x0, x1, y0, y1)
    metres) a fourth bottom panel shows the predictor's BEV keep scores."""
    fig = Figure(figsize=(18, 15.5 if score_map is None else 13.5), layout="constrained")
    grid = GridSpec(3, 6, figure=fig, height_ratios=(1, 1, 2.3 if score_map is None else 1.7))
    for r, row in enumerate(CAMERA_GRID):
        for c, name in enumerate(row):
            ax = fig.add_subplot(grid[r, 2 * c : 2 * c + 2])
            draw_camera(
                ax,
                sample.camera(name),
                sample.boxes,
                token_keep=None if token_keep is None else token_keep.get(name),
                token_extent=None if token_extent is None else token_extent.get(name),
            )
    if score_map is None:
        bev_slot, map_slot = grid[2, 0:3], grid[2, 3:6]
    else:
        bev_slot, map_slot = grid[2, 0:2], grid[2, 2:4]
    # The cloud the model sees: earlier sweeps too, so a moving object shows its trail.
    draw_bev(fig.add_subplot(bev_slot), sample.lidar_input(), sample.boxes, point_keep=point_keep, view_range=view_range)
    draw_map(fig.add_subplot(map_slot), sample.bev_map, sample.boxes, view_range=view_range)
    if score_map is not None:
        draw_scores(fig.add_subplot(grid[2, 4:6]), score_map, score_extent or (-view_range, view_range, -view_range, view_range),
                    sample.boxes, view_range)
    present = [n for n in (*DETECTION_CLASSES, IGNORED_CLASS) if n in set(sample.boxes.names)]
    if present:
        fig.legend(
            # Edges keep the white "ignored" swatch visible on the white page.
            handles=[Patch(facecolor=box_color(n), edgecolor="#444444", label=n) for n in present],
            loc="outside lower center", ncols=len(present), fontsize=8, frameon=False,
        )  # fmt: skip
    fig.suptitle(title or f"{sample.source} sample {sample.token}  {sample.scene}".strip(), fontsize=11)
    return fig
