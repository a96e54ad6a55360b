"""Benchmark: does the hard DeiT path's cost fall with the dropped-token fraction?

For each preset, times the camera backbone on one sample (6 camera images, batch 1) with no
pruning and with 50 % of the sample's tokens dropped by top-k, for two keep patterns:

* random: top-k of random scores, so every camera keeps about half of its tokens;
* skewed: the kept share differs by camera (front ~90 %, back ~10 %), as a real predictor's
  mask does, which is where padding the attention to the longest camera costs most;

and for both hard layouts of the ragged batch ("padded" to the longest image with a key mask,
"packed" rows with a per-image attention loop; "auto" picks one by the padding waste).
Variants run interleaved in rotating order, repeat after repeat, so machine load hits them
alike; figures are the median and p90 per variant, and the ratio to the unpruned median.
MACs come from torch.utils.flop_counter (FLOPs / 2) with attention run as explicit matmuls
(`explicit_attention`), since the counter has no formula for the CPU flash-attention kernel.

    .venv/bin/python benchmarks/deit_token_skip.py --preset small --repeats 30
    .venv/bin/python benchmarks/deit_token_skip.py --preset paper --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

from mjpbench.model.camera.deit import DeiT, explicit_attention
from mjpbench.model.keep import select_keep
from mjpbench.presets import get_preset


def _keep_patterns(cameras: int, tokens: int, ratio: float, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    random_scores = torch.rand(1, cameras * tokens, generator=g)
    # Skewed: camera c's scores are shifted so its kept share runs from high to low.
    bias = torch.linspace(0.45, -0.45, cameras).repeat_interleave(tokens)
    skewed_scores = random_scores + bias
    return {
        "random": select_keep(random_scores, ratio).view(cameras, tokens),
        "skewed": select_keep(skewed_scores, ratio).view(cameras, tokens),
    }


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def run(preset_name: str, repeats: int, warmup: int, cameras: int, ratio: float, seed: int) -> list[dict]:
    """One row per variant: name, kept tokens per camera, MACs, median/p90 seconds, ratios."""
    preset = get_preset(preset_name)
    m = preset.model
    torch.manual_seed(seed)
    model = DeiT(preset.sensors.input_size, m.patch_size, m.deit_dim, m.deit_depth, m.deit_heads).eval()
    width, height = preset.sensors.input_size
    images = torch.randn(cameras, 3, height, width)
    patterns = _keep_patterns(cameras, model.num_tokens, ratio, seed)

    variants: list[tuple[str, str, torch.Tensor | None]] = [("0% dropped", "-", None)]
    for pattern, keep in patterns.items():
        for layout in ("padded", "packed"):
            variants.append((f"{ratio:.0%} {pattern}", layout, keep))

    def call(layout: str, keep: torch.Tensor | None) -> Callable[[], object]:
        def go() -> object:
            if layout != "-":
                model.hard_layout = layout  # type: ignore[assignment]
            return model(images, keep, hard=True)

        return go

    calls = [call(layout, keep) for _, layout, keep in variants]
    times: list[list[float]] = [[] for _ in variants]
    with torch.inference_mode():
        for _ in range(warmup):
            for fn in calls:
                fn()
        for rep in range(repeats):
            order = list(range(len(calls)))
            order = order[rep % len(order) :] + order[: rep % len(order)]
            for i in order:
                start = time.perf_counter()
                calls[i]()
                times[i].append(time.perf_counter() - start)
        macs = []
        for fn in calls:
            # torch's counter has no formula for the CPU flash-attention kernel: count the
            # same attention as explicit matmuls.
            with explicit_attention(model), FlopCounterMode(display=False) as counter:
                fn()
            macs.append(counter.get_total_flops() / 2)

    base = statistics.median(times[0])
    rows = []
    for (name, layout, keep), t, mac in zip(variants, times, macs):
        kept = keep.sum(dim=1).tolist() if keep is not None else [model.num_tokens] * cameras
        rows.append(
            {
                "preset": preset_name,
                "variant": name,
                "layout": layout,
                "kept_per_camera": kept,
                "gmacs": mac / 1e9,
                "median_s": statistics.median(t),
                "p90_s": _percentile(t, 0.9),
                "time_ratio": statistics.median(t) / base,
                "mac_ratio": mac / macs[0],
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", choices=["small", "paper", "both"], default="both")
    parser.add_argument("--repeats", type=int, default=None, help="default: 30 small, 3 paper")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--cameras", type=int, default=6)
    parser.add_argument("--ratio", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    names = ["small", "paper"] if args.preset == "both" else [args.preset]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1 x {args.cameras} cameras")
    header = f"{'preset':6} {'variant':12} {'layout':9} {'kept/camera':>22} {'GMACs':>8} {'median ms':>10} {'p90 ms':>9} {'time':>6} {'MACs':>6}"
    print(header)
    for name in names:
        repeats = args.repeats or (30 if name == "small" else 3)
        for row in run(name, repeats, args.warmup, args.cameras, args.ratio, args.seed):
            kept = row["kept_per_camera"]
            print(
                f"{row['preset']:6} {row['variant']:12} {row['layout']:9} {f'{min(kept)}..{max(kept)} of {sum(kept)}':>22} "
                f"{row['gmacs']:8.3f} {row['median_s'] * 1e3:10.1f} {row['p90_s'] * 1e3:9.1f} "
                f"{row['time_ratio']:6.2f} {row['mac_ratio']:6.2f}"
            )


if __name__ == "__main__":
    main()
