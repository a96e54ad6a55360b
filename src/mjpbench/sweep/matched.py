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

An MJP method other than the target (`mjp_std`, a design such as the best one, which spends more than
the paper's MJP at the same r) has its drop ratio as the knob. Its run at the comparison ratio comes
first (Table I and the design tables use it); the ratio is then searched on that run's saved model,
whose trained predictor decides where units are kept (`DesignRatio`), and a "-matched" run trains the
design at the ratio found. Where its run at r already spends the target's GFLOPs within ±5 %, no
matched run is made: that run is the comparison's.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from functools import partial
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from mjpbench import store as result_store
from mjpbench.errors import InputError
from mjpbench.fileio import atomic_write_text
from mjpbench.methods.knob_search import TOLERANCE, KnobMatch, match_knob
from mjpbench.methods.registry import MJPPruner, PrunedModel, RunContext, get_method
from mjpbench.model.mjp_model import MJPModel
from mjpbench.store import DEFAULT_MATCH_TARGET, KNOB_SUFFIX_PREFIX, RunKey, matched_suffix
from mjpbench.sweep.runner import (
    SweepEvent,
    SweepSummary,
    datasets,
    execute_run,
    run_locked,
    run_sweep,
)
from mjpbench.sweep.spec import SweepSpec
from mjpbench.work_lock import require_free


def matched_key(key: RunKey, target: str = DEFAULT_MATCH_TARGET) -> RunKey:
    suffix = matched_suffix(target)
    return replace(key, variant=f"{key.variant}-{suffix}" if key.variant else suffix)


def comparison_key(key: RunKey, target: str = DEFAULT_MATCH_TARGET) -> RunKey:
    """The run a comparison matched to `target` makes for `key`: a method with a knob to search gets
    its own matched run; one without (the same-budget control) is the same run as in any other sweep,
    so its finished row is reused rather than trained again under another id. An MJP design gets its
    run at r here, and a matched one beside it where that run misses the target (`run_matched`)."""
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


def is_design(method_name: str) -> bool:
    """An MJP method (the paper's or a design): its drop ratio is the knob a comparison may match,
    searched on its own trained predictor (`DesignRatio`), not on the anchor."""
    return isinstance(get_method(method_name), MJPPruner)


@dataclass(frozen=True)
class DesignRatio:
    """An MJP design's drop ratio as a knob (`KnobPruner`), applied to a model it trained: where its
    predictor keeps units decides the compute, so the anchor with an untrained predictor would not
    do. The search runs on the design's run at the comparison ratio; the matched run then trains its
    predictor at the ratio found, so its own GFLOPs can differ a little (`match.achieved_relative_error`)."""

    selection: str
    knob_range: tuple[float, float] = (0.0, 0.95)

    def apply_knob(self, model: MJPModel, knob: float, ctx: RunContext | None = None) -> PrunedModel:
        del ctx
        if knob == 0.0:
            return PrunedModel(model.eval(), 0.0, "off", self.selection, knob=0.0)
        return PrunedModel(model.eval(), knob, "hard", self.selection, knob=knob)


def search(spec: SweepSpec, key: RunKey, work: Path, target: float, tol: float = TOLERANCE) -> KnobMatch | None:
    """The knob of `key.method` matching `target` GFLOPs, or None when it has no searchable knob.
    An MJP design's knob is searched on the saved model of its run at `key` (that run must be done)."""
    from mjpbench.final_model import final_model_path, load_final_model
    from mjpbench.methods.finetune import trained_anchor

    method = get_method(key.method)
    if not hasattr(method, "apply_knob") and not is_design(key.method):
        return None
    preset = spec.preset_obj()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    train_set, val_set = datasets(spec, key.seed, work / "cache")
    ctx = RunContext(preset=preset, task=key.task, ratio=key.ratio, views=key.views, seed=key.seed,
                     selection=spec.selection, run_dir=work / "runs" / key.run_id, anchors=work / "anchors",
                     train_data=train_set, val_data=val_set, device=device)
    if is_design(key.method):
        saved = final_model_path(work, key.run_id)
        if not saved.is_file():
            raise RuntimeError(f"{key.method}: matching its GFLOPs needs the saved model of its run at r = "
                               f"{key.ratio:.2f} ({saved}), which this work folder lacks; run it again first")
        searcher: Any = DesignRatio(spec.selection)
        model = load_final_model(saved).model
    else:
        searcher, model = method, trained_anchor(ctx).eval()
    samples = [val_set[i] for i in range(min(spec.measure.samples, len(val_set)))]
    found = match_knob(searcher, model, target, ctx, samples, tol)
    return None if knob_is_flat(found) else found


SEARCH_FILE = "match.json"


def save_search(path: Path, found: KnobMatch | None) -> None:
    """The search's outcome in the matched run's folder, written before its training starts: a run
    resumed later (on another machine too, `scripts/benchmark.sh keep` carries the file) trains at the
    knob it started with, even where what the search ran on (a design's saved model) is gone."""
    blob = None if found is None else {"knob": found.knob, "gflops": found.gflops, "target": found.target,
                                       "matched": found.matched, "evaluations": found.evaluations}
    atomic_write_text(path, json.dumps({"found": blob}, indent=1))


def load_search(path: Path) -> tuple[bool, KnobMatch | None]:
    """(whether `path` holds a search, its outcome: None for a method without a knob to match)."""
    if not path.is_file():
        return False, None
    try:
        blob = json.loads(path.read_text())["found"]
        if blob is None:
            return True, None
        return True, KnobMatch(float(blob["knob"]), float(blob["gflops"]), float(blob["target"]),
                               bool(blob["matched"]), [(float(k), float(g)) for k, g in blob["evaluations"]])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{path}: not a knob search's record ({err})") from None


def knob_is_flat(found: KnobMatch) -> bool:
    """The search saw the same GFLOPs at both ends: the knob does not move compute (magnitude)."""
    return len(found.evaluations) > 1 and len({g for _, g in found.evaluations}) == 1


def target_spec(spec: SweepSpec, target: str) -> SweepSpec:
    """The sweep of `target`'s own runs, which a comparison makes before any other."""
    return replace(spec, methods=(target,), grids=())


def _target_then(
    spec: SweepSpec,
    store: Path,
    work: Path,
    points: Sequence[tuple[RunKey, Callable[[], dict[str, Any]]]],
    target: str | None,
    on_event: Callable[[SweepEvent], None] | None,
    on_train_event: Callable[[Any], None] | None,
    needed: Callable[[RunKey], bool] = lambda _key: True,
) -> SweepSummary:
    """The rows of `spec`'s method `target` first (none when None), then each point's row from its
    `make_row`, skipping finished run ids and points not `needed` (asked when their turn comes, so
    after the points before them); a point that raises becomes a failed row and the rest go on."""
    on_event = on_event or (lambda _e: None)
    store = result_store.check_writable(store)
    first = (run_sweep(target_spec(spec, target), store, work, on_event=on_event,
                       on_train_event=on_train_event) if target is not None else SweepSummary(0, 0, 0, 0))
    summary = SweepSummary(total=first.total + len(points), skipped=first.skipped, done=first.done,
                           failed=first.failed, rows=list(first.rows), held=first.held)
    done_ids = result_store.finished_ids(store)
    for i, (key, make_row) in enumerate(points, start=first.total):
        if key.run_id in done_ids or not needed(key):
            summary.skipped += 1
            on_event(SweepEvent("skip" if key.run_id in done_ids else "unneeded", key.run_id, i, summary.total))
            continue
        on_event(SweepEvent("start", key.run_id, i, summary.total))
        row = run_locked(spec, key, store, work, make_row)
        on_event(SweepEvent(summary.record(row), key.run_id, i, summary.total, row))
    return summary


def spends_target(store: Path, key: RunKey, target_method: str, tol: float = TOLERANCE) -> bool:
    """Whether `key`'s own finished run spends `target_method`'s GFLOPs within ±`tol` already (then a
    design needs no matched run); `RuntimeError` where either row is not finished."""
    own = target_gflops(store, key, key.method)
    return abs(own / target_gflops(store, key, target_method) - 1.0) <= tol


def recorded_search(spec: SweepSpec, store: Path, work: Path, key: RunKey, target_method: str,
                    tol: float = TOLERANCE) -> KnobMatch | None:
    """The knob search of `key`'s run matched to `target_method`: read from its record when a search
    already ran for it (a resumed run), else run and recorded (`SEARCH_FILE`) before any training."""
    record = work / "runs" / matched_key(key, target_method).run_id / SEARCH_FILE
    searched, found = load_search(record)
    if not searched:
        found = search(spec, key, work, target_gflops(store, key, target_method), tol)
        save_search(record, found)
    return found


@dataclass(frozen=True)
class PlannedRun:
    """One matched run a comparison would train, after its knob search (`plan_matched`)."""

    run_id: str
    method: str
    seed: int
    knob: float | None
    search_gflops: float | None
    target_gflops: float | None
    matched: bool
    note: str = ""


def plan_matched(spec: SweepSpec, store: Path, work: Path, tol: float = TOLERANCE,
                 target_method: str = DEFAULT_MATCH_TARGET) -> list[PlannedRun]:
    """Every knob search `run_matched` would run, run and recorded now, training nothing: which
    matched runs are left and at which knobs. A search that cannot run yet (the target's row or a
    design's run at r not finished, its saved model gone) is listed with the reason."""
    store, done = Path(store), result_store.finished_ids(Path(store))
    planned = []
    for point in comparison_points(spec, target_method):
        key, matched = point.of, point.key
        if point.key == point.of or matched.run_id in done:
            continue  # nothing to search (the control, a design's run at r), or trained already
        try:
            target = target_gflops(store, key, target_method)
            if is_design(key.method) and spends_target(store, key, target_method, tol):
                continue  # its run at r spends the target's compute: no matched run
            found = recorded_search(spec, store, work, key, target_method, tol)
        except RuntimeError as err:
            planned.append(PlannedRun(matched.run_id, key.method, key.seed, None, None, None, False, str(err)))
            continue
        planned.append(PlannedRun(matched.run_id, key.method, key.seed, None if found is None else found.knob,
                                  None if found is None else found.gflops, target,
                                  bool(found is not None and found.matched),
                                  "" if found is not None else "no knob that moves its GFLOPs: its default knob"))
    return planned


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
        # The target's run, and a design's run at r (its search reads that run's predictor), may be
        # in training in another process: then this run waits for a later pass (`run_locked`).
        require_free(work / "runs" / replace(key, method=target_method).run_id)
        if is_design(key.method):
            require_free(work / "runs" / key.run_id)
        target = target_gflops(store, key, target_method)
        found = recorded_search(spec, store, work, key, target_method, tol)
        row = execute_run(spec, matched_key(key, target_method), work, on_train_event,
                          knob=None if found is None else found.knob)
        row["match.target_method"] = target_method
        row["match.target_gflops"] = target
        # The finetuned model's own GFLOPs: equal to the search's for every method whose pruned
        # shapes depend on the knob alone; slimming's global γ threshold is re-applied after
        # sparsity training, so its layers (and MACs) can differ from the search's estimate.
        row["match.achieved_relative_error"] = row["gflops"] / target - 1.0
        row["match.matched"] = bool(found is not None and found.matched)
        if is_design(key.method):  # its predictor trained at the ratio found: the finetuned model decides
            row["match.matched"] = row["match.matched"] and abs(row["match.achieved_relative_error"]) <= tol
        if found is not None:
            row["match.search_gflops"] = found.gflops
            row["match.relative_error"] = found.relative_error
            row["match.evaluations"] = ";".join(f"{k:.4f}:{g:.6f}" for k, g in found.evaluations)
        return row

    compared = comparison_points(spec, target_method)
    points = [(p.key, partial(execute_run, spec, p.key, work, on_train_event) if p.key == p.of
               else partial(matched_row, p.of)) for p in compared]
    plain_of = {p.key: p.of for p in compared if p.design_matched}

    def needed(key: RunKey) -> bool:
        """A design's matched run is made only when its run at r misses the target's GFLOPs by more
        than `tol` (a variant of the paper's MJP at r mostly spends MJP's compute already)."""
        if key not in plain_of:
            return True
        try:
            return not spends_target(store, plain_of[key], target_method, tol)
        except RuntimeError:  # its run at r (or the target's) failed: the matched run says why
            return True

    return _target_then(spec, store, work, points, target_method, on_event, on_train_event, needed)


@dataclass(frozen=True)
class ComparisonPoint:
    """One run a comparison matched to a target makes after the target's own runs: `key` is its run
    id, `of` the spec's run it stands for (the same key where nothing is matched: the control, a
    design's run at r). `design_matched`: a design's run at the target's GFLOPs, made only where its
    run at r misses them (`spends_target`)."""

    key: RunKey
    of: RunKey
    design_matched: bool = False


def comparison_points(spec: SweepSpec, target_method: str = DEFAULT_MATCH_TARGET) -> list[ComparisonPoint]:
    """The runs `run_matched` makes after `target_method`'s, in its order: a design's run at r first
    (the search needs its trained predictor), then its run at the target's GFLOPs; any other method's
    `comparison_key`."""
    points: list[ComparisonPoint] = []
    for k in spec.runs():
        if k.method == target_method:
            continue
        if is_design(k.method):
            points += [ComparisonPoint(k, k), ComparisonPoint(matched_key(k, target_method), k, design_matched=True)]
        else:
            points.append(ComparisonPoint(comparison_key(k, target_method), k))
    return points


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
    points = [(key, partial(execute_run, spec, key, work, on_train_event, knob=knob))
              for key, knob in knob_points(spec, knobs)]
    return _target_then(spec, store, work, points, "mjp" if "mjp" in spec.methods else None, on_event,
                        on_train_event)


def knob_points(spec: SweepSpec, knobs: tuple[float, ...]) -> list[tuple[RunKey, float]]:
    """The runs `run_knob_curves` makes after MJP's, in its order, each with its knob."""
    return [(knob_key(k, knob), knob) for k in spec.runs() if k.method != "mjp" for knob in knobs]
