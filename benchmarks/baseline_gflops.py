"""GFLOPs (MACs, fvcore) of every baseline at a few knobs, one-shot on an untrained model.

MACs do not depend on trained weights for the model methods (only on the pruned shapes), and for
the input references only through which units are kept, so this shows the compute each knob
buys before any training. It also prints the share of the anchor's MACs that channel pruning
can reach (`prunable_fraction`) and, for magnitude pruning, the theoretical non-zero MACs.

    .venv/bin/python benchmarks/baseline_gflops.py --preset small --knobs 0.3,0.5,0.7
"""

from __future__ import annotations

import argparse
import copy

import torch

from mjpbench.measure.run import load_samples, measure_model
from mjpbench.methods import METHODS
from mjpbench.methods import magnitude as mag
from mjpbench.methods.channel_pruning import prunable_fraction
from mjpbench.methods.registry import RunContext
from mjpbench.model.batch import collate
from mjpbench.model.mjp_model import MJPModel
from mjpbench.presets import get_preset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--task", default="det")
    parser.add_argument("--knobs", default="0.3,0.5,0.7")
    parser.add_argument("--samples", type=int, default=2)
    parser.add_argument("--methods", default=",".join(m for m in METHODS if m != "mjp"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    preset = get_preset(args.preset)
    samples = load_samples(preset, args.samples)
    torch.manual_seed(0)
    anchor = MJPModel(preset, args.task).eval()
    ctx = RunContext(preset=preset, task=args.task, ratio=0.5, views=1, seed=0, selection="topk", run_dir=None,  # type: ignore[arg-type]
                     anchors=None, train_data=samples, val_data=samples)  # type: ignore[arg-type]

    def gflops(model: MJPModel, ratio: float = 0.0) -> tuple[float, dict[str, float]]:
        r = measure_model(preset, args.task, ratio, model=model, loaded=samples, latency=False)
        return r.flops.gflops, r.flops.by_module

    base, by_module = gflops(anchor)
    mjp_half, _ = gflops(anchor, 0.5)
    print(f"preset {args.preset}, task {args.task}, {args.samples} synthetic samples; GFLOPs are MACs (fvcore)")
    print(f"anchor {base:.4f}   MJP predictor path at r=0.5 (untrained predictor) {mjp_half:.4f}")
    print(f"share of anchor MACs in channel-prunable parts (fuser, BEV encoder, head, DeiT): {prunable_fraction(by_module):.3f}")
    knobs = [float(k) for k in args.knobs.split(",")]
    macs = mag.layer_macs(anchor, [collate([s], preset, with_targets=False) for s in samples[:1]])
    for name in args.methods.split(","):
        method = METHODS[name]
        cells = []
        for knob in knobs:
            pruned = method.apply_knob(copy.deepcopy(anchor), knob, ctx)  # type: ignore[attr-defined]
            g, _ = gflops(pruned.model, pruned.ratio if pruned.mode != "off" else 0.0)
            cell = f"k={knob:.2f}: {g:.4f} ({g / base:.3f}x)"
            if name == "magnitude":
                nonzero = g - mag.zero_macs(pruned.model, macs) / 1e9
                cell += f" nonzero(theoretical) {nonzero:.4f}"
            cells.append(cell)
        print(f"{name:10s} " + " | ".join(cells))


if __name__ == "__main__":
    main()
