"""Which runs of a grid are still to make, and how far each got, training nothing (`--left`).

A long grid runs for days on a laptop and is resumed many times: before a session starts its
lanes, a researcher wants to know which rows are missing, which runs hold partial state to resume
(saved stages, a stage's checkpoint and the step it reached, a matched run's knob search) and which
start from nothing. The grid is the one the command would run: a sweep's runs (`run_sweep`), a
matched comparison's (the target's runs, then `comparison_points`) or knob curves' (MJP's, then
`knob_points`), in the order they would be made. A design's run at the target's GFLOPs that its
run at r turns out not to need (`spends_target`) is not left; where that cannot be told yet (either
row missing), it is listed with a note.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import torch

from mjpbench import store as result_store
from mjpbench.store import DEFAULT_MATCH_TARGET, RunKey
from mjpbench.sweep.matched import (
    SEARCH_FILE,
    comparison_points,
    knob_points,
    load_search,
    spends_target,
    target_spec,
)
from mjpbench.sweep.spec import SweepSpec
from mjpbench.train import checkpoints
from mjpbench.work_lock import holder_of, is_held

_STAGE = re.compile(r"stage(\d+)\.pt")
_STAGE_PARTIAL = re.compile(r"stage(\d+)\.partial\.pt")
_FINETUNE_LOOP = re.compile(r"finetune\d+-\d+\.pt")
UNDECIDED_NOTE = "made only if its run at r misses the target's GFLOPs (not known before both rows)"


@dataclass(frozen=True)
class RunLeft:
    """A run of the grid with no finished row: what its folder holds, and what it still waits for."""

    run_id: str
    progress: str  # "not started", or its saved state: "stages 2, 4 done; knob 0.675 searched; …"
    note: str = ""


@dataclass(frozen=True)
class GridLeft:
    total: int  # runs the grid makes (a design's matched run counted only where it is needed or undecided)
    left: list[RunLeft]


def grid_points(spec: SweepSpec, match_to: str | None = None, knobs: tuple[float, ...] = (),
                shard: tuple[int, int] = (0, 1)) -> list[tuple[RunKey, RunKey | None]]:
    """Every run the command would make, in order, each with the design's run at r it depends on
    (for a design's run at the target's GFLOPs) or None. `shard` (i, n) takes a plain sweep's
    every n-th run from the i-th, as `run_sweep` does (a matched comparison is never split)."""
    if knobs:
        first = target_spec(spec, "mjp").runs() if "mjp" in spec.methods else []
        return [(k, None) for k in first] + [(k, None) for k, _ in knob_points(spec, knobs)]
    if match_to is not None:
        return ([(k, None) for k in target_spec(spec, match_to).runs()]
                + [(p.key, p.of if p.design_matched else None) for p in comparison_points(spec, match_to)])
    return [(k, None) for k in spec.runs()[shard[0]:: shard[1]]]


def grid_left(spec: SweepSpec, store: Path, work: Path, match_to: str | None = None,
              knobs: tuple[float, ...] = (), shard: tuple[int, int] = (0, 1)) -> GridLeft:
    """The runs of the grid with no finished row in `store`, with the state their folders under
    `work` hold (module docstring)."""
    store, work = Path(store), Path(work)
    done = result_store.finished_ids(store)
    preset = spec.preset_obj()
    total, left = 0, []
    for key, design_at_r in grid_points(spec, match_to, knobs, shard):
        note = ""
        if design_at_r is not None:
            try:
                if spends_target(store, design_at_r, match_to or DEFAULT_MATCH_TARGET):
                    continue  # its run at r is the comparison's: nothing to make
            except RuntimeError:
                note = UNDECIDED_NOTE
        total += 1
        if key.run_id in done:
            continue
        anchor = checkpoints.anchor_path(work / "anchors", preset, key.task, key.seed)
        if not anchor.exists():
            waiting = f"its anchor first ({anchor_progress(anchor)})"
            note = f"{waiting}; {note}" if note else waiting
        run_dir = work / "runs" / key.run_id
        if training := training_elsewhere(run_dir):
            note = f"{training}; {note}" if note else training
        left.append(RunLeft(key.run_id, run_progress(run_dir), note))
    return GridLeft(total, left)


def anchor_progress(anchor: Path) -> str:
    partial = checkpoints.partial_path(anchor)
    progress = f"at step {_step(partial)}" if partial.is_file() else "not started"
    training = training_elsewhere(anchor.parent)
    return f"{progress}, {training}" if training else progress


def training_elsewhere(folder: Path) -> str:
    """"in training by another process (pid …)" while a process holds `folder`'s lock, else ""."""
    return f"in training by another process ({holder_of(folder)})" if is_held(folder) else ""


def run_progress(run_dir: Path) -> str:
    """What a run folder holds to resume from, in words; "not started" for none."""
    if not run_dir.is_dir():
        return "not started"
    names = sorted(p.name for p in run_dir.iterdir() if p.is_file())
    parts = []
    searched, found = load_search(run_dir / SEARCH_FILE)
    if searched:
        parts.append(f"knob {found.knob:.4g} searched" if found is not None else "searched: no knob to match")
    stages = [m.group(1) for n in names if (m := _STAGE.fullmatch(n))]
    if stages:
        parts.append(f"stage{'s' if len(stages) > 1 else ''} {', '.join(stages)} done")
    for n in names:
        if m := _STAGE_PARTIAL.fullmatch(n):
            parts.append(f"stage {m.group(1)} at step {_step(run_dir / n)}")
        elif _FINETUNE_LOOP.fullmatch(n):
            parts.append(f"{n.removesuffix('.pt')} {_loop_state(run_dir / n)}")
    if "final_model.pt" in names:
        parts.append("trained and saved, no row yet")
    return "; ".join(parts) or "not started"


def _loop_state(path: Path) -> str:
    """A finetuning loop's checkpoint holds its optimizer while the loop runs, only its weights once done."""
    blob = _load(path)
    if blob is None:
        return "unreadable"
    return f"at step {blob.get('step')}" if "optimizer" in blob else "done"


def _step(path: Path) -> str:
    blob = _load(path)
    return "?" if blob is None else str(blob.get("step", "?"))


def _load(path: Path) -> dict | None:
    """A checkpoint's entries, its tensors mapped rather than read (only the step is wanted); None
    for a file that is not a checkpoint, which a listing reports rather than fails on."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except Exception:  # noqa: BLE001 - any unreadable file is reported as such
        return None
    return blob if isinstance(blob, dict) else None
