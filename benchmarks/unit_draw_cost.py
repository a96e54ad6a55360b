"""Benchmark: what the per-sample uniform draw costs next to the model's forward.

Random thinning, MJP's coverage floor and its Gumbel-top-k draw one fixed uniform number per voxel
and camera token from a generator seeded by a hash of the sample's point cloud
(`mjpbench.model.unit_draw`). This times that draw (and the hash alone) interleaved with the run's
whole pruned forward, one thread, on the run's first held-out samples, so the latency ratios of
those designs can be read with the draw's share known.

    .venv/bin/python benchmarks/unit_draw_cost.py seg-small-mjp_ada3d_sample-r0.50-v1-s0-70e43de9
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from anchor_setup import fail  # noqa: E402


def main() -> None:
    from mjpbench.errors import InputError
    from mjpbench.final_model import final_model_path, load_final_model
    from mjpbench.measure.interleaved import held_out_batches, time_interleaved
    from mjpbench.model.unit_draw import cloud_key, uniform_unit_draws

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="run ids whose final model is under --work/runs")
    parser.add_argument("--work", type=Path, default=Path("runs"))
    parser.add_argument("--samples", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{'run':52s} {'forward ms':>10s} {'draw ms':>8s} {'share':>6s} {'hash ms':>8s} {'voxels':>7s}")
    for run in args.runs:
        path = final_model_path(args.work, run)
        if not path.is_file():
            fail(f"{path}: no final model for run {run!r}")
        try:
            final = load_final_model(path)
            batches = held_out_batches(final, args.samples, args.work)
        except InputError as err:
            fail(str(err))
        model = final.model
        with torch.no_grad():
            owners = [model.voxelize(b).coords[:, 0] for b in batches]
        n_cam, n_tok = batches[0].images.shape[1], model.camera_backbone.num_tokens

        def forward(i: int) -> object:
            return model(batches[i % len(batches)], final.ratio, mode=final.mode, selection=final.selection)

        def draw(i: int) -> object:
            return uniform_unit_draws(batches[i % len(batches)].points, owners[i % len(batches)], n_cam, n_tok, 0)

        def hash_only(i: int) -> object:
            return [cloud_key(p) for p in batches[i % len(batches)].points]

        with torch.no_grad():
            times = time_interleaved([forward, draw, hash_only], repeats=args.repeats, warmup=2)
        f, d, h = (statistics.median(t) for t in times)
        voxels = sum(len(o) for o in owners) / len(owners)
        print(f"{run:52s} {f:10.1f} {d:8.2f} {d / f:6.1%} {h:8.2f} {voxels:7.0f}")


if __name__ == "__main__":
    main()
