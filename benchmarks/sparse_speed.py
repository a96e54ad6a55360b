"""Benchmark: the sparse LiDAR encoder's throughput on the small preset's real kernel maps.

One batch of synthetic scenes (batch 2 by default, the small preset's training batch) is
voxelized and passed through MeanVFE; then, on one thread:

* forward (eval, no grad, kernel-map construction included) of the SparseEncoder, interleaved
  with `torch.mm` on 1024 x 1024 float32 matrices in the same process: the encoder's GMAC/s
  (sparse-conv MACs = sum over layers of pairs x C_in x C_out) as a share of the mm's
  (target >= 40 %, aim 50 %);
* per layer: time, GMAC/s, and `torch.mm` GMAC/s at that layer's per-offset GEMM shape (at 16
  channels even a dense GEMM is memory-bound, so the 1024^2 figure is not the only yardstick);
* forward + backward (train mode, loss = mean of squares) median.

With `--against REV` it also times forward and forward + backward of REV's encoder (a git
worktree, see `against.py`) against the current tree's, alternating processes round by round,
and prints the speedups (target for forward + backward: >= 2x against 9360381).

    .venv/bin/python benchmarks/sparse_speed.py [--repeats 15] [--batch 2] [--against 9360381 --rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def apply_runtime_settings() -> None:
    """What the CLI does before any work (`mjpbench.runtime`), where the tree has it: a worker on
    an older revision runs as that revision's CLI did."""
    try:
        from mjpbench.runtime import tune_allocator
    except ImportError:
        return
    tune_allocator()


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def _encoder_and_input(batch_size: int):
    """The small preset's encoder (seeded init) and one batch of VFE features (APIs that exist
    at every revision this benchmark compares against)."""
    from mjpbench.model.batch import collate
    from mjpbench.model.mjp_model import MJPModel
    from mjpbench.presets import SMALL
    from mjpbench.synth import generate_sample

    torch.manual_seed(0)
    model = MJPModel(SMALL, "det")
    batch = collate([generate_sample(SMALL, seed=0, index=i) for i in range(batch_size)], SMALL)
    voxels = model.voxelize(batch)
    with torch.no_grad():
        sparse = model.voxel_encoder(voxels)
    return model.sparse_encoder, sparse, len(voxels)


def _with_features(sparse, features):
    return type(sparse)(features, sparse.coords, sparse.spatial_shape, sparse.batch_size)


def time_encoder(batch_size: int, repeats: int) -> dict[str, float]:
    """Forward (eval, no grad) and forward + backward (train) medians in ms, and the MACs."""
    encoder, sparse, n_voxels = _encoder_and_input(batch_size)

    def forward() -> None:
        encoder.eval()
        with torch.no_grad():
            encoder(_with_features(sparse, sparse.features))

    def forward_backward() -> None:
        encoder.train()
        # the VFE's output needs no gradient, as in training
        encoder(_with_features(sparse, sparse.features)).square().mean().backward()

    fwd = _median_ms(forward, repeats)
    macs = int(encoder.last_macs)
    state = {k: v.clone() for k, v in encoder.state_dict().items()}
    both = _median_ms(forward_backward, repeats)
    encoder.load_state_dict(state)  # BN running stats moved in training; restore for a clean module
    return {"forward_ms": fwd, "forward_backward_ms": both, "macs": macs, "voxels": n_voxels}


def mm_gmacs(n: int, repeats: int, m: int | None = None, k: int | None = None) -> float:
    """torch.mm GMAC/s on (m, k) @ (k, n) float32 (square n x n x n by default)."""
    m = n if m is None else m
    k = n if k is None else k
    a, b = torch.randn(m, k), torch.randn(k, n)
    return m * k * n / (_median_ms(lambda: a @ b, repeats) / 1e3) / 1e9


def captured_conv_calls(batch_size: int) -> list[tuple[torch.Tensor, torch.Tensor, object]]:
    """(input features, weight, kernel map) of every sparse conv of one encoder forward on the
    small preset's real input, recorded at `sparse_conv.gather_gemm_scatter`."""
    import mjpbench.model.lidar.sparse_conv as sc

    encoder, sparse, _ = _encoder_and_input(batch_size)
    calls: list[tuple[torch.Tensor, torch.Tensor, object]] = []
    plain = sc.gather_gemm_scatter

    def capture(features, weight, kmap):
        calls.append((features.detach(), weight.detach(), kmap))
        return plain(features, weight, kmap)

    sc.gather_gemm_scatter = capture
    try:
        with torch.no_grad():
            encoder.eval()(sparse)
    finally:
        sc.gather_gemm_scatter = plain
    return calls


def per_layer(batch_size: int, repeats: int) -> list[dict[str, float]]:
    """Each sparse conv's forward on its real kernel map (features captured in one forward)."""
    from mjpbench.model.lidar.sparse_conv import gather_gemm_scatter as plain

    calls = captured_conv_calls(batch_size)
    rows = []
    with torch.no_grad():
        for features, weight, kmap in calls:
            c_in, c_out = int(weight.shape[1]), int(weight.shape[2])
            macs = kmap.num_pairs * c_in * c_out
            ms = _median_ms(lambda: plain(features, weight, kmap), repeats)
            per_offset = max(1, kmap.num_pairs // kmap.num_offsets)
            rows.append({
                "kind": kmap.signature[0], "c_in": c_in, "c_out": c_out, "sites": int(kmap.out_coords.shape[0]),
                "pairs": kmap.num_pairs, "ms": ms, "gmacs": macs / ms / 1e6,
                "mm_same_shape_gmacs": mm_gmacs(c_out, repeats, m=per_offset, k=c_in),
            })
    return rows


def gradient_accuracy(batch_size: int) -> dict[str, float]:
    """Parameter gradients of the train-mode encoder (loss: sum of sin of the BEV output) from the
    fast path and from the plain per-offset loop (the textbook ops of earlier revisions), both in
    float32, against the plain loop in float64: the largest relative L2 error of a parameter's
    gradient. Twenty layers of batch-statistics BatchNorm amplify float32 rounding, so neither
    float32 path matches the other to 1e-5 (each layer alone does, see the tests)."""
    import copy

    import mjpbench.model.lidar.sparse_conv as sc

    encoder, sparse, _ = _encoder_and_input(batch_size)
    encoder.train()

    def grads(model, features, plain: bool) -> dict[str, torch.Tensor]:
        fast = sc.gather_gemm_scatter
        if plain:
            sc.gather_gemm_scatter = sc._gather_gemm_scatter
        try:
            model(_with_features(sparse, features)).double().sin().sum().backward()
        finally:
            sc.gather_gemm_scatter = fast
        return {n: p.grad.double() for n, p in model.named_parameters()}

    truth = grads(copy.deepcopy(encoder).double(), sparse.features.double(), plain=True)
    results = {"fast_float32": grads(copy.deepcopy(encoder), sparse.features, plain=False),
               "plain_float32": grads(copy.deepcopy(encoder), sparse.features, plain=True)}

    def worst(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
        return max(float((a[n] - b[n]).norm() / b[n].norm()) for n in b if float(b[n].norm()) > 1e-3)

    return {"fast32_vs_float64": worst(results["fast_float32"], truth),
            "plain32_vs_float64": worst(results["plain_float32"], truth),
            "fast32_vs_plain32": worst(results["fast_float32"], results["plain_float32"])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--against", default=None, help="git revision to time side by side (e.g. 9360381)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating old/new processes with --against")
    parser.add_argument("--default-allocator", action="store_true",
                        help="skip the CLI's allocator setting (mjpbench.runtime), to measure what it buys")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not args.default_allocator:
        apply_runtime_settings()
    if args.worker:
        print(json.dumps(time_encoder(args.batch, args.repeats)))
        return 0
    from against import check_against

    if not check_against(args.against):
        return 2

    enc = time_encoder(args.batch, args.repeats)
    mm = mm_gmacs(1024, args.repeats)
    enc_gmacs = enc["macs"] / enc["forward_ms"] / 1e6
    allocator = "glibc defaults" if args.default_allocator else "the CLI's allocator setting"
    print(f"== sparse encoder, small preset, batch {args.batch} ({enc['voxels']} voxels), one thread, {allocator} ==")
    print(f"forward {enc['forward_ms']:.1f} ms for {enc['macs'] / 1e9:.3f} GMAC = {enc_gmacs:.1f} GMAC/s; "
          f"torch.mm 1024^2 {mm:.1f} GMAC/s in the same process: {100 * enc_gmacs / mm:.0f} % (target >= 40 %)")
    print(f"forward + backward {enc['forward_backward_ms']:.1f} ms")
    acc = gradient_accuracy(args.batch)
    print(f"gradients (train mode, largest relative L2 error of a parameter): fast float32 vs float64 "
          f"{acc['fast32_vs_float64']:.1e}, plain loop float32 vs float64 {acc['plain32_vs_float64']:.1e}, "
          f"fast vs plain float32 {acc['fast32_vs_plain32']:.1e}")
    print("   layer     C_in C_out   sites    pairs      ms  GMAC/s  mm@shape GMAC/s")
    for row in per_layer(args.batch, args.repeats):
        print(f"   {row['kind']:<8} {row['c_in']:5d} {row['c_out']:5d} {row['sites']:7d} {row['pairs']:8d} "
              f"{row['ms']:7.2f} {row['gmacs']:7.1f} {row['mm_same_shape_gmacs']:10.1f}")
    if args.against is not None:
        from against import compare_revisions

        worker_args = ["--worker", "--batch", str(args.batch), "--repeats", str(args.repeats)]
        runs = compare_revisions(args.against, __file__, worker_args, args.rounds)
        print(f"== against {args.against}: {args.rounds} alternating rounds, medians of round medians ==")
        for key in ("forward_ms", "forward_backward_ms"):
            old = statistics.median(r[key] for r in runs[args.against])
            new = statistics.median(r[key] for r in runs["current"])
            print(f"{key:<20} {args.against}: {old:7.1f}  current: {new:7.1f}  speedup {old / new:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
