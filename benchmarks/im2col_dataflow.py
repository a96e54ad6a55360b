"""Benchmark: would an im2col ("neighbour table") dataflow beat the sparse convs' gather-GEMM-reduce?

Issue 12 lists, for layers with many pairs per output site, an im2col gather [N_out, K * C_in]
and one GEMM with no scatter. For every submanifold conv of the small preset's sparse encoder
(its real kernel maps, batch 2, captured in one forward) this times, on one thread, today's path
(`_fast_forward`, and `_SparseConvFunction` forward + backward) against an im2col path: a (V, K)
neighbour table with a zero row for absent neighbours, forward = gather + one GEMM, weight
gradient = im2colᵀ @ grad, input gradient = the same gather of the output gradients (a
submanifold map is symmetric: input j's neighbour at offset K - 1 - k is the output it feeds at k)
+ one GEMM with the offset-flipped, transposed weights. Prints per layer the neighbours per site,
the milliseconds of both, the largest relative L2 difference of output and gradients, and the
totals' ratios (> 1: im2col faster).

    .venv/bin/python benchmarks/im2col_dataflow.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def neighbour_table(kmap) -> torch.Tensor:
    """(V, K) int64: the input site each output site reads at each offset, V (a zero row) if none."""
    from mjpbench.model.lidar.sparse_conv import _offset_of_pairs

    n_sites, n_offsets = int(kmap.in_coords.shape[0]), kmap.num_offsets
    table = torch.full((n_sites * n_offsets,), n_sites, dtype=torch.long)
    table[kmap.out_idx * n_offsets + _offset_of_pairs(kmap.bounds, torch.device("cpu"))] = kmap.in_idx
    table = table.view(n_sites, n_offsets)
    table[:, kmap.identity_offset] = torch.arange(n_sites)
    return table


def _im2col(rows: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    padded = torch.cat([rows, rows.new_zeros(1, rows.shape[1])])
    return padded.index_select(0, table.view(-1)).view(table.shape[0], -1)


class Im2colConv(torch.autograd.Function):
    @staticmethod
    def forward(ctx, features, weight, table):
        ctx.save_for_backward(features, weight, table)
        return _im2col(features, table) @ weight.reshape(-1, weight.shape[2])

    @staticmethod
    def backward(ctx, grad):
        features, weight, table = ctx.saved_tensors
        grad_w = (_im2col(features, table).t() @ grad).view(weight.shape)
        grad_in = _im2col(grad, table) @ weight.flip(0).transpose(1, 2).reshape(-1, weight.shape[1])
        return grad_in, grad_w, None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    import mjpbench.model.lidar.sparse_conv as sc
    from sparse_speed import _median_ms, captured_conv_calls

    calls = captured_conv_calls(2)

    print("== submanifold convs of the small preset's sparse encoder, batch 2, one thread, medians (ms) ==")
    print(f"{'C_in->C_out':>12} {'sites':>7} {'nbr/site':>8} {'fwd today':>9} {'fwd im2col':>10} "
          f"{'f+b today':>9} {'f+b im2col':>10}  max rel diff")
    totals = [0.0, 0.0, 0.0, 0.0]
    for features, weight, kmap in calls:
        if kmap.identity_offset is None:
            continue
        table = neighbour_table(kmap)
        f, w = features.clone().requires_grad_(), weight.clone().requires_grad_()
        seed = torch.randn(features.shape[0], weight.shape[2], generator=torch.Generator().manual_seed(0))

        def today() -> tuple[torch.Tensor, ...]:
            f.grad = w.grad = None
            out = sc._SparseConvFunction.apply(f, w, kmap)
            out.backward(seed)
            return out.detach(), f.grad, w.grad

        def im2col() -> tuple[torch.Tensor, ...]:
            f.grad = w.grad = None
            out = Im2colConv.apply(f, w, table)
            out.backward(seed)
            return out.detach(), f.grad, w.grad

        diff = max(float((a - b).norm() / b.norm().clamp(min=1e-30)) for a, b in zip(im2col(), today()))
        with torch.no_grad():
            times = [_median_ms(lambda: sc._fast_forward(features, weight, kmap), args.repeats),
                     _median_ms(lambda: Im2colConv.apply(features, weight, table), args.repeats)]
        times += [_median_ms(today, args.repeats), _median_ms(im2col, args.repeats)]
        totals = [t + s for t, s in zip(totals, times)]
        print(f"{int(weight.shape[1]):>5}->{int(weight.shape[2]):<6} {int(features.shape[0]):>7} "
              f"{kmap.num_pairs / features.shape[0]:>8.1f} {times[0]:>9.2f} {times[1]:>10.2f} "
              f"{times[2]:>9.2f} {times[3]:>10.2f}  {diff:.1e}")
    print(f"total: forward {totals[0]:.1f} vs {totals[1]:.1f} ms (im2col {totals[0] / totals[1]:.2f}x), "
          f"forward + backward {totals[2]:.1f} vs {totals[3]:.1f} ms (im2col {totals[2] / totals[3]:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
