"""`Batch`: model-ready tensors collated from a list of `Sample`s.

`collate` does the test-time image augmentation of BEVFusion (resize so the width equals the
model input width, then crop the input height keeping the bottom, which cuts mostly sky), records
that augmentation as a 3x3 homogeneous matrix (`img_aug`: native pixel -> input pixel) so the
view transform and the index multiplier can undo it, normalises with ImageNet statistics, and
turns annotations and the map raster into training targets on the model's grids.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mjpbench.data.classes import CAMERAS, DETECTION_CLASSES, IGNORED_CLASS
from mjpbench.data.sample import MapRaster, Sample
from mjpbench.errors import InputError
from mjpbench.presets import Preset

IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)


@dataclass
class Batch:
    """B samples as tensors; per-sample variable-length data stays in lists.

    Targets (`gt_boxes`, `gt_labels`, `gt_velocity_valid`, `bev_map`) may be None at inference.
    """

    images: Tensor  # (B, 6, 3, H_in, W_in) float32, ImageNet-normalised, CAMERAS order
    intrinsics: Tensor  # (B, 6, 3, 3) for the native (un-augmented) image
    img_aug: Tensor  # (B, 6, 3, 3) native pixel -> input pixel
    camera_to_lidar: Tensor  # (B, 6, 4, 4)
    points: list[Tensor]  # B tensors (N_i, 5) float32 in the LiDAR frame (`Sample.lidar_input`)
    lidar_to_ego: Tensor  # (B, 4, 4), for converting predictions to the metrics' ego frame
    gt_boxes: list[Tensor] | None = None  # B tensors (M_i, 9): x, y, z, w, l, h, yaw, vx, vy
    gt_labels: list[Tensor] | None = None  # B int64 tensors (M_i,), index in DETECTION_CLASSES
    gt_velocity_valid: list[Tensor] | None = None  # B bool (M_i,): False where velocity was NaN
    bev_map: Tensor | None = None  # (B, 6 map layers, Hs, Ws) float 0/1 on the seg grid
    tokens: tuple[str, ...] = ()

    @property
    def batch_size(self) -> int:
        return int(self.images.shape[0])

    def to(self, device: torch.device | str) -> Batch:
        """A copy with every tensor moved to `device`."""

        def move(value: object) -> object:
            if isinstance(value, Tensor):
                return value.to(device)
            if isinstance(value, list):
                return [move(v) for v in value]
            return value

        return Batch(**{f.name: move(getattr(self, f.name)) for f in fields(self)})


def image_aug_matrix(native_size: tuple[int, int], input_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) native pixel -> input pixel for resize-to-width then bottom crop.

    `native_size` and `input_size` are (W, H). The image is scaled by s = W_in / W_native, so its
    height becomes round(H_native * s); the top `round(H_native * s) - H_in` rows are cut.
    """
    w_nat, h_nat = native_size
    w_in, h_in = input_size
    scale = w_in / w_nat
    resized_h = int(round(h_nat * scale))
    if resized_h < h_in:
        raise InputError(
            f"sensors.input_size: image {w_nat}x{h_nat} resized to width {w_in} is {resized_h} px high, "
            f"less than the input height {h_in}"
        )
    crop_top = resized_h - h_in
    return np.array([[scale, 0.0, 0.0], [0.0, scale, -float(crop_top)], [0.0, 0.0, 1.0]])


def _prepare_image(image: np.ndarray, input_size: tuple[int, int]) -> Tensor:
    """(3, H_in, W_in) float32 normalised image: resize to width, crop the bottom H_in rows."""
    w_in, h_in = input_size
    h_nat, w_nat = image.shape[:2]
    resized_h = int(round(h_nat * w_in / w_nat))
    chw = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    if (resized_h, w_in) != (h_nat, w_nat):
        # antialias: downscaling 1600 -> 256 px without it aliases fine texture badly.
        chw = F.interpolate(chw[None], size=(resized_h, w_in), mode="bilinear", align_corners=False, antialias=True)[0]
    chw = chw[:, resized_h - h_in :, :]
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return (chw - mean) / std


def seg_grid_shape(seg_range: float, seg_resolution: float) -> int:
    """Cells per side of the segmentation output grid [-seg_range, seg_range)^2."""
    return int(round(2 * seg_range / seg_resolution))


def rasterize_map(raster: MapRaster, seg_range: float, seg_resolution: float) -> Tensor:
    """(len(MAP_LAYERS), S, S) float 0/1: the raster sampled at the seg grid's cell centres.

    Nearest sampling at cell centres matches rasterising the map polygons on the output grid
    (BEVFusion rasterises at the output resolution); cells outside the raster are 0. A raster
    with `lidar_to_map` (an augmented sample) is read at each centre's position in its frame.
    """
    size = seg_grid_shape(seg_range, seg_resolution)
    centres = -seg_range + (np.arange(size) + 0.5) * seg_resolution
    h, w = raster.layers.shape[1:]
    if raster.lidar_to_map is None:
        cols = np.floor((centres - raster.x_min) / raster.resolution).astype(np.int64)[None, :]
        rows = np.floor((centres - raster.y_min) / raster.resolution).astype(np.int64)[:, None]
    else:
        m = raster.lidar_to_map
        x, y = np.meshgrid(centres, centres)  # [i, j]: y = centres[i], x = centres[j]
        mx = m[0, 0] * x + m[0, 1] * y + m[0, 3]
        my = m[1, 0] * x + m[1, 1] * y + m[1, 3]
        cols = np.floor((mx - raster.x_min) / raster.resolution).astype(np.int64)
        rows = np.floor((my - raster.y_min) / raster.resolution).astype(np.int64)
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    sampled = raster.layers[:, rows.clip(0, h - 1), cols.clip(0, w - 1)]
    out = (sampled & inside[None]).astype(np.float32)
    return torch.from_numpy(out)


def box_targets(sample: Sample, point_range: tuple[float, ...]) -> tuple[Tensor, Tensor, Tensor]:
    """(boxes (M, 9), labels (M,), velocity_valid (M,)) for the sample's detection-class boxes.

    Boxes of the ignored class are dropped, and so are boxes whose centre lies outside the xy
    range (mmdet3d's ObjectRangeFilter works on the BEV range). NaN velocities become 0 and are
    flagged in `velocity_valid` so the velocity loss can skip them.
    """
    b = sample.boxes
    keep = []
    labels = []
    x_min, y_min, _, x_max, y_max, _ = point_range
    for i, name in enumerate(b.names):
        if name == IGNORED_CLASS:
            continue
        if name not in DETECTION_CLASSES:
            raise InputError(f"sample {sample.token}: box class {name!r} is not a detection class")
        x, y = float(b.center[i, 0]), float(b.center[i, 1])
        if not (x_min <= x < x_max and y_min <= y < y_max):
            continue
        keep.append(i)
        labels.append(DETECTION_CLASSES.index(name))
    idx = np.asarray(keep, dtype=np.int64)
    vel = np.asarray(b.velocity, dtype=np.float64).reshape(-1, 2)[idx]
    valid = np.isfinite(vel).all(axis=1)
    vel = np.where(valid[:, None], vel, 0.0)
    boxes = np.concatenate(
        [
            np.asarray(b.center, dtype=np.float64).reshape(-1, 3)[idx],
            np.asarray(b.size, dtype=np.float64).reshape(-1, 3)[idx],
            np.asarray(b.yaw, dtype=np.float64).reshape(-1)[idx, None],
            vel,
        ],
        axis=1,
    )
    return (
        torch.from_numpy(boxes.astype(np.float32)),
        torch.as_tensor(labels, dtype=torch.int64),
        torch.from_numpy(valid),
    )


def collate(samples: list[Sample], preset: Preset, with_targets: bool = True) -> Batch:
    """Stack `samples` into a `Batch` for `preset` (see the module docstring)."""
    if not samples:
        raise InputError("samples: need at least one sample to collate")
    input_size = preset.sensors.input_size
    model = preset.model
    images, intrinsics, augs, cam2lidar = [], [], [], []
    for s in samples:
        if tuple(c.name for c in s.cameras) != CAMERAS:
            raise InputError(f"sample {s.token}: cameras must be in order {CAMERAS}")
        images.append(torch.stack([_prepare_image(c.image, input_size) for c in s.cameras]))
        intrinsics.append(np.stack([c.intrinsic for c in s.cameras]))
        augs.append(np.stack([image_aug_matrix(c.size, input_size) for c in s.cameras]))
        cam2lidar.append(np.stack([np.linalg.inv(c.lidar_to_camera) for c in s.cameras]))
    batch = Batch(
        images=torch.stack(images),
        intrinsics=torch.from_numpy(np.stack(intrinsics)).float(),
        img_aug=torch.from_numpy(np.stack(augs)).float(),
        camera_to_lidar=torch.from_numpy(np.stack(cam2lidar)).float(),
        points=[torch.from_numpy(np.ascontiguousarray(s.lidar_input(), dtype=np.float32)) for s in samples],
        lidar_to_ego=torch.from_numpy(np.stack([s.lidar_to_ego for s in samples])).float(),
        tokens=tuple(s.token for s in samples),
    )
    if not with_targets:
        return batch
    targets = [box_targets(s, model.point_range) for s in samples]
    batch.gt_boxes = [t[0] for t in targets]
    batch.gt_labels = [t[1] for t in targets]
    batch.gt_velocity_valid = [t[2] for t in targets]
    if all(s.bev_map is not None for s in samples):
        batch.bev_map = torch.stack(
            [rasterize_map(s.bev_map, model.seg_range, model.seg_resolution) for s in samples]  # type: ignore[arg-type]
        )
    return batch


__all__ = [
    "Batch",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "box_targets",
    "collate",
    "image_aug_matrix",
    "rasterize_map",
    "seg_grid_shape",
]
