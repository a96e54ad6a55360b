"""Data-parallel scale-out through torchrun (torch.distributed), no launcher of our own.

`torchrun --nproc-per-node N -m mjpbench train ...` sets RANK/WORLD_SIZE/LOCAL_RANK; we join the
process group (gloo on CPU, nccl on CUDA), wrap the model in DistributedDataParallel and give
each rank a disjoint slice of every global batch. Without those variables everything runs in
one process and these helpers are no-ops.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed() -> DistInfo:
    """Join the process group torchrun described in the environment (once)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend=backend)
    return DistInfo(rank=rank, world_size=world, local_rank=local_rank)


def device_for(info: DistInfo) -> torch.device:
    if torch.cuda.is_available():
        return torch.device("cuda", info.local_rank)
    return torch.device("cpu")


def shard_indices(global_batch: list[int], info: DistInfo) -> list[int]:
    """This rank's part of a global batch: every world_size-th index from its rank."""
    return global_batch[info.rank :: info.world_size]


def broadcast_buffers(module: torch.nn.Module, info: DistInfo) -> None:
    """Make every rank's buffers (BatchNorm running statistics) equal to rank 0's.

    DDP keeps parameters identical by averaging gradients, but each rank updates its running
    statistics from its own slice of the batch; checkpoints must not depend on the rank."""
    if not info.enabled:
        return
    for buf in module.buffers():
        dist.broadcast(buf.data, src=0)


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def all_reduce_mean(value: float, info: DistInfo) -> float:
    if not info.enabled:
        return value
    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t.item()) / info.world_size
