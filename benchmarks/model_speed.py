"""Model cost benchmark: paper-preset GFLOPs (MACs) at r = 0 and 0.5, small-preset latency ratio.

    .venv/bin/python benchmarks/model_speed.py [--samples N] [--repeats N] [--skip-paper] [--skip-small]
        [--device cpu] [--clock wall|process] [--threads N]

Prints:
* paper preset, det and seg: GFLOPs (MACs, fvcore) of the anchor (mode off) and of r = 0.5 on the
  inference path (predictor + index multiplier included), averaged over synthetic samples, beside
  the paper's anchors 652.4 (det) / 683.8 (seg) and its -35 % at r = 0.5 (target: >= 35 %);
* small preset: latency median of r = 0.5 against r = 0 (both with the predictor) and against the
  anchor, interleaved in one run (target: <= 0.70), with the sparse encoder's own ratio (target:
  <= 0.6) and the per-module medians;
* the fvcore and torch counters' totals on the small preset at r = 0.5 (must agree within 2 %).
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch

from mjpbench.measure.flops import MODULE_NAMES, count_macs
from mjpbench.measure.latency import measure_latency
from mjpbench.measure.run import _forward_fn, _tensors_of, load_samples, measure_model
from mjpbench.model.batch import collate
from mjpbench.model.mjp_model import MJPModel
from mjpbench.presets import PAPER, SMALL
from mjpbench.runtime import tune_allocator

PAPER_ANCHOR = {"det": 652.4, "seg": 683.8}


def paper_flops(samples: int, device: str) -> None:
    print(f"== paper preset GFLOPs (MACs, fvcore convention), mean of {samples} synthetic samples ==")
    t0 = time.time()
    loaded = load_samples(PAPER, samples)
    for task in ("det", "seg"):
        torch.manual_seed(0)
        model = MJPModel(PAPER, task)
        anchor = measure_model(PAPER, task, 0.0, latency=False, model=model, loaded=loaded, device=device)
        pruned = measure_model(PAPER, task, 0.5, latency=False, model=model, loaded=loaded, device=device)
        a, p = anchor.flops.total / 1e9, pruned.flops.total / 1e9
        print(f"{task}: anchor {a:.1f} GFLOPs (paper {PAPER_ANCHOR[task]})  r=0.5 {p:.1f}  reduction {100 * (1 - p / a):.1f} %"
              f"  (paper det -35 %; realized drop voxels {pruned.drop['voxels']:.3f} tokens {pruned.drop['tokens']:.3f})")
        print("   module            anchor    r=0.5")
        for name in (*MODULE_NAMES, "other"):
            print(f"   {name:<16} {anchor.flops.by_module[name] / 1e9:8.2f} {pruned.flops.by_module[name] / 1e9:8.2f}")
        print(f"   params {anchor.params['total'] / 1e6:.1f} M; uncounted ops: {pruned.flops.unsupported_ops or 'none'}")
    print(f"(paper FLOPs took {time.time() - t0:.0f} s)")


def small_latency(samples: int, repeats: int, device: str, clock_name: str) -> None:
    clock = time.process_time if clock_name == "process" else time.perf_counter
    print(f"== small preset latency, batch 1, {samples} synthetic samples cycled, {repeats} interleaved rounds, "
          f"clock: {'process CPU time' if clock_name == 'process' else 'wall'} ==")
    torch.manual_seed(0)
    dev = torch.device(device)
    model = MJPModel(SMALL, "det").to(dev).eval()
    batches = [collate([s], SMALL, with_targets=False).to(dev) for s in load_samples(SMALL, samples)]
    configs = [("anchor (off)", 0.0, "off"), ("r=0", 0.0, "hard"), ("r=0.5", 0.5, "hard")]
    runs = []
    for _, ratio, mode in configs:
        cycle = itertools.cycle(batches)
        runs.append(lambda cycle=cycle, ratio=ratio, mode=mode: model(next(cycle), ratio, mode=mode))
    reports = measure_latency(model, runs, repeats=repeats, warmup=2, device=dev, clock=clock)
    print(f"device: {reports[0].device}; voxelization included; predictor included except in the anchor")
    header = "   module           " + "".join(f"{name:>14}" for name, _, _ in configs)
    print(header)
    for name in (*MODULE_NAMES, "other"):
        print(f"   {name:<16} " + "".join(f"{r.by_module_median_ms[name]:14.1f}" for r in reports))
    print("   total median     " + "".join(f"{r.median_ms:14.1f}" for r in reports))
    print("   total p90        " + "".join(f"{r.p90_ms:14.1f}" for r in reports))
    off, zero, half = reports
    print(f"latency(r=0.5) / latency(r=0) = {half.median_ms / zero.median_ms:.3f}  (target <= 0.70; paper 0.69)")
    print(f"latency(r=0.5) / latency(anchor) = {half.median_ms / off.median_ms:.3f}")
    se = half.by_module_median_ms["sparse_encoder"] / zero.by_module_median_ms["sparse_encoder"]
    print(f"sparse encoder time at half the voxels / all voxels = {se:.3f}  (target <= 0.6)")

    inputs = _tensors_of(batches[0])
    fn = _forward_fn(0.5, "hard", "topk")
    fv, tc = count_macs(model, fn, inputs, "fvcore"), count_macs(model, fn, inputs, "torch")
    print(f"small r=0.5 GFLOPs: fvcore {fv.total / 1e9:.4f}, torch {tc.total / 1e9:.4f} "
          f"(difference {100 * abs(fv.total - tc.total) / fv.total:.3f} %)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--skip-paper", action="store_true")
    parser.add_argument("--skip-small", action="store_true")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--clock", choices=("wall", "process"), default="wall",
                        help="process: CPU time of this process, robust when other jobs share the CPU")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    args = parser.parse_args()
    tune_allocator()  # as the CLI does before any work
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    if not args.skip_small:
        small_latency(args.samples, args.repeats, args.device, args.clock)
    if not args.skip_paper:
        paper_flops(args.samples, args.device)


if __name__ == "__main__":
    main()
