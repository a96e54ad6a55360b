"""Latency at batch 1: warm-up, repeats, median and p90, total and per top-level module.

Per-module times come from forward pre/post hooks on the model's nine named submodules; on CUDA
every timestamp is taken after `torch.cuda.synchronize()` so it measures finished work, not
queued kernels. Total time is one full `forward` (voxelization, frustum geometry and keep
selection included; they run outside the nine modules and are reported as "other"). When
several configurations (ratios) are compared they are run interleaved, one forward of each per
round, so drifts of a shared machine hit all of them alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import nn

from mjpbench.measure.flops import MODULE_NAMES


@dataclass
class LatencyReport:
    """Milliseconds: median and p90 of the total and of each module (plus "other")."""

    median_ms: float
    p90_ms: float
    by_module_median_ms: dict[str, float]
    by_module_p90_ms: dict[str, float]
    repeats: int
    warmup: int
    device: str
    includes_voxelization: bool = True
    includes_predictor: bool = True
    samples_ms: list[float] = field(default_factory=list, repr=False)


def device_name(device: torch.device) -> str:
    """A human name for the device (GPU model, or the CPU and its thread count)."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    import platform

    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def _quantile(values: Sequence[float], q: float) -> float:
    return float(torch.tensor(list(values), dtype=torch.float64).quantile(q))


class _ModuleTimer:
    """Forward hooks that accumulate wall time per named submodule during one call."""

    def __init__(self, model: nn.Module, names: Sequence[str], sync: Callable[[], None], clock: Callable[[], float]) -> None:
        self.sync = sync
        self.clock = clock
        self.elapsed: dict[str, float] = {}
        self._start: dict[str, float] = {}
        self._handles = []
        for name in names:
            module = getattr(model, name, None)
            if module is None:
                continue
            self._handles.append(module.register_forward_pre_hook(self._pre(name)))
            self._handles.append(module.register_forward_hook(self._post(name)))

    def _pre(self, name: str) -> Callable[..., None]:
        def hook(module: nn.Module, args: object) -> None:
            self.sync()
            self._start[name] = self.clock()

        return hook

    def _post(self, name: str) -> Callable[..., None]:
        def hook(module: nn.Module, args: object, output: object) -> None:
            self.sync()
            self.elapsed[name] = self.elapsed.get(name, 0.0) + self.clock() - self._start.pop(name)

        return hook

    def reset(self) -> None:
        self.elapsed = {}

    def remove(self) -> None:
        for h in self._handles:
            h.remove()


def measure_latency(
    model: nn.Module,
    runs: Sequence[Callable[[], object]],
    repeats: int = 20,
    warmup: int = 3,
    device: torch.device | None = None,
    includes_predictor: Sequence[bool] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> list[LatencyReport]:
    """Time each zero-argument `runs[i]` (one forward of `model` each), interleaved per round.

    Returns one report per run, in order. `includes_predictor[i]` records whether run i ran
    the predictor (mode "off" does not). `clock` is wall time by default; `time.process_time`
    gives this process's CPU time instead, which other processes on a shared CPU disturb far
    less (it is a cost, not a latency, once several threads run in parallel).
    """
    if repeats < 1:
        from mjpbench.errors import InputError

        raise InputError(f"repeats: must be at least 1, got {repeats}")
    device = device or next(model.parameters()).device
    sync: Callable[[], None] = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    timer = _ModuleTimer(model, MODULE_NAMES, sync, clock)
    totals: list[list[float]] = [[] for _ in runs]
    modules: list[list[dict[str, float]]] = [[] for _ in runs]
    try:
        with torch.no_grad():
            for round_index in range(warmup + repeats):
                for i, run in enumerate(runs):
                    timer.reset()
                    sync()
                    start = clock()
                    run()
                    sync()
                    total = clock() - start
                    if round_index >= warmup:
                        totals[i].append(total * 1e3)
                        per = {k: v * 1e3 for k, v in timer.elapsed.items()}
                        per["other"] = total * 1e3 - sum(per.values())
                        modules[i].append(per)
    finally:
        timer.remove()
    reports = []
    names = [*MODULE_NAMES, "other"]
    for i in range(len(runs)):
        med = {n: _quantile([m.get(n, 0.0) for m in modules[i]], 0.5) for n in names}
        p90 = {n: _quantile([m.get(n, 0.0) for m in modules[i]], 0.9) for n in names}
        reports.append(
            LatencyReport(
                median_ms=_quantile(totals[i], 0.5),
                p90_ms=_quantile(totals[i], 0.9),
                by_module_median_ms=med,
                by_module_p90_ms=p90,
                repeats=repeats,
                warmup=warmup,
                device=device_name(device),
                includes_voxelization=True,
                includes_predictor=True if includes_predictor is None else bool(includes_predictor[i]),
                samples_ms=totals[i],
            )
        )
    return reports
