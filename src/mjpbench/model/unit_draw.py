"""Uniform draws over a batch's input units (voxels, camera tokens), one fixed draw per sample.

A sample's draw is seeded by (seed, the content of its point cloud), so a sample gets the same
draw in every pass, in training and evaluation, whatever batch it is in: random thinning
(`mjpbench.methods.input_refs.RandomKeep`) and MJP's coverage floor (`MJPDesign.coverage_floor`)
keep units by it, and MJP's Gumbel-top-k (`MJPDesign.sampling_temperature`) draws its noise from it.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from torch import Tensor


def cloud_key(points: Tensor | np.ndarray) -> str:
    """A content key of one point cloud (float32 bytes), equal for a sample and its batch copy."""
    arr = points.detach().cpu().numpy() if isinstance(points, Tensor) else np.asarray(points)
    return hashlib.sha1(np.ascontiguousarray(arr, dtype=np.float32).tobytes()).hexdigest()


def sample_generator(seed: int, points: Tensor) -> torch.Generator:
    """A generator seeded by (seed, the sample's cloud): one sample, one draw, in every pass."""
    digest = int(cloud_key(points)[:12], 16)
    return torch.Generator().manual_seed(hash((seed, digest)) & 0x7FFF_FFFF_FFFF)


def uniform_unit_draws(clouds: list[Tensor], voxel_owner: Tensor, n_cam: int, n_tok: int,
                       seed: int) -> tuple[Tensor, Tensor]:
    """(voxel draws (N,), token draws (B, n_cam, n_tok)), float64 uniform in [0, 1) on the CPU:
    for each sample b its voxels' draws (those with `voxel_owner == b`, in their order), then its
    tokens', from `sample_generator(seed, clouds[b])`."""
    owner = voxel_owner.cpu()
    voxels = torch.empty(len(owner), dtype=torch.float64)
    tokens = torch.empty(len(clouds), n_cam, n_tok, dtype=torch.float64)
    for b, pts in enumerate(clouds):
        gen = sample_generator(seed, pts)
        mine = owner == b
        voxels[mine] = torch.rand(int(mine.sum()), generator=gen, dtype=torch.float64)
        tokens[b] = torch.rand(n_cam, n_tok, generator=gen, dtype=torch.float64)
    return voxels, tokens
