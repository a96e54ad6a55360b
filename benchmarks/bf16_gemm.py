"""Benchmark: would bfloat16 GEMMs (AMX on this CPU) speed up the sparse encoder's convolutions?

Times, on one thread, the per-offset GEMMs of the small preset's sparse-conv layers (rows =
pairs / 14 offsets, C_in = C_out = 8, 16, 32, 64: the shapes `results/speed/sparse_speed.txt`
lists) and `torch.mm` on 1024 x 1024 matrices, in float32 and in bfloat16, alternating the two
dtypes round by round; prints the GMAC/s of each and the bf16 / fp32 speed ratio. On CPU,
`torch.mm` of bf16 inputs also returns bf16 (no float32-output GEMM, `mm(..., out_dtype=)`, on
CPU in torch 2.13), so the products themselves would be rounded to 8 bits of mantissa.

    .venv/bin/python benchmarks/bf16_gemm.py [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

# (pairs of the layer, channels) of the small-v1 encoder's submanifold layers
LAYERS: tuple[tuple[int, int], ...] = ((137457, 8), (283392, 16), (165088, 32), (73386, 64))
OFFSETS = 14  # a submanifold map's 27 offsets, the mirrored pairs batched: ~14 GEMMs per layer


def _once(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cases = [(f"{c}-channel layer", pairs // OFFSETS, c, c, OFFSETS) for pairs, c in LAYERS]
    cases.append(("mm 1024^2", 1024, 1024, 1024, 1))
    print(f"torch {torch.__version__}, one thread; {args.rounds} rounds alternating float32 / bfloat16, medians")
    print(f"{'shape':>18} {'rows':>7} {'K':>5} {'N':>5}  {'fp32 GMAC/s':>11} {'bf16 GMAC/s':>11}  bf16/fp32")
    for name, rows, k, n, reps in cases:
        data = {}
        for dtype in (torch.float32, torch.bfloat16):
            a, b = torch.randn(rows, k).to(dtype), torch.randn(k, n).to(dtype)
            data[dtype] = (a, b)
        times: dict[torch.dtype, list[float]] = {torch.float32: [], torch.bfloat16: []}
        for dtype in times:  # warm-up
            a, b = data[dtype]
            _once(lambda: [torch.mm(a, b) for _ in range(reps)])
        for _ in range(args.rounds):
            for dtype in times:
                a, b = data[dtype]
                times[dtype].append(_once(lambda: [torch.mm(a, b) for _ in range(reps)]))
        macs = rows * k * n * reps
        rate = {d: macs / statistics.median(t) / 1e9 for d, t in times.items()}
        print(f"{name:>18} {rows:>7} {k:>5} {n:>5}  {rate[torch.float32]:>11.1f} {rate[torch.bfloat16]:>11.1f}"
              f"  {rate[torch.bfloat16] / rate[torch.float32]:>8.2f}x")


if __name__ == "__main__":
    main()
