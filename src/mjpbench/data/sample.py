"""`Sample`: one keyframe, the single data structure every part of mjpbench consumes.

Both sources fill it the same way: the nuScenes reader (`mjpbench.data.nuscenes`) and the
synthetic world (`mjpbench.synth`). Conventions (those of the nuScenes devkit and BEVFusion):

* Everything geometric is in the LiDAR frame (LIDAR_TOP) unless a name says otherwise.
* Box centers are gravity centers; sizes are (w, l, h) as in nuScenes tables; yaw is about the
  LiDAR z axis, measured from the LiDAR x axis, so the box's length runs along (cos yaw, sin yaw).
* Transforms are 4x4 homogeneous matrices named `a_to_b`, mapping points in frame a to frame b.
* Points are (N, 5) float32: x, y, z, intensity, ring index, as in nuScenes `.pcd.bin`.
* Camera arrays follow `mjpbench.data.classes.CAMERAS` order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mjpbench.data.classes import CAMERAS, MAP_LAYERS
from mjpbench.presets import SWEEP_REMOVE_CLOSE_M


@dataclass
class CameraView:
    """One camera image with the calibration needed to project LiDAR-frame points into it."""

    name: str
    image: np.ndarray  # (H, W, 3) uint8, RGB
    intrinsic: np.ndarray  # (3, 3), for this image's resolution
    lidar_to_camera: np.ndarray  # (4, 4)
    camera_to_ego: np.ndarray  # (4, 4), the camera's calibrated_sensor
    ego_to_global: np.ndarray  # (4, 4), the ego pose at the camera's timestamp
    token: str = ""
    filename: str = ""
    timestamp: int = 0

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    @property
    def lidar_to_image(self) -> np.ndarray:
        """(4, 4) projection: [u*d, v*d, d, 1] = lidar_to_image @ [x, y, z, 1]."""
        k = np.eye(4)
        k[:3, :3] = self.intrinsic
        return k @ self.lidar_to_camera


@dataclass
class Boxes:
    """Annotated 3D boxes in the LiDAR frame (M boxes)."""

    center: np.ndarray  # (M, 3) gravity center
    size: np.ndarray  # (M, 3) w, l, h
    yaw: np.ndarray  # (M,)
    velocity: np.ndarray  # (M, 2) vx, vy in the LiDAR frame; NaN where unknown
    names: list[str]  # detection class, or classes.IGNORED_CLASS
    attributes: list[str]  # attribute name, "" where none
    num_pts: np.ndarray  # (M,) LiDAR points inside the box
    tokens: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        m = len(self.names)
        for name in ("center", "size", "yaw", "velocity", "num_pts"):
            arr = getattr(self, name)
            if len(arr) != m:
                raise ValueError(f"Boxes.{name} has {len(arr)} rows, expected {m}")
        if len(self.attributes) != m:
            raise ValueError(f"Boxes.attributes has {len(self.attributes)} rows, expected {m}")

    def __len__(self) -> int:
        return len(self.names)

    @staticmethod
    def empty() -> Boxes:
        return Boxes(
            center=np.zeros((0, 3)),
            size=np.zeros((0, 3)),
            yaw=np.zeros(0),
            velocity=np.zeros((0, 2)),
            names=[],
            attributes=[],
            num_pts=np.zeros(0, dtype=np.int64),
        )

    def corners(self) -> np.ndarray:
        """(M, 8, 3) corners; the first four are the bottom face, counter-clockwise from +l/+w."""
        w, l, h = self.size[:, 0], self.size[:, 1], self.size[:, 2]
        sx = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * 0.5
        sy = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * 0.5
        sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1]) * 0.5
        local = np.stack(
            [l[:, None] * sx, w[:, None] * sy, h[:, None] * sz], axis=-1
        )  # (M, 8, 3), x along length
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        x = c * local[..., 0] - s * local[..., 1]
        y = s * local[..., 0] + c * local[..., 1]
        return np.stack([x, y, local[..., 2]], axis=-1) + self.center[:, None, :]


@dataclass
class MapRaster:
    """BEV map layers in the LiDAR frame: layers[c, i, j] covers the cell whose center is
    x = x_min + (j + 0.5) * resolution, y = y_min + (i + 0.5) * resolution."""

    layers: np.ndarray  # (len(MAP_LAYERS), H, W) bool
    x_min: float
    y_min: float
    resolution: float
    # (4, 4) from the sample's LiDAR frame to the raster's, when they differ (a training-time
    # augmentation moved the sample; see `mjpbench.data.augment`). None: the same frame.
    lidar_to_map: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.layers.ndim != 3 or self.layers.shape[0] != len(MAP_LAYERS):
            raise ValueError(f"MapRaster.layers must be ({len(MAP_LAYERS)}, H, W), got {self.layers.shape}")


@dataclass
class Sweep:
    """A LiDAR sweep before the keyframe, as a nuScenes sweep file holds it, and where it lies."""

    points: np.ndarray  # (N, 5) float32 in its own sensor frame: x, y, z, intensity, ring
    sensor_to_lidar: np.ndarray  # (4, 4): its sensor frame at its time -> the keyframe's LiDAR frame
    time_lag: float  # seconds before the keyframe
    token: str = ""
    filename: str = ""

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 5:
            raise ValueError(f"Sweep.points must be (N, 5), got {self.points.shape}")
        if self.sensor_to_lidar.shape != (4, 4):
            raise ValueError(f"Sweep.sensor_to_lidar must be (4, 4), got {self.sensor_to_lidar.shape}")

    def in_keyframe_frame(self) -> np.ndarray:
        """(M, 5): the points beyond SWEEP_REMOVE_CLOSE_M of its sensor (its roof returns and
        no-return placeholders), moved into the keyframe's LiDAR frame, the fifth column the lag
        (mmdet3d's LoadPointsFromMultiSweeps with remove_close)."""
        points = self.points[np.hypot(self.points[:, 0], self.points[:, 1]) >= SWEEP_REMOVE_CLOSE_M]
        t = self.sensor_to_lidar
        points[:, :3] = (points[:, :3].astype(np.float64) @ t[:3, :3].T + t[:3, 3]).astype(np.float32)
        points[:, 4] = self.time_lag
        return points


@dataclass
class Sample:
    """One keyframe: six camera views, its LiDAR sweep (and earlier ones where the preset asks for
    them), boxes, and a map raster when known."""

    token: str
    cameras: list[CameraView]  # in CAMERAS order
    points: np.ndarray  # (N, 5) float32: the keyframe sweep as the .pcd.bin holds it (x, y, z, intensity, ring)
    lidar_to_ego: np.ndarray  # (4, 4)
    ego_to_global: np.ndarray  # (4, 4), ego pose at the LiDAR timestamp
    boxes: Boxes
    bev_map: MapRaster | None = None
    source: str = "synthetic"  # "synthetic" or "nuscenes"
    scene: str = ""
    timestamp: int = 0
    lidar_token: str = ""
    lidar_filename: str = ""
    # Earlier sweeps (multi-sweep presets), nearest first. None: a single-sweep sample; an empty
    # tuple: multi-sweep with none available (a scene's first keyframe).
    sweeps: tuple[Sweep, ...] | None = None

    def __post_init__(self) -> None:
        names = tuple(c.name for c in self.cameras)
        if names != CAMERAS:
            raise ValueError(f"Sample.cameras must be in order {CAMERAS}, got {names}")
        if self.points.ndim != 2 or self.points.shape[1] != 5:
            raise ValueError(f"Sample.points must be (N, 5), got {self.points.shape}")
        if self.sweeps is not None and not all(isinstance(s, Sweep) for s in self.sweeps):
            raise ValueError("Sample.sweeps must be a tuple of Sweep")

    def lidar_input(self) -> np.ndarray:
        """The point cloud the model sees: the keyframe sweep alone (fifth column the ring), or
        with earlier sweeps, every point's fifth column its time lag (0 for the keyframe's)."""
        if self.sweeps is None:
            return self.points
        keyframe = self.points.copy()
        keyframe[:, 4] = 0.0
        return np.concatenate([keyframe, *(sweep.in_keyframe_frame() for sweep in self.sweeps)])

    def camera(self, name: str) -> CameraView:
        return self.cameras[CAMERAS.index(name)]
