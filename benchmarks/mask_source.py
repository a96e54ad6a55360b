"""Shared by the benchmarks that read the keep masks of a finished run: the run's `final_model.pt`
(exactly its evaluated forward, a keep rule's `keep_policy` included) or one stage 2-4 checkpoint of
an MJP run (for example `stage2.pt`, the predictor before any backbone finetuning), read at its
run's ratio with hard masks. A file that is neither is a one-line error and exit 2.

    from mask_source import load_masks
    masks = load_masks(Path("runs/runs/<run>/final_model.pt"))
    masks.model.select_inputs(batch, masks.ratio, mode=masks.mode, selection=masks.selection)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from anchor_setup import fail


@dataclass
class Masks:
    """What chooses one evaluated set of masks."""

    name: str
    model: object  # an MJPModel in eval mode
    ratio: float
    mode: str
    selection: str
    task: str
    preset: str
    seed: int


def load_masks(path: Path) -> Masks:
    """A pruned run's final model on synthetic scenes, or a stage checkpoint's model at its run's
    ratio; exit 2 naming the file if it is neither."""
    from mjpbench.errors import InputError
    from mjpbench.final_model import load_final_model
    from mjpbench.pruning_view import load_checkpoint

    try:
        if path.name == "final_model.pt":
            f = load_final_model(path)
            if f.mode != "hard" or f.data is not None:
                fail(f"{path}: not a pruned run on synthetic scenes (mode {f.mode}, data {f.data})")
            return Masks(path.parent.name, f.model, f.ratio, f.mode, f.selection, f.task, f.preset, f.seed)
        model, spec = load_checkpoint(path)
    except InputError as err:
        fail(str(err))
    if spec.get("data"):
        fail(f"{path}: not a run on synthetic scenes (data {spec['data']})")
    return Masks(f"{path.parent.name}/{path.name}", model, float(spec["ratio"]), "hard", spec.get("selection", "topk"),
                 spec["task"], spec["preset"]["name"], int(spec["seed"]))
