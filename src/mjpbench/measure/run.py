"""`measure_model`: GFLOPs, parameters, realized drops and latency of one model configuration.

The plain function behind `mjpbench measure`: it builds `MJPModel(preset, task, views)` in eval
mode, loads samples (synthetic by default, or the first samples of a nuScenes dataroot), and
returns a `MeasureResult` with every figure; the CLI only formats it.

Which forward runs: ratio 0 without threshold selection is the anchor (mode "off": no predictor,
nothing pruned); otherwise the inference path (mode "hard": predictor -> index multiplier ->
keep selection -> backbones on kept inputs). Decoding / NMS is post-processing and is not part
of the counted or timed forward.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from mjpbench.data.sample import Sample
from mjpbench.errors import InputError
from mjpbench.measure.flops import FlopReport, count_macs, count_parameters, mean_report
from mjpbench.measure.latency import LatencyReport, measure_latency
from mjpbench.model.batch import Batch, collate
from mjpbench.model.design import MJPDesign
from mjpbench.model.keep import check_ratio
from mjpbench.model.mjp_model import DropFractions, MJPModel, check_task
from mjpbench.model.predictor import check_views
from mjpbench.presets import Preset, get_preset


@dataclass
class MeasureResult:
    """Everything `mjpbench measure` reports (MACs in units of 1, times in ms)."""

    preset: str
    task: str
    ratio: float
    views: int
    selection: str
    mode: str
    counter: str
    source: str
    num_samples: int
    flops: FlopReport
    flops_per_sample: list[float]
    params: dict[str, int]
    drop: dict[str, float]
    latency: LatencyReport | None = None
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if self.latency is not None:
            d["latency"].pop("samples_ms", None)
        d["gflops"] = self.flops.gflops
        return d


def load_samples(preset: Preset, num: int, data: str | Path | None = None, seed: int = 0) -> list[Sample]:
    """`num` samples: synthetic set `seed` indices 0.. by default, else the dataroot's first ones
    (cycling when it holds fewer than `num`)."""
    if num < 1:
        raise InputError(f"samples: must be at least 1, got {num}")
    if data is None:
        from mjpbench.synth import generate_sample

        return [generate_sample(preset, seed, i) for i in range(num)]
    from mjpbench.data.nuscenes import load_sample, read_dataroot

    db = read_dataroot(data)
    available = len(db.tables["sample"])
    if available == 0:
        raise InputError(f"{data}: the dataroot holds no samples")
    sensors = preset.sensors
    return [load_sample(db, i % available, sensors.lidar_sweeps, sensors.lidar_sweep_stride) for i in range(num)]


def _forward_fn(ratio: float, mode: str, selection: str, drops: list[DropFractions] | None = None):  # noqa: ANN202
    """Tensor-only forward for one sample (what the counters trace); each call's realized drop
    is appended to `drops` when given, so counting also yields the drop without a second pass."""

    def fn(model: nn.Module, images: Tensor, intr: Tensor, aug: Tensor, c2l: Tensor, l2e: Tensor, points: Tensor) -> tuple[Tensor, ...]:
        batch = Batch(images=images, intrinsics=intr, img_aug=aug, camera_to_lidar=c2l, points=[points], lidar_to_ego=l2e)
        out = model(batch, ratio, mode=mode, selection=selection)
        if drops is not None:
            drops.append(out.drop)
        return out.tensors()

    return fn


def _tensors_of(batch: Batch) -> tuple[Tensor, ...]:
    return (batch.images, batch.intrinsics, batch.img_aug, batch.camera_to_lidar, batch.lidar_to_ego, batch.points[0])


def _check_device(device: str) -> torch.device:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise InputError(f"device: not a torch device: {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device: {device!r} requested but CUDA is not available")
    return dev


def forward_mode(ratio: float, threshold: bool) -> str:
    """"off" for the anchor (ratio 0, top-k), "hard" for the inference path otherwise."""
    return "off" if ratio == 0.0 and not threshold else "hard"


def measure_model(
    preset: str | Preset,
    task: str = "det",
    ratio: float = 0.0,
    samples: int = 4,
    data: str | Path | None = None,
    counter: str = "fvcore",
    repeats: int = 10,
    warmup: int = 2,
    views: int = 1,
    threshold: bool = False,
    seed: int = 0,
    latency: bool = True,
    device: str = "cpu",
    model: MJPModel | None = None,
    loaded: Sequence[Sample] | None = None,
    design: MJPDesign | None = None,
) -> MeasureResult:
    """Measure one configuration (see the module docstring). `model` / `loaded` reuse a built
    model and loaded samples (benchmarks measuring several ratios); `design` builds an MJP design
    variant's model (its predictor) when no `model` is given."""
    preset_obj = get_preset(preset) if isinstance(preset, str) else preset
    task = check_task(task)
    ratio = check_ratio(ratio)
    views = check_views(views)
    if counter not in ("fvcore", "torch"):
        raise InputError(f"counter: must be 'fvcore' or 'torch', got {counter!r}")
    if repeats < 1:
        raise InputError(f"repeats: must be at least 1, got {repeats}")
    if loaded is None and samples < 1:
        raise InputError(f"samples: must be at least 1, got {samples}")
    selection = "threshold" if threshold else "topk"
    mode = forward_mode(ratio, threshold)
    dev = _check_device(device)
    if model is None:
        torch.manual_seed(seed)
        model = MJPModel(preset_obj, task, views, design=design)
    model = model.to(dev).eval()
    sample_list = list(loaded) if loaded is not None else load_samples(preset_obj, samples, data, seed)
    batches = [collate([s], preset_obj, with_targets=False).to(dev) for s in sample_list]

    reports: list[FlopReport] = []
    drops: list[DropFractions] = []
    with torch.no_grad():
        for batch in batches:
            calls: list[DropFractions] = []
            reports.append(count_macs(model, _forward_fn(ratio, mode, selection, calls), _tensors_of(batch), counter))
            drops.append(calls[-1])  # the forward is deterministic in eval mode: any call's drop
    n = len(drops)
    drop = {k: sum(getattr(d, k) for d in drops) / n for k in ("voxels", "points", "tokens")}

    lat: LatencyReport | None = None
    if latency:
        cycle = itertools.cycle(batches)

        def run() -> object:
            return model(next(cycle), ratio, mode=mode, selection=selection)

        lat = measure_latency(model, [run], repeats=repeats, warmup=warmup, device=dev, includes_predictor=[mode != "off"])[0]
    return MeasureResult(
        preset=preset_obj.name,
        task=task,
        ratio=ratio,
        views=views,
        selection=selection,
        mode=mode,
        counter=counter,
        source="synthetic" if data is None and loaded is None else str(data or "given samples"),
        num_samples=n,
        flops=mean_report(reports),
        flops_per_sample=[r.total for r in reports],
        params=count_parameters(model),
        drop=drop,
        latency=lat,
        notes=[
            "GFLOPs are MACs (one multiply-accumulate = one FLOP), averaged over the samples",
            "'other' = voxelization, frustum geometry and keep selection (outside the nine modules)",
            "decoding / NMS is post-processing and not included",
        ],
    )
