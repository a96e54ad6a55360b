"""Benchmark: does `torch.compile` fuse a sparse conv's gather into its reduction well enough to beat
today's gather-GEMM-reduce on CPU?

At the small preset's widths (5-64 channels) the sparse encoder is bound by moving rows, not by
its GEMMs (`sparse_speed.py`: per-layer `torch.mm` at each layer's own shape would bring the
whole encoder to ~58 % of the 1024² mm's GMAC/s; it reaches ~13-15 %). A fused kernel that reads
each neighbour's row straight into the multiply-accumulate, with no gathered buffer and no
product buffer, is what TorchSparse and spconv write in C++/CUDA. The one way to get such a kernel
from pure torch is inductor: this writes the submanifold conv as
`(features_padded[table].unsqueeze(-1) * weight).sum((1, 2))` over the (V, K) neighbour table of
`im2col_dataflow.py` (a zero row for absent neighbours), compiles it once with dynamic shapes, and
times it on every distinct submanifold layer of the encoder's real kernel maps (batch 2, one thread,
no grad) against today's `_fast_forward` and the same expression in eager mode (which materialises
every (V, K, C_in, C_out) product). Needs a C++ compiler (inductor's CPU backend); prints the compile time.

    .venv/bin/python benchmarks/compiled_gather_reduce.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def gather_reduce(padded: torch.Tensor, table: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """(V, C_out): sum over offsets k and channels c of padded[table[v, k], c] * weight[k, c, :]."""
    return (padded[table].unsqueeze(-1) * weight.unsqueeze(0)).sum((1, 2))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    import mjpbench.model.lidar.sparse_conv as sc
    from im2col_dataflow import neighbour_table
    from sparse_speed import _median_ms, captured_conv_calls

    compiled = torch.compile(gather_reduce, dynamic=True)
    calls = captured_conv_calls(2)
    print("== distinct submanifold convs of the small preset's sparse encoder, batch 2, one thread, "
          "no grad, medians (ms) ==")
    print(f"{'C_in->C_out':>12} {'sites':>7} {'pairs':>7} {'today':>7} {'compiled':>9} {'eager':>7} "
          f"{'compile s':>9}  max rel diff")
    seen: set[tuple[int, int, int]] = set()
    totals = [0.0, 0.0]
    with torch.no_grad():
        for features, weight, kmap in calls:
            shape = (int(weight.shape[1]), int(weight.shape[2]), int(features.shape[0]))
            if kmap.identity_offset is None or shape in seen:
                continue
            seen.add(shape)
            table = neighbour_table(kmap)
            padded = torch.cat([features, features.new_zeros(1, features.shape[1])])
            reference = sc._fast_forward(features, weight, kmap)
            t0 = time.perf_counter()
            out = compiled(padded, table, weight)
            compile_s = time.perf_counter() - t0
            diff = float((out - reference).norm() / reference.norm().clamp(min=1e-30))
            today = _median_ms(lambda: sc._fast_forward(features, weight, kmap), args.repeats)
            fused = _median_ms(lambda: compiled(padded, table, weight), args.repeats)
            eager = _median_ms(lambda: gather_reduce(padded, table, weight), args.repeats)
            totals = [totals[0] + today, totals[1] + fused]
            print(f"{shape[0]:>5}->{shape[1]:<6} {shape[2]:>7} {kmap.num_pairs:>7} {today:>7.2f} {fused:>9.2f} "
                  f"{eager:>7.2f} {compile_s:>9.1f}  {diff:.1e}")
    print(f"total over these layers: today {totals[0]:.1f} ms, compiled {totals[1]:.1f} ms "
          f"(compiled {totals[0] / totals[1]:.2f}x today's speed)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
