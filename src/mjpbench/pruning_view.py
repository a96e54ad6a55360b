"""What a trained predictor removes from one sample, as arrays ready to draw.

`pruning_view` runs the inference path (predictor → index multiplier → top-k or threshold keep
selection) on one sample and returns, per camera, the kept-token grid and the region of the native
image it covers, a keep flag per LiDAR point, and the predictor's BEV score map.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mjpbench.data.classes import CAMERAS
from mjpbench.data.sample import Sample
from mjpbench.errors import InputError
from mjpbench.model.batch import collate
from mjpbench.model.design import MJPDesign
from mjpbench.model.mjp_model import MJPModel
from mjpbench.presets import get_preset


@dataclass
class PruningView:
    token_keep: dict[str, np.ndarray]  # camera -> (rows, cols) bool
    token_extent: dict[str, tuple[float, float, float, float]]  # camera -> (x0, x1, y0, y1) native px
    point_keep: np.ndarray  # (N,) bool over Sample.lidar_input() (earlier sweeps included); out of range = dropped
    score_map: np.ndarray  # (H, W) max over height of the cell logits, rows along y
    score_extent: tuple[float, float, float, float]  # (x_min, x_max, y_min, y_max) metres
    drop: dict[str, float]


def load_checkpoint_model(path: Path) -> MJPModel:
    """The model of a stage 2–4 checkpoint (`runs/<run>/stage4.pt`, or the run folder itself)."""
    return load_checkpoint(path)[0]


def load_checkpoint(path: Path) -> tuple[MJPModel, dict]:
    """`load_checkpoint_model`'s model and the run spec it was trained under (ratio, task, design ...)."""
    path = Path(path)
    if path.is_dir():
        stages = [path / f"stage{k}.pt" for k in (4, 3, 2)]
        found = [p for p in stages if p.exists()]
        if not found:
            raise InputError(f"{path}: no stage2..4 checkpoint in this run folder")
        path = found[0]
    if not path.exists():
        raise InputError(f"{path}: no such checkpoint")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same user error
        raise InputError(f"{path}: not a readable checkpoint ({type(err).__name__})") from None
    spec = blob.get("spec") if isinstance(blob, dict) else None
    if not spec or "preset" not in spec:
        raise InputError(f"{path}: not a stage 2-4 checkpoint (a stage-1 anchor has no trained predictor)")
    model = MJPModel(get_preset(spec["preset"]["name"]), spec["task"], spec["views"],
                     design=MJPDesign.from_dict(spec.get("design")))
    model.load_state_dict(blob["model"])
    return model.eval(), spec


@torch.no_grad()
def pruning_view(model: MJPModel, sample: Sample, ratio: float, selection: str = "topk") -> PruningView:
    preset = model.preset
    batch = collate([sample], preset, with_targets=False)
    out = model(batch, ratio=ratio, mode="hard", selection=selection)
    assert out.keep is not None and out.cell_scores is not None
    rows, cols = model.camera_backbone.token_grid
    tokens = out.keep.tokens
    token_keep: dict[str, np.ndarray] = {}
    token_extent: dict[str, tuple[float, float, float, float]] = {}
    w_in, h_in = preset.sensors.input_size
    for c, name in enumerate(CAMERAS):
        keep = np.ones((rows, cols), bool) if tokens is None else (tokens[0, c] > 0.5).reshape(rows, cols).numpy()
        token_keep[name] = keep
        inv = np.linalg.inv(batch.img_aug[0, c].double().numpy())
        (x0, y0, _), (x1, y1, _) = inv @ np.array([0.0, 0.0, 1.0]), inv @ np.array([w_in, h_in, 1.0])
        token_extent[name] = (float(x0), float(x1), float(y0), float(y1))
    voxels = out.voxels
    voxel_keep = torch.ones(len(voxels), dtype=torch.bool) if out.keep.voxels is None else out.keep.voxels > 0.5
    p2v = voxels.point_to_voxel
    point_keep = ((p2v >= 0) & voxel_keep[p2v.clamp(min=0)]).numpy()
    # Logits, not sigmoids: top-k selection only uses their order, and a trained predictor's
    # sigmoids saturate near 1 where most cells are kept, hiding that order.
    scores = out.cell_scores[0].amax(dim=0).numpy()
    x0, y0, _, x1, y1, _ = model.cfg.point_range
    drop = {"voxels": out.drop.voxels, "points": out.drop.points, "tokens": out.drop.tokens}
    return PruningView(token_keep, token_extent, point_keep, scores, (x0, x1, y0, y1), drop)
