"""Benchmark: does the sparse encoder's time scale with the voxels it is given?

Voxelizes one LiDAR sweep (a synthetic scene from `mjpbench.synth.generate_sample`, or the real
nuScenes sample with --real), then times MeanVFE + SparseEncoder (batch 1, eval mode, no grad,
kernel-map construction included, voxelization excluded) on

* all voxels,
* half of the voxels chosen cell-wise, as MJP prunes: every cell of the predictor grid
  (`predictor_grid`, 1.6 x 1.6 x 2 m for the small preset) gets a random score and the voxels
  of the lowest-scoring cells are dropped until half are gone (top-k over voxels by their
  cell's score, like the index multiplier's rank mode), and
* a random half of the voxels, scattered one by one: the worst case for a sparse CNN, because
  a strided conv's output site survives as long as any of its up to 27 inputs does, so the
  deeper (wider, costlier) stages keep almost all their sites,
* the nearer half of the voxels (range in xy), the far half dropped: a spatially coherent,
  geometric pattern (the kind of region a content-aware predictor removes: far clutter),

interleaved in rotating order, repeat after repeat, so machine load hits all alike (the hard
skip: `Voxels.select`). Prints the median and p90 of each, the time ratio to all voxels
(the issue's target: <= 0.6 at half the voxels), and the sparse-conv
multiply-accumulates (sum over layers of pairs x C_in x C_out) of each. With --train it also
times a training step (forward + backward). Finally it times the paper preset's encoder on one
sample (a few repeats: that is a 1024 x 1024 x 81 grid on CPU).

    .venv/bin/python benchmarks/sparse_scaling.py --repeats 30
    .venv/bin/python benchmarks/sparse_scaling.py --repeats 30 --real --train
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from mjpbench.model.lidar import MeanVFE, SparseEncoder, Voxels, voxelize
from mjpbench.presets import Preset, get_preset

REAL_SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"


def load_points(preset: Preset, real: bool, seed: int) -> tuple[torch.Tensor, str]:
    """One sweep (N, 5) and a description of where it came from."""
    if real:
        files = sorted((REAL_SAMPLE / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))
        if not files:
            raise SystemExit(f"no real sample at {REAL_SAMPLE}")
        points = torch.from_numpy(np.fromfile(files[0], dtype=np.float32).reshape(-1, 5))
        return points, f"real nuScenes {files[0].name}"
    try:
        from mjpbench.synth import generate_sample
    except ImportError:
        return ground_and_boxes(seed), "random ground plane + boxes (mjpbench.synth not available)"
    sample = generate_sample(preset, seed=seed, index=0)
    points = torch.from_numpy(np.ascontiguousarray(sample.points, dtype=np.float32))
    return points, f"synthetic scene seed={seed} index=0"


def ground_and_boxes(seed: int, n: int = 30000) -> torch.Tensor:
    """Fallback cloud: a noisy ground disc with a few box-shaped objects."""
    gen = torch.Generator().manual_seed(seed)
    radius = torch.rand(n, generator=gen).sqrt() * 50
    angle = torch.rand(n, generator=gen) * 2 * torch.pi
    pts = torch.rand(n, 5, generator=gen)
    pts[:, 0], pts[:, 1] = radius * angle.cos(), radius * angle.sin()
    pts[:, 2] = -1.8 + 0.05 * torch.randn(n, generator=gen)
    boxes = []
    for k in range(12):
        box = torch.rand(800, 5, generator=gen)
        cx, cy = (torch.rand(2, generator=gen) * 60 - 30).tolist()
        box[:, 0], box[:, 1], box[:, 2] = cx + box[:, 0] * 4, cy + box[:, 1] * 2, -1.8 + box[:, 2] * 1.6
        boxes.append(box)
    return torch.cat([pts, *boxes])


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def interleaved(variants: dict[str, Callable[[], None]], repeats: int, warmup: int = 2) -> dict[str, list[float]]:
    """Seconds per call of each variant, run in turn (the order rotates every repeat)."""
    for fn in variants.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in variants}
    names = list(variants)
    for r in range(repeats):
        shift = r % len(names)
        for name in names[shift:] + names[:shift]:
            start = time.perf_counter()
            variants[name]()
            times[name].append(time.perf_counter() - start)
    return times


def cellwise_half(voxels: Voxels, preset: Preset, gen: torch.Generator) -> torch.Tensor:
    """Keep mask dropping the voxels of random predictor cells until half the voxels are gone."""
    cfg = preset.model
    nz, ny, nx = voxels.spatial_shape
    cw, ch, cz = cfg.predictor_grid
    factor = torch.tensor([nz // cz, ny // ch, nx // cw])
    cell = voxels.coords[:, 1:] // factor
    cell_id = (cell[:, 0] * ch + cell[:, 1]) * cw + cell[:, 2]
    score = torch.rand(cz * ch * cw, generator=gen)[cell_id]
    keep = torch.zeros(len(voxels), dtype=torch.bool)
    keep[torch.argsort(score, descending=True)[: len(voxels) // 2]] = True
    return keep


def near_half(voxels: Voxels, preset: Preset) -> torch.Tensor:
    """Keep mask of the half of the voxels nearest the sensor in xy."""
    cfg = preset.model
    lo = torch.tensor(cfg.point_range[1::-1])  # (y0, x0), matching coords[:, 2:] = (y, x)
    size = torch.tensor(cfg.voxel_size[1::-1])
    centre = (voxels.coords[:, 2:].double() + 0.5) * size + lo
    keep = torch.zeros(len(voxels), dtype=torch.bool)
    keep[torch.argsort(centre.norm(dim=1))[: len(voxels) // 2]] = True
    return keep


def random_half(voxels: Voxels, gen: torch.Generator) -> torch.Tensor:
    keep = torch.zeros(len(voxels), dtype=torch.bool)
    keep[torch.randperm(len(voxels), generator=gen)[: len(voxels) // 2]] = True
    return keep


def encoder_call(encoder: SparseEncoder, vfe: MeanVFE, voxels: Voxels, train: bool) -> Callable[[], None]:
    def forward() -> None:
        with torch.no_grad():
            encoder(vfe(voxels))

    def step() -> None:
        encoder.zero_grad(set_to_none=True)
        encoder(vfe(voxels)).square().mean().backward()

    return step if train else forward


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--real", action="store_true", help="use the real nuScenes sample's sweep")
    parser.add_argument("--train", action="store_true", help="also time a training step (fwd + bwd)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--paper-repeats", type=int, default=3, help="0 skips the paper-preset timing")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    preset = get_preset(args.preset)
    cfg = preset.model
    points, source = load_points(preset, args.real, args.seed)
    voxels = voxelize([points], cfg.point_range, cfg.voxel_size, cfg.max_points_per_voxel)
    gen = torch.Generator().manual_seed(args.seed)
    sets = {
        "all": voxels,
        "cell-half": voxels.select(cellwise_half(voxels, preset, gen)),
        "random-half": voxels.select(random_half(voxels, gen)),
        "near-half": voxels.select(near_half(voxels, preset)),
    }
    encoder, vfe = SparseEncoder.from_config(cfg).eval(), MeanVFE()

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device cpu")
    print(f"{source}: {len(points)} points; preset {preset.name}: {len(voxels)} voxels on {voxels.spatial_shape}")
    macs = {}
    for name, v in sets.items():
        with torch.no_grad():
            encoder(vfe(v))
        macs[name] = encoder.last_macs
    for name, v in sets.items():
        print(f"  {name:>11}: {len(v):6d} voxels, {v.num_kept_points:6d} points, sparse-conv GMACs "
              f"{macs[name] / 1e9:.3f} (x{macs[name] / macs['all']:.3f})")

    modes = [False, True] if args.train else [False]
    for train in modes:
        encoder.train(train)
        label = "train step (fwd+bwd)" if train else "forward (eval, no grad)"
        times = interleaved({name: encoder_call(encoder, vfe, v, train) for name, v in sets.items()}, args.repeats)
        med = {k: statistics.median(v) for k, v in times.items()}
        print(f"{label}, {args.repeats} interleaved repeats:")
        for name, values in times.items():
            print(f"  {name:>11}: median {med[name] * 1e3:8.1f} ms   p90 {percentile(values, 0.9) * 1e3:8.1f} ms"
                  f"   ratio to all {med[name] / med['all']:.3f}")
        print("  issue target: half the voxels <= 0.6 of the time")
    encoder.eval()

    if args.paper_repeats > 0:
        paper = get_preset("paper").model
        pv = voxelize([points], paper.point_range, paper.voxel_size, paper.max_points_per_voxel)
        paper_encoder = SparseEncoder.from_config(paper).eval()
        paper_call = encoder_call(paper_encoder, vfe, pv, False)
        times = interleaved({"paper": paper_call}, args.paper_repeats, warmup=1)["paper"]
        print(
            f"paper preset, one sample: {len(pv)} voxels on {pv.spatial_shape}, output "
            f"({paper_encoder.out_channels}, {paper_encoder.output_shape[1]}, {paper_encoder.output_shape[2]}), "
            f"{paper_encoder.last_macs / 1e9:.2f} GMACs, forward median {statistics.median(times) * 1e3:.0f} ms "
            f"over {args.paper_repeats} repeats"
        )


if __name__ == "__main__":
    main()
