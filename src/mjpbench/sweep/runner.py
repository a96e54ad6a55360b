"""Execute a sweep: every run of the grid becomes one row in the results store.

Resumable: runs whose row says "ok" are skipped, so a killed sweep rerun loses nothing and
repeats nothing; checkpoints are reused (the stage-1 anchor once per task, preset and seed). A
failing run is recorded as a row with status "failed" and its error, and the sweep goes on.
`jobs` > 1 runs points in parallel processes on one machine (anchors first, since runs share
them), and their workers' "start" and training events come back to the caller's callbacks;
`shard` = (i, n) takes every n-th run from the i-th, so machines can split a grid into stores of
their own that `merge_stores` joins.
"""

from __future__ import annotations

import datetime as _dt
import os
import queue
import subprocess
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from functools import partial
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import torch

from mjpbench import store as result_store
from mjpbench.config_hash import config_hash
from mjpbench.errors import InputError
from mjpbench.presets import Preset
from mjpbench.runtime import tune_allocator
from mjpbench.store import RunKey
from mjpbench.sweep.spec import SweepSpec
from mjpbench.train import checkpoints
from mjpbench.work_lock import Held, exclusive, require_free

REPORT_POLL_S = 0.5  # how often a parallel sweep passes its workers' progress on
HELD = "held"  # the status of a run another process holds (`run_locked`): never written to a store


@dataclass
class SweepEvent:
    # "skip" | "unneeded" (a matched point its plain run stands for) | "start" | "done" | "failed" |
    # "held" (another process is training it: left to that one)
    kind: str
    run_id: str
    index: int
    total: int
    row: dict[str, Any] | None = None


@dataclass
class SweepSummary:
    total: int
    skipped: int
    done: int
    failed: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    held: int = 0  # runs another process was training: neither done here nor failed

    def record(self, row: dict[str, Any] | None) -> str:
        """Count what `run_locked` returned for a run; returns the event kind for it: "skip" for None
        (another process finished it meanwhile), else "done", "failed" or "held"."""
        if row is None:
            self.skipped += 1
            return "skip"
        if row["status"] == HELD:
            self.held += 1
            return "held"
        self.rows.append(row)
        if row["status"] == "ok":
            self.done += 1
            return "done"
        self.failed += 1
        return "failed"


def parse_shard(text: str | None) -> tuple[int, int]:
    """"i/n" → (i, n) with 0 ≤ i < n."""
    if text is None:
        return (0, 1)
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise InputError(f"--shard: expected i/n (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise InputError(f"--shard: need 0 <= i < n, got {text!r}")
    return (i, n)


def git_sha() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def datasets(spec: SweepSpec, seed: int, cache: Path):
    from mjpbench.data.dataset import SceneDataset

    preset = spec.preset_obj()
    if spec.train_data is not None:
        train = SceneDataset.from_dataroot(spec.train_data, preset, split="train")
        val = SceneDataset.from_dataroot(spec.val_data or spec.train_data, preset, split="val")
    else:
        train = SceneDataset.synthetic(preset, seed, "train", preset.train.train_samples, cache_dir=cache)
        val = SceneDataset.synthetic(preset, seed, "val", preset.train.val_samples, cache_dir=cache)
    return train, val


def _render_scenes(spec: SweepSpec, seed: int, cache: Path, split: str, indices: list[int]) -> int:
    """Render (or find cached) the given samples of one split into the scene cache."""
    train, val = datasets(spec, seed, cache)
    dataset = train if split == "train" else val
    for i in indices:
        dataset[i]
    return len(indices)


def warm_scene_cache(spec: SweepSpec, seeds: list[int], cache: Path, pool: Any, workers: int) -> int:
    """Render every synthetic sample the runs of `seeds` will read, split across the pool's
    workers (each sample is one file, written atomically, the same whichever worker renders it),
    so that the first training run does not render them one by one on a single core."""
    if spec.train_data is not None:
        return 0
    preset = spec.preset_obj()
    chunks = []
    for seed in seeds:
        for split, count in (("train", preset.train.train_samples), ("val", preset.train.val_samples)):
            for w in range(workers):
                share = list(range(w, count, workers))
                if share:
                    chunks.append((seed, split, share))
    futures = [pool.submit(_render_scenes, spec, seed, cache, split, share) for seed, split, share in chunks]
    return sum(f.result() for f in futures)


def execute_run(spec: SweepSpec, key: RunKey, work: Path, on_train_event: Callable[[Any], None] | None = None,
                knob: float | None = None) -> dict[str, Any]:
    """Train/build, evaluate and measure one run; return its row (status "ok").

    `knob`: the method's own setting when not its default for the ratio (matched-GFLOPs runs)."""
    from mjpbench.evaluation import evaluate_model
    from mjpbench.final_model import FinalModel, final_model_path, save_final_model
    from mjpbench.measure.latency import device_name
    from mjpbench.measure.run import measure_model
    from mjpbench.methods import get_method
    from mjpbench.methods.registry import RunContext

    started = time.perf_counter()
    preset = spec.preset_obj()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    train_set, val_set = datasets(spec, key.seed, work / "cache")
    ctx = RunContext(preset=preset, task=key.task, ratio=key.ratio, views=key.views, seed=key.seed,
                     selection=spec.selection, run_dir=work / "runs" / key.run_id, anchors=work / "anchors",
                     train_data=train_set, val_data=val_set, device=device, on_event=on_train_event, knob=knob,
                     run_id=key.run_id)
    pruned = get_method(key.method).build(ctx)
    report = evaluate_model(pruned.model, val_set, ratio=pruned.ratio, mode=pruned.mode,
                            selection=pruned.selection, device=device)
    _save_evidence(ctx.run_dir, bootstrap_file(work, key.run_id), report.evidence)
    measured = [val_set[i] for i in range(min(spec.measure.samples, len(val_set)))]
    m = measure_model(preset, key.task, pruned.ratio if pruned.mode != "off" else 0.0, views=key.views,
                      threshold=pruned.selection == "threshold", repeats=spec.measure.repeats,
                      model=pruned.model, loaded=measured, device=str(device))
    # The model as evaluated, for `mjpbench latency` (all runs timed again in one process later).
    save_final_model(final_model_path(work, key.run_id), FinalModel(
        key.run_id, pruned.model, m.ratio, m.mode, pruned.selection, key.task, key.preset, key.views, key.seed,
        None if spec.train_data is None else str(spec.val_data or spec.train_data)))
    row: dict[str, Any] = {
        "run_id": key.run_id, "status": "ok", "error": None, "sweep": spec.name,
        "task": key.task, "preset": key.preset, "method": key.method, "ratio": key.ratio,
        "views": key.views, "seed": key.seed, "selection": spec.selection, "knob": pruned.knob,
        "ratio_realized_voxels": report.drop["voxels"], "ratio_realized_points": report.drop["points"],
        "ratio_realized_tokens": report.drop["tokens"], "object_voxels_kept": report.drop["object_voxels_kept"],
        "object_tokens_kept": report.drop["object_tokens_kept"],
        "gflops": m.flops.gflops, "params": m.params.get("total"),
        "flops_counter": m.flops.counter, "flops_unsupported_ops": ",".join(sorted(m.flops.unsupported_ops)),
        "device": device_name(device), "torch": torch.__version__, "git_sha": git_sha(),
        "config_hash": key.variant, "eval_samples": report.samples,
        "eval_scenes": config_hash(list(report.evidence.scenes), length=12),
    }
    for module, macs in m.flops.by_module.items():
        row[f"gflops.{module}"] = macs / 1e9
    # Method figures (finetuning budget, channel ratio, ...) as info.* columns; unstructured
    # zeros save no dense compute, so their theoretical count gets a column of its own.
    for name, value in pruned.info.items():
        if isinstance(value, (int, float, str, bool)) or value is None:
            row[f"info.{name}"] = value
    row.update(budget_columns(preset.train.stage_iters[0], pruned.info))
    row["budget.finetune_lr_scale"] = preset.train.finetune_lr_scale
    if isinstance(pruned.info.get("learning_curve"), list):
        row["anchor_curve"] = pruned.info["learning_curve"]  # the stage-1 curve: step, mAP/NDS or mIoU
    if isinstance(pruned.info.get("theoretical_zero_gmacs"), float):
        row["gflops_nonzero_theoretical"] = m.flops.gflops - pruned.info["theoretical_zero_gmacs"]
    if m.latency is not None:
        row["latency_ms_median"] = m.latency.median_ms
        row["latency_ms_p90"] = m.latency.p90_ms
        for module, ms in m.latency.by_module_median_ms.items():
            row[f"latency_ms.{module}"] = ms
    row.update(_metric_columns(report.metrics))
    row["seconds"] = round(time.perf_counter() - started, 1)
    row["finished_at"] = _now()
    return row


def budget_columns(anchor_iters: int, info: dict[str, Any]) -> dict[str, Any]:
    """How many training iterations the run's weights saw, and which parts trained in them.

    Every method starts from the shared stage-1 anchor (`anchor_iters`, all but the predictor),
    then finetunes: `finetune_iters` (+ `sparsity_iters` for sparsity-trained baselines) after it,
    of which `backbone_iters` updated the backbones (all of them unless the method says
    otherwise, as MJP does: its stage 2 trains the predictor alone) and `predictor_iters` the
    predictor."""
    after = int(info.get("finetune_iters", 0) or 0) + int(info.get("sparsity_iters", 0) or 0)
    backbone = int(info.get("backbone_iters", after))
    return {"budget.anchor_iters": anchor_iters, "budget.finetune_iters": after,
            "budget.total_iters": anchor_iters + after, "budget.backbone_iters": anchor_iters + backbone,
            "budget.predictor_iters": int(info.get("predictor_iters", 0) or 0)}


def bootstrap_file(work: Path, run_id: str) -> Path:
    """Where a run leaves its scene-bootstrap replicates for the store (`store.write_run`)."""
    return work / "runs" / run_id / "bootstrap.npz"


def _save_evidence(run_dir: Path, bootstrap: Path, evidence: Any) -> None:
    """The run's per-scene evidence, and its bootstrap replicates (`bootstrap`) when it has two
    scenes or more."""
    from mjpbench.metrics.evidence import bootstrap_of, save_bootstrap, save_evidence

    save_evidence(run_dir / "evidence.npz", evidence)
    bootstrap.unlink(missing_ok=True)
    if len(evidence.scenes) >= 2:
        save_bootstrap(bootstrap, bootstrap_of(evidence))


def _metric_columns(metrics: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        if name == "per_class":
            for cls, errs in value.items():
                for err_name, v in errs.items():
                    out[f"metric.{err_name}.{cls}"] = v
        elif name == "per_class_IoU":
            for cls, v in value.items():
                out[f"metric.iou.{cls}"] = v
        else:
            out[f"metric.{name}"] = value
    return out


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def failed_row(key: RunKey, spec: SweepSpec, error: BaseException) -> dict[str, Any]:
    last = traceback.format_exception_only(type(error), error)[-1].strip()
    return {"run_id": key.run_id, "status": "failed", "error": last, "sweep": spec.name, "task": key.task,
            "preset": key.preset, "method": key.method, "ratio": key.ratio, "views": key.views, "seed": key.seed,
            "selection": spec.selection, "config_hash": key.variant, "git_sha": git_sha(), "torch": torch.__version__,
            "finished_at": _now()}


# A worker process's channel back to the sweep (set by `_init_worker`): ("start", run_id, None)
# when a run begins there, ("train", run_id, StageEvent) for its training progress.
_REPORTS: Any = None


def _init_worker(reports: Any) -> None:
    global _REPORTS
    tune_allocator()  # spawned workers do not run the CLI's main
    _REPORTS = reports


def run_locked(spec: SweepSpec, key: RunKey, store: Path, work: Path,
               make_row: Callable[[], dict[str, Any]]) -> dict[str, Any] | None:
    """Make and store one run's row while this process holds the run's folder (`work_lock`), so
    that two processes given overlapping grids never train one run at once.

    Returns the row written (a failed row where `make_row` raises); None where another process
    finished the run while this one waited its turn (nothing to do); a row of status `HELD`, not
    written, where another process holds the run now (its own process writes its row) or what the
    run needs first: its anchor, or a run `make_row` finds in training elsewhere (it raises `Held`).
    Such a run is left for a later pass rather than waited for, so the process goes on with runs
    it can make."""
    folder = work / "runs" / key.run_id
    try:
        with exclusive(folder):
            if result_store.is_finished(store, key.run_id):
                return None
            require_free(checkpoints.anchor_path(work / "anchors", spec.preset_obj(), key.task, key.seed).parent)
            try:
                row = make_row()
            except Held:
                raise
            except Exception as err:  # noqa: BLE001 - a failed run is a row, and the sweep goes on
                row = failed_row(key, spec, err)
            result_store.write_run(store, row, bootstrap_file(work, key.run_id))
            return row
    except Held as held:
        what = "" if held.folder == folder else f"waits for {held.folder.name}, "
        return {"run_id": key.run_id, "status": HELD, "error": f"{what}held by another process ({held.holder})"}


def _run_and_store(spec: SweepSpec, key: RunKey, store: Path, work: Path, threads: int | None,
                   report_training: bool = False) -> dict[str, Any] | None:
    if threads:
        torch.set_num_threads(threads)
    reports = _REPORTS
    on_train_event = None
    if reports is not None:
        reports.put(("start", key.run_id, None))
        if report_training:
            def on_train_event(event: Any) -> None:
                reports.put(("train", key.run_id, replace(event, run=key.run_id)))
    return run_locked(spec, key, store, work, partial(execute_run, spec, key, work, on_train_event))


def anchor_waves(todo: list[RunKey], preset: Preset, anchors: Path) -> tuple[list[RunKey], list[RunKey]]:
    """Parallel runs that share an anchor must not train it twice at once: where it is not trained
    yet, the first run of each (task, seed) goes in a first wave and every other run after it;
    where it is, its runs need no first wave (and no core idles while one run goes alone)."""
    first: list[RunKey] = []
    seen: set[tuple[str, int]] = set()
    for k in todo:
        if (k.task, k.seed) not in seen:
            seen.add((k.task, k.seed))
            if not checkpoints.anchor_path(anchors, preset, k.task, k.seed).exists():
                first.append(k)
    return first, [k for k in todo if k not in first]


def run_sweep(
    spec: SweepSpec,
    store: Path,
    work: Path,
    jobs: int = 1,
    shard: tuple[int, int] = (0, 1),
    on_event: Callable[[SweepEvent], None] | None = None,
    on_train_event: Callable[[Any], None] | None = None,
) -> SweepSummary:
    """Run (or resume) the sweep's share of runs; rows go to `store`, checkpoints under `work`."""
    on_event = on_event or (lambda _e: None)
    if jobs < 1:
        raise InputError(f"--jobs: must be at least 1, got {jobs}")
    store = result_store.check_writable(store)
    keys = spec.runs()[shard[0] :: shard[1]]
    done_ids = result_store.finished_ids(store)
    todo = [k for k in keys if k.run_id not in done_ids]
    summary = SweepSummary(total=len(keys), skipped=len(keys) - len(todo), done=0, failed=0)
    for i, k in enumerate(keys):
        if k.run_id in done_ids:
            on_event(SweepEvent("skip", k.run_id, i, len(keys)))

    index_of = {k.run_id: i for i, k in enumerate(keys)}

    def record(run_id: str, row: dict[str, Any] | None) -> None:
        on_event(SweepEvent(summary.record(row), run_id, index_of[run_id], len(keys), row))

    if jobs == 1:
        for k in todo:
            on_event(SweepEvent("start", k.run_id, index_of[k.run_id], len(keys)))
            record(k.run_id, run_locked(spec, k, store, work, partial(execute_run, spec, k, work, on_train_event)))
        return summary

    first_wave, second_wave = anchor_waves(todo, spec.preset_obj(), work / "anchors")
    # A run's "start" event is sent when a worker begins it, and its training events (tagged with
    # the run id) come back through a queue; all callbacks run here, in this thread.
    # Cores split evenly between the runs of a wave: a lone first run (the shared anchor of a
    # ratio sweep) gets all of them rather than one core while the others idle.
    cores = os.cpu_count() or 1
    # An explicit OMP_NUM_THREADS (the README's advice on a busy machine) caps every worker.
    cap = int(os.environ["OMP_NUM_THREADS"]) if os.environ.get("OMP_NUM_THREADS", "").isdigit() else cores
    context = get_context("spawn")
    reports = context.Queue()
    started: set[str] = set()

    def start(run_id: str) -> None:
        if run_id not in started:
            started.add(run_id)
            on_event(SweepEvent("start", run_id, index_of[run_id], len(keys)))

    def drain() -> None:
        while True:
            try:
                kind, run_id, event = reports.get_nowait()
            except queue.Empty:
                return
            if kind == "start":
                start(run_id)
            elif on_train_event is not None:
                on_train_event(event)

    with ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_init_worker,
                             initargs=(reports,)) as pool:
        warm_scene_cache(spec, sorted({k.seed for k in todo}), work / "cache", pool, jobs)
        for wave in (first_wave, second_wave):
            threads = max(1, min(cap, cores // max(1, min(jobs, len(wave)))))
            futures = {pool.submit(_run_and_store, spec, k, store, work, threads, on_train_event is not None): k
                       for k in wave}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=REPORT_POLL_S, return_when=FIRST_COMPLETED)
                drain()
                for fut in finished:
                    run_id = futures[fut].run_id
                    start(run_id)  # in case its message is still in flight
                    record(run_id, fut.result())
    drain()
    reports.close()
    return summary
