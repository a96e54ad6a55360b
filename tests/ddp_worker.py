"""Run by test_train.py under torchrun: trains the tiny preset data-parallel and saves each
rank's final weights, so the test can check that the ranks agree."""

import sys
from dataclasses import replace
from pathlib import Path

import torch

from mjpbench.data.dataset import SceneDataset
from mjpbench.presets import TINY
from mjpbench.train.distributed import init_distributed
from mjpbench.train.trainer import TrainSpec, train_mjp

if __name__ == "__main__":
    out = Path(sys.argv[1])
    torch.set_num_threads(1)
    dist = init_distributed()
    preset = replace(TINY, train=replace(TINY.train, stage_iters=(1, 1, 1, 1), batch_size=2, train_samples=2, val_samples=1))
    train = SceneDataset.synthetic(preset, 0, "train", 2, cache_dir=out / "cache")
    val = SceneDataset.synthetic(preset, 0, "val", 1, cache_dir=out / "cache")
    result = train_mjp(TrainSpec(preset, "det", 0.5), out / "run", out / "anchors", train, val, dist=dist)
    torch.save(result.model.state_dict(), out / f"rank{dist.rank}.pt")
