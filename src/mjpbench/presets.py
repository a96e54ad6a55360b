"""Presets: the `paper` scale of the seed paper and a `small` scale for CPU laptops.

Both describe the same architecture; `small` shrinks resolutions, widths and budgets so that it
trains on 2 CPU cores (its stage-1 anchor in about an hour) with compute shaped like the
paper's. `small-v1` is the earlier small preset, kept while committed results refer to it. Every field is
frozen; `get_preset` validates the name. Sections are owned by the part they configure:
`SensorConfig` (data/synthetic world), `ModelConfig` (model), `TrainConfig` (training).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from mjpbench.config_hash import ADDED_LATER
from mjpbench.errors import InputError

# The nuScenes LiDAR spins at 20 Hz: one sweep every 50 ms, keyframes every tenth.
LIDAR_SWEEP_PERIOD_S = 0.05
# Earlier sweeps drop their points within this distance of their sensor (the ego's roof and the
# no-return placeholders), as BEVFusion's LoadPointsFromMultiSweeps(remove_close=True) does.
SWEEP_REMOVE_CLOSE_M = 1.0


@dataclass(frozen=True)
class SensorConfig:
    """How raw sensor data is produced (synthetic world) and cropped to the model's input."""

    # Native camera resolution the synthetic world renders at: the nuScenes 1600x900 camera with
    # its intrinsics scaled by render_scale (the field of view is the real rig's).
    render_scale: float
    # Model input (W, H): the image is resized so its width equals W, then cropped to H keeping
    # the bottom (BEVFusion's test-time resize + crop), which removes mostly sky.
    input_size: tuple[int, int]
    # LiDAR: a 32-ring spinning sensor with nuScenes' vertical field of view.
    lidar_rings: int = 32
    lidar_fov_deg: tuple[float, float] = (-30.67, 10.67)
    lidar_azimuth_steps: int = 1084
    lidar_max_range: float = 70.0
    # BEV map raster stored with each sample (canonical, finer than any model output).
    map_range: float = 51.2  # the raster covers [-map_range, map_range)^2 in the LiDAR frame
    map_resolution: float = 0.2
    # Multi-sweep LiDAR input, as BEVFusion's (the keyframe and the 9 sweeps before it, every
    # point's fifth column its time lag in seconds): the keyframe plus lidar_sweeps - 1 earlier
    # sweeps, every lidar_sweep_stride-th of the sensor's 20 Hz ones. Moving objects leave a trail,
    # so velocity becomes observable. 1: the keyframe alone, its fifth column the ring index as in
    # the .pcd.bin. (Added later: hashed only when set and left out of the repr, so older keys stay.)
    lidar_sweeps: int = field(default=1, repr=False, metadata=ADDED_LATER)
    lidar_sweep_stride: int = field(default=1, repr=False, metadata=ADDED_LATER)

    def __post_init__(self) -> None:
        for name in ("lidar_sweeps", "lidar_sweep_stride"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise InputError(f"{name}: must be an integer >= 1, got {value!r}")

    @property
    def sweep_lags(self) -> tuple[float, ...]:
        """Time lags (s) of the earlier sweeps, nearest first (empty for the keyframe alone)."""
        return tuple(j * self.lidar_sweep_stride * LIDAR_SWEEP_PERIOD_S for j in range(1, self.lidar_sweeps))


@dataclass(frozen=True)
class ModelConfig:
    # Grid shared by the LiDAR input range, the predictor output and the BEV feature map.
    point_range: tuple[float, float, float, float, float, float] = (-51.2, -51.2, -8.0, 51.2, 51.2, 8.0)
    voxel_size: tuple[float, float, float] = (0.1, 0.1, 0.2)
    max_points_per_voxel: int = 10
    predictor_grid: tuple[int, int, int] = (128, 128, 16)  # (W, H, Z) cells
    bev_size: tuple[int, int] = (128, 128)  # fused BEV feature map (W, H)
    # Camera: DeiT
    patch_size: int = 16
    # The paper names DeiT but not its size. DeiT-Tiny (192) puts the detection anchor at 407
    # GMACs, DeiT-Small (384) at ~890; width 288 (4 heads of 72) lands it at ~631, near the
    # paper's 652.4 (benchmarks/model_speed.py). Depth 12 and MLP ratio 4 are DeiT's.
    deit_dim: int = 288
    deit_depth: int = 12
    deit_heads: int = 4
    # LSS
    depth_bins: tuple[float, float, float] = (1.0, 60.0, 0.5)
    camera_bev_channels: int = 80
    # LiDAR sparse encoder (SECOND SparseEncoder)
    sparse_base_channels: int = 16
    sparse_channels: tuple[tuple[int, ...], ...] = ((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128))
    # Fuser + BEV encoder
    fused_channels: int = 256
    second_channels: tuple[int, int] = (128, 256)
    second_layers: tuple[int, int] = (5, 5)
    fpn_channels: int = 512
    # CenterPoint head: shared conv and per-branch conv width (BEVFusion: 64 and 64)
    head_channels: int = 64
    # Map-segmentation head conv width; None = the BEV feature width, as BEVFusion
    seg_head_channels: int | None = None
    # Predictor (ResNet34-style): blocks per stage and widths
    predictor_blocks: tuple[int, int, int, int] = (3, 4, 6, 3)
    predictor_widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    # Segmentation output grid: [-seg_range, seg_range)^2 at seg_resolution
    seg_range: float = 50.0
    seg_resolution: float = 0.5


@dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 4
    stage_iters: tuple[int, int, int, int] = (1000, 500, 500, 500)
    lr_start: float = 1e-4
    lr_peak: float = 1e-3
    warmup_fraction: float = 0.4
    weight_decay: float = 1e-2
    train_samples: int = 2000
    val_samples: int = 200
    # The field's training aids (`mjpbench.data.augment`): global flip / rotation / scaling with
    # labels and camera geometry kept consistent, and class-balanced sampling (det).
    augment: bool = False
    class_balanced: bool = False
    # Stages 2-4 and every baseline's finetuning run the same warm-up / decay with lr_start and
    # lr_peak times this. 1: the paper's, each stage climbing back to the anchor's peak (the paper's
    # finetuning stages are as long as its anchor; ours are an eighth). (Added later: hashed only when set.)
    finetune_lr_scale: float = field(default=1.0, metadata=ADDED_LATER)

    def __post_init__(self) -> None:
        scale = self.finetune_lr_scale
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < scale <= 10:
            raise InputError(f"finetune_lr_scale: must be a number in (0, 10], got {scale!r}")


@dataclass(frozen=True)
class Preset:
    name: str
    sensors: SensorConfig
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


PAPER = Preset(
    name="paper",
    sensors=SensorConfig(render_scale=1.0, input_size=(1408, 512)),
    model=ModelConfig(),
    train=TrainConfig(),
)

# The small preset until 2026-12-15 (the rows in results/store were made with it, under the name
# "small"): compute shaped unlike the paper's (sparse encoder 38 %, dense side 56 %, DeiT 6 % of
# 3.09 GMACs), so r = 0.5 saved 17 % of it; anchors budget-bound at 600 iterations.
SMALL_V1 = Preset(
    name="small-v1",
    sensors=SensorConfig(render_scale=0.16, input_size=(256, 96)),
    model=replace(
        ModelConfig(),
        voxel_size=(0.2, 0.2, 0.4),
        max_points_per_voxel=10,
        predictor_grid=(64, 64, 8),
        bev_size=(64, 64),
        deit_dim=64,
        deit_depth=4,
        deit_heads=2,
        depth_bins=(1.0, 52.0, 2.0),
        camera_bev_channels=32,
        sparse_base_channels=8,
        sparse_channels=((8, 8, 16), (16, 16, 32), (32, 32, 64), (64, 64)),
        fused_channels=64,
        second_channels=(64, 128),
        second_layers=(2, 2),
        fpn_channels=128,
        # 36 branch convs at 64x64 cost 5.4 GMAC at width 64, 2x the rest of the small model
        head_channels=16,
        # two 3x3 convs at the 128x128 seg grid: 4.8 GMAC at width 128, 1.5 at 32
        seg_head_channels=32,
        predictor_blocks=(1, 1, 1, 1),
        predictor_widths=(16, 32, 48, 64),
        seg_range=51.2,
        seg_resolution=0.8,
    ),
    train=TrainConfig(batch_size=2, stage_iters=(600, 150, 150, 150), train_samples=400, val_samples=50),
)

# The paper's shape at CPU scale (benchmarks/preset_shape.py, results/speed/preset_shape.txt,
# candidate d256x4+lite with the det head kept at 16): a wide DeiT (256 x 4 layers) is the largest
# module, as DeiT is at paper scale, and the dense side is lean (fused 32, SECOND (32, 64), FPN 64);
# r = 0.5 then saves 36-37 % of the GMACs at a training step no slower than SMALL_V1's. The training aids are on and the held-out set
# has 200 scenes. Stage 1 runs 6000 iterations (results/lanes: det seed 0 reached 35.1 mAP at 3000 and 44.6 at 6000, still
# rising): the most this machine affords for three det seeds and a seg anchor (1 h 44 min each on two threads, 2026-12-17).
SMALL = Preset(
    name="small",
    # Two LiDAR sweeps, the keyframe and the one 0.45 s before it (the oldest of BEVFusion's ten):
    # with one sweep velocity is unobservable and mAVE was 1.76 (NDS gets nothing from it); the
    # second costs 1.55-1.6x the voxels and 1.19x the training step (2026-12-17, README "Presets").
    sensors=replace(SMALL_V1.sensors, lidar_sweeps=2, lidar_sweep_stride=9),
    model=replace(
        SMALL_V1.model,
        deit_dim=256,
        deit_depth=4,
        deit_heads=4,
        fused_channels=32,
        second_channels=(32, 64),
        fpn_channels=64,
    ),
    train=TrainConfig(batch_size=2, stage_iters=(6000, 750, 750, 750), train_samples=1000, val_samples=200,
                      augment=True, class_balanced=True),
)

# For tests and CI smoke runs only: the same architecture at toy size, minutes-free. Never a
# benchmark preset; numbers from it say nothing about the method.
TINY = Preset(
    name="tiny",
    sensors=SensorConfig(render_scale=0.08, input_size=(128, 48)),
    model=replace(
        SMALL_V1.model,
        voxel_size=(0.4, 0.4, 0.4),
        max_points_per_voxel=5,
        predictor_grid=(32, 32, 4),
        bev_size=(32, 32),
        deit_dim=32,
        deit_depth=2,
        deit_heads=2,
        depth_bins=(1.0, 52.0, 4.0),
        camera_bev_channels=16,
        sparse_base_channels=8,
        sparse_channels=((8, 8, 8), (8, 8, 16), (16, 16, 16), (16, 16)),
        fused_channels=32,
        second_channels=(32, 32),
        second_layers=(1, 1),
        fpn_channels=32,
        head_channels=8,
        seg_head_channels=8,
        predictor_blocks=(1, 1, 1, 1),
        predictor_widths=(8, 8, 16, 16),
        seg_resolution=1.6,
    ),
    train=TrainConfig(batch_size=2, stage_iters=(4, 2, 2, 2), train_samples=4, val_samples=2),
)

PRESETS: dict[str, Preset] = {p.name: p for p in (SMALL, SMALL_V1, PAPER, TINY)}


def get_preset(name: str) -> Preset:
    """The preset called `name`; an `InputError` naming the choices otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})") from None
