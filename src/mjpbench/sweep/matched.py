"""Table III at matched compute: MJP first, then every other method at the knob whose GFLOPs
match MJP's measured GFLOPs at the comparison ratio (`knob_search.match_knob`, ±5 %).

The target may be another method (`compare-methods --match-to`, e.g. the best MJP design, which
spends more than the paper's MJP at the same r): its rows come first instead, and every other
method is matched to them. The target's runs are ordinary sweep runs (resumable rows). Each other
run is keyed with the suffix "-matched" on its variant ("-matched-<target>" for a target other than
MJP, `store.matched_suffix`), so matched and default-knob rows never collide, and its row adds
`match.target_method`, `match.target_gflops`, `match.search_gflops` (the anchor pruned one-shot at the knob found),
`match.relative_error` (search), `match.achieved_relative_error` (the finetuned model's measured
GFLOPs; differs from the search only for slimming, whose global threshold is taken after sparsity
training), `match.matched` and `match.evaluations`. A method whose GFLOPs do not move with its knob
(unstructured magnitude pruning: dense MACs are constant) or that has no `apply_knob` runs at its
default knob and is marked unmatched, never forced.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from mjpbench import store as result_store
from mjpbench.methods.knob_search import TOLERANCE, KnobMatch, match_knob
from mjpbench.methods.registry import RunContext, get_method
from mjpbench.store import DEFAULT_MATCH_TARGET, KNOB_SUFFIX_PREFIX, RunKey, matched_suffix
from mjpbench.sweep.runner import (
    SweepEvent,
    SweepSummary,
    bootstrap_file,
    datasets,
    execute_run,
    failed_row,
    run_sweep,
)
from mjpbench.sweep.spec import SweepSpec


def matched_key(key: RunKey, target: str = DEFAULT_MATCH_TARGET) -> RunKey:
    suffix = matched_suffix(target)
    return replace(key, variant=f"{key.variant}-{suffix}" if key.variant else suffix)


def comparison_key(key: RunKey, target: str = DEFAULT_MATCH_TARGET) -> RunKey:
    """The run a comparison matched to `target` makes for `key`: a method with a knob to search gets
    its own matched run; one without (the same-budget control, the MJP designs) is the same run as in
    any other sweep, so its finished row is reused rather than trained again under another id."""
    return matched_key(key, target) if hasattr(get_method(key.method), "apply_knob") else key


def target_gflops(store: Path, key: RunKey, target: str = DEFAULT_MATCH_TARGET) -> float:
    """The measured GFLOPs of `target`'s run that `key` is compared with (same task, preset, ratio,
    views, seed and configuration)."""
    theirs = replace(key, method=target)
    frame = result_store.load_rows(store)
    hit = frame[(frame["run_id"] == theirs.run_id) & (frame["status"] == "ok")] if not frame.empty else frame
    if hit.empty:
        raise RuntimeError(f"no finished {target} row {theirs.run_id} to match GFLOPs with")
    return float(hit.iloc[0]["gflops"])


def search(spec: SweepSpec, key: RunKey, work: Path, target: float, tol: float = TOLERANCE) -> KnobMatch | None:
    """The knob of `key.method` matching `target` GFLOPs, or None when it has no searchable knob."""
    from mjpbench.methods.finetune import trained_anchor

    method = get_method(key.method)
    if not hasattr(method, "apply_knob"):
        return None
    preset = spec.preset_obj()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    train_set, val_set = datasets(spec, key.seed, work / "cache")
    ctx = RunContext(preset=preset, task=key.task, ratio=key.ratio, views=key.views, seed=key.seed,
                     selection=spec.selection, run_dir=work / "runs" / key.run_id, anchors=work / "anchors",
                     train_data=train_set, val_data=val_set, device=device)
    anchor = trained_anchor(ctx).eval()
    samples = [val_set[i] for i in range(min(spec.measure.samples, len(val_set)))]
    found = match_knob(method, anchor, target, ctx, samples, tol)  # type: ignore[arg-type]
    return None if knob_is_flat(found) else found


def knob_is_flat(found: KnobMatch) -> bool:
    """The search saw the same GFLOPs at both ends: the knob does not move compute (magnitude)."""
    return len(found.evaluations) > 1 and len({g for _, g in found.evaluations}) == 1


def _target_then(
    spec: SweepSpec,
    store: Path,
    work: Path,
    points: Sequence[tuple[RunKey, Callable[[], dict[str, Any]]]],
    target: str | None,
    on_event: Callable[[SweepEvent], None] | None,
    on_train_event: Callable[[Any], None] | None,
) -> SweepSummary:
    """The rows of `spec`'s method `target` first (none when None), then each point's row from its
    `make_row`, skipping finished run ids; a point that raises becomes a failed row and the rest go on."""
    on_event = on_event or (lambda _e: None)
    store = result_store.check_writable(store)
    first = (run_sweep(replace(spec, methods=(target,), grids=()), store, work, on_event=on_event,
                       on_train_event=on_train_event) if target is not None else SweepSummary(0, 0, 0, 0))
    summary = SweepSummary(total=first.total + len(points), skipped=first.skipped, done=first.done,
                           failed=first.failed, rows=list(first.rows))
    done_ids = result_store.finished_ids(store)
    for i, (key, make_row) in enumerate(points, start=first.total):
        if key.run_id in done_ids:
            summary.skipped += 1
            on_event(SweepEvent("skip", key.run_id, i, summary.total))
            continue
        on_event(SweepEvent("start", key.run_id, i, summary.total))
        try:
            row = make_row()
        except Exception as err:  # noqa: BLE001 - a failed run is a row, and the comparison goes on
            row = failed_row(key, spec, err)
        result_store.write_run(store, row, bootstrap_file(work, key.run_id))
        on_event(SweepEvent(summary.record(row), key.run_id, i, summary.total, row))
    return summary


def run_matched(
    spec: SweepSpec,
    store: Path,
    work: Path,
    tol: float = TOLERANCE,
    on_event: Callable[[SweepEvent], None] | None = None,
    on_train_event: Callable[[Any], None] | None = None,
    target_method: str = DEFAULT_MATCH_TARGET,
) -> SweepSummary:
    """Run `target_method`'s rows (MJP's by default), then every other method of `spec` at their
    GFLOPs (module docstring)."""
    store = Path(store)

    def matched_row(key: RunKey) -> dict[str, Any]:
        if comparison_key(key, target_method) == key:  # nothing to match: the plain run, as any sweep makes it
            return execute_run(spec, key, work, on_train_event)
        target = target_gflops(store, key, target_method)
        found = search(spec, key, work, target, tol)
        row = execute_run(spec, matched_key(key, target_method), work, on_train_event,
                          knob=None if found is None else found.knob)
        row["match.target_method"] = target_method
        row["match.target_gflops"] = target
        # The finetuned model's own GFLOPs: equal to the search's for every method whose pruned
        # shapes depend on the knob alone; slimming's global γ threshold is re-applied after
        # sparsity training, so its layers (and MACs) can differ from the search's estimate.
        row["match.achieved_relative_error"] = row["gflops"] / target - 1.0
        row["match.matched"] = bool(found is not None and found.matched)
        if found is not None:
            row["match.search_gflops"] = found.gflops
            row["match.relative_error"] = found.relative_error
            row["match.evaluations"] = ";".join(f"{k:.4f}:{g:.6f}" for k, g in found.evaluations)
        return row

    points = [(comparison_key(k, target_method), partial(matched_row, k))
              for k in spec.runs() if k.method != target_method]
    return _target_then(spec, store, work, points, target_method, on_event, on_train_event)


def knob_key(key: RunKey, knob: float) -> RunKey:
    suffix = f"{KNOB_SUFFIX_PREFIX}{knob:.3f}"
    return replace(key, variant=f"{key.variant}-{suffix}" if key.variant else suffix)


def run_knob_curves(
    spec: SweepSpec,
    store: Path,
    work: Path,
    knobs: tuple[float, ...],
    on_event: Callable[[SweepEvent], None] | None = None,
    on_train_event: Callable[[Any], None] | None = None,
) -> SweepSummary:
    """Accuracy-vs-GFLOPs curves (the Pareto view): MJP's rows as in `spec`, and every other method
    at each of `knobs` (its own setting), one row per point keyed with the suffix "-k<knob>"."""
    points = [(knob_key(k, knob), partial(execute_run, spec, knob_key(k, knob), work, on_train_event, knob=knob))
              for k in spec.runs() if k.method != "mjp" for knob in knobs]
    return _target_then(spec, store, work, points, "mjp" if "mjp" in spec.methods else None, on_event,
                        on_train_event)
