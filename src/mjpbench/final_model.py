"""A finished run's final model on disk: `<work>/runs/<run_id>/final_model.pt`.

The sweep saves, at the end of every successful run, the model exactly as it was evaluated and
measured, with the forward that runs it (ratio, mode, selection), so that `mjpbench latency` can
time every run again later in one process. Stage checkpoints are not enough for that: they hold
state dicts of the unpruned architecture, while model-pruning baselines change the architecture
(fewer channels, token selectors) and input references carry a keep rule (`model.keep_policy`).
So the whole module is pickled (`torch.save(module)`); loading it needs this package's classes,
and is only ever done on files this package wrote.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import torch

from mjpbench.errors import InputError
from mjpbench.fileio import atomic_write_bytes
from mjpbench.model.mjp_model import MJPModel

FILE_NAME = "final_model.pt"
FORMAT = 1  # bumped when the fields below change


@dataclass
class FinalModel:
    """What rebuilds one run's forward: `model(batch, ratio, mode=mode, selection=selection)`."""

    run_id: str
    model: MJPModel
    ratio: float  # the ratio the forward is called with (0 when mode is "off")
    mode: str  # "off" or "hard"
    selection: str
    task: str
    preset: str
    views: int
    seed: int
    data: str | None  # the held-out dataroot the run was evaluated on; None = synthetic scenes


def final_model_path(work: Path, run_id: str) -> Path:
    """Where the sweep keeps a run's final model (the run's folder under the work dir)."""
    return Path(work) / "runs" / run_id / FILE_NAME


def save_final_model(path: Path, final: FinalModel) -> None:
    """Write the model and its forward atomically (a killed sweep leaves the old file or none)."""
    blob = {"format": FORMAT, **{k: v for k, v in vars(final).items() if k != "model"}, "model": final.model}
    buffer = io.BytesIO()
    torch.save(blob, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_final_model(path: Path) -> FinalModel:
    """The saved model on the CPU, in eval mode; `InputError` naming the file if it is unreadable."""
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)  # our own pickle (see above)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same user error
        raise InputError(f"{path}: not a readable final model ({type(err).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise InputError(f"{path}: not a final model of format {FORMAT}")
    fields = {k: blob[k] for k in FinalModel.__dataclass_fields__}
    final = FinalModel(**fields)
    final.model.eval()
    return final
