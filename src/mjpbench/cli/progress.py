"""What the CLI shows while it works, and how it prints tables, whatever the streams are.

On a terminal: rich progress bars, as the commands always drew them. Anywhere else (a file, a
pipe, nohup, CI) a bar renders nothing at all, so `Reporter` writes plain lines instead, one per
event, each stamped with the clock time and the time since the command started, and flushed at
once:

    14:02:13 [0:00:00] sweep ratio-quick started: 3 points, jobs 1
    14:02:13 [0:00:00] point 1/3 started: det-tiny-mjp-r0.00-v1-s0-...
    14:02:14 [0:00:01] point 1/3 stage 1 started: 40 iterations
    14:02:44 [0:00:31] point 1/3 stage 1 20/40 total=1.23 task=1.23 lr=1.00e-03 0.66 it/s, stage time 0:00:30, ETA 0:00:30
    14:05:00 [0:02:47] point 1/3 row written (ok) in 0:02:47: det-tiny-mjp-r0.00-v1-s0-...; 2 left, ETA 0:05:34

Stage starts and ends, evaluations and rows are always written; iteration lines are the first
and last of a stage and otherwise at most one per `LOG_SECONDS` (the trainer reports every
`LOG_EVERY` iterations). Library code never prints: this module turns its events
(`mjpbench.train.trainer.StageEvent`, `mjpbench.sweep.runner.SweepEvent`) into output.

Tables: `output_console` gives a console that is wide when not a terminal (a log has no width to
respect), and `print_table` prints a table whole: as built where it fits, else compact, with
headers wrapped at their spaces rather than cut to "GFLO…".
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rich import box
from rich.console import Console
from rich.measure import Measurement
from rich.progress import Progress, ProgressColumn, TaskID
from rich.table import Table

LOG_SECONDS = 30.0  # at most one iteration line per stage this often (plus its first and last)
LOG_WIDTH = 200  # console width for tables and messages when the output is not a terminal


def hms(seconds: float) -> str:
    """0:02:47."""
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def output_console(stderr: bool = False, **kwargs: Any) -> Console:
    """A console for results: the terminal's width on a terminal, at least `LOG_WIDTH` otherwise
    (rich would assume 80 columns there and cut table headers to fit)."""
    kwargs.setdefault("highlight", False)
    console = Console(stderr=stderr, **kwargs)
    if not console.is_terminal and "width" not in kwargs:
        console.width = max(console.width, LOG_WIDTH)
    return console


def _widths(console: Console, column: Any) -> tuple[int, int]:
    """(longest word, longest line) of a column's header and cells."""
    options = console.options.update_width(10_000)
    measured = [Measurement.get(console, options, r) for r in (column.header, *column.cells)]
    return max(m.minimum for m in measured), max(m.maximum for m in measured)


def print_table(console: Console, table: Table) -> None:
    """Print `table` without cutting a word of a header or cell where the console is wide enough
    for each column's longest word: as built where it fits; else with the columns that hold more
    than one word wrapped (widest first), and drawn compact (no borders, one space between
    columns) where the borders leave too little room. rich left alone would shorten the widest
    columns, single words and all ("GFLO…", "meth…")."""
    wide = console.options.update_width(10_000)
    natural = Measurement.get(console, wide, table).maximum
    if natural <= console.width:
        console.print(table)
        return
    spans = [_widths(console, c) for c in table.columns]
    overhead = natural - sum(hi for _, hi in spans)
    if sum(lo for lo, _ in spans) + overhead > console.width:
        table.box = box.SIMPLE_HEAD
        table.show_edge = False
        table.padding = (0, 0)
        overhead = Measurement.get(console, wide, table).maximum - sum(hi for _, hi in spans)
    widths = [hi for _, hi in spans]
    excess = sum(widths) + overhead - console.width
    while excess > 0:  # narrow the widest column that can still wrap, one character at a time
        room = [(w, i) for i, (w, (lo, _)) in enumerate(zip(widths, spans)) if w > lo]
        if not room:
            break
        widths[max(room)[1]] -= 1
        excess -= 1
    for column, width, (lo, hi) in zip(table.columns, widths, spans):
        if width < hi:
            column.width = width
        column.no_wrap = column.no_wrap or lo == hi  # one word: rich must not shorten it
    console.print(table)


def _metric_text(metrics: dict[str, Any] | None) -> str:
    """'val mAP 0.1234' from an eval's metrics (or a report dict holding them under 'metrics')."""
    if not metrics:
        return ""
    inner = metrics.get("metrics", metrics)
    for key in ("mAP", "mIoU"):
        if isinstance(inner, dict) and key in inner:
            try:
                return f"val {key} {float(inner[key]):.4f}"
            except (TypeError, ValueError):
                return ""
    return ""


class Reporter:
    """A command's progress: rich bars on a terminal, plain timestamped lines anywhere else.

    `columns`: the rich bar's columns. `show`: False prints nothing (`--json`, non-main ranks).
    `stage_bars`: "each" keeps a bar per training stage and prints evaluations and skipped stages
    on the terminal (`mjpbench train`); "current" shows one bar per running point, its current
    stage (sweeps). `since`: a `clock()` reading to count elapsed time from (default: now).
    Use as a context manager around the work; `log` works outside it too."""

    def __init__(self, console: Console, *columns: str | ProgressColumn, show: bool = True,
                 stage_bars: str = "each", transient: bool = False, every_s: float = LOG_SECONDS,
                 clock: Callable[[], float] = time.monotonic, since: float | None = None) -> None:
        self.console = console
        self.show = show
        self.plain = show and not console.is_terminal
        self.stage_bars = stage_bars
        self.every_s = every_s
        self._clock = clock
        self.progress = Progress(*columns, console=console, transient=transient, disable=not show or self.plain)
        self._t0 = clock() if since is None else since  # the lines' elapsed time counts from here
        self._bars: dict[Any, TaskID] = {}  # (run, stage) or run -> the stage bar
        self._stage_t0: dict[tuple[str, Any], float] = {}
        self._stage_first: dict[tuple[str, Any], int] = {}
        self._last_step: dict[tuple[str, Any], float] = {}
        # sweeps
        self._grid: TaskID | None = None
        self._points = 0
        self._point_of: dict[str, int] = {}  # run id -> 1-based point number
        self._point_t0: dict[str, float] = {}
        self._current = ""  # the point running now when events carry no run id (one process)
        self._first_start: float | None = None
        self._finished = 0
        self._skipped = 0

    def __enter__(self) -> Reporter:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.__exit__(*exc)  # type: ignore[arg-type]

    # ---- lines
    def log(self, text: str) -> None:
        """One plain line, only when not on a terminal (a bar shows the same there)."""
        if not self.plain:
            return
        now = self._clock()
        stream = self.console.file
        stream.write(f"{time.strftime('%H:%M:%S')} [{hms(now - self._t0)}] {text}\n")
        stream.flush()

    # ---- counting (scenes rendered, samples written)
    def count(self, description: str, total: int) -> Callable[..., None]:
        """A bar of `total` items; returns the function to call after each item (or `n` items)."""
        task = self.progress.add_task(description, total=total)
        start = self._clock()
        state = {"done": 0, "last": start}
        self.log(f"{description}: {total} to do")

        def advance(n: int = 1) -> None:
            self.progress.advance(task, n)
            state["done"] += n
            now, done = self._clock(), state["done"]
            if done == total:
                self.log(f"{description}: {done}/{total} done in {hms(now - start)}")
            elif now - state["last"] >= self.every_s:
                state["last"] = now
                eta = (total - done) * (now - start) / done
                self.log(f"{description}: {done}/{total}, {hms(now - start)} so far, ETA {hms(eta)}")

        return advance

    # ---- training stages
    def _who(self, run: str) -> str:
        point = self._point_of.get(run or self._current)
        return f"point {point}/{self._points} " if point is not None else ""

    def stage_event(self, event: Any) -> None:
        """A `StageEvent` of `train_mjp` (or a method's finetuning), from this or a worker process
        (then its `run` names the point)."""
        if not self.show:
            return
        tagged = getattr(event, "run", "") or ""
        run = tagged or self._current
        key = (run, event.stage)
        who = self._who(run)
        now = self._clock()
        terms = " ".join(f"{k}={v:.4g}" for k, v in event.losses.items())
        if event.kind == "start":
            self._stage_t0[key] = now
            self._stage_first[key] = event.step  # > 0 when the stage resumed from a checkpoint
            self._last_step.pop(key, None)
            self._stage_bar_start(tagged, event)
            self.log(f"{who}stage {event.stage} started: {event.total} iterations")
        elif event.kind == "step":
            elapsed = now - self._stage_t0.get(key, now)
            done_here = event.step - self._stage_first.get(key, 0)
            rate = event.its_per_s or (done_here / elapsed if elapsed > 0 else 0.0)
            self._stage_bar_step(tagged, event, terms, rate)
            last = self._last_step.get(key)
            if last is None or event.step >= event.total or now - last >= self.every_s:
                self._last_step[key] = now
                eta = hms((event.total - event.step) / rate) if rate > 0 else "?"
                self.log(f"{who}stage {event.stage} {event.step}/{event.total} {terms} lr={event.lr:.2e} "
                         f"{rate:.2f} it/s, stage time {hms(elapsed)}, ETA {eta}")
        elif event.kind == "eval":
            self.log(f"{who}stage {event.stage} eval at step {event.step}: {_metric_text(event.metrics)}")
            if not self.plain and self.stage_bars == "each":
                name = "mAP" if "mAP" in event.metrics else "mIoU"
                self.progress.console.print(f"stage 1 step {event.step}: val {name} = {event.metrics[name]:.4f}")
        elif event.kind == "done":
            took = hms(now - self._stage_t0[key]) if key in self._stage_t0 else "?"
            text = _metric_text(event.metrics)
            self.log(f"{who}stage {event.stage} done in {took}" + (f": {text}" if text else ""))
        elif event.kind == "wait":
            self.log(f"{who}stage {event.stage}: its anchor is in training by another process "
                     f"({event.note or 'unknown'}); waiting to load it")
        elif event.kind == "skip":
            text = f"stage {event.stage}: finished earlier, loaded its checkpoint"
            self.log(who + text)
            if not self.plain and self.stage_bars == "each":
                self.progress.console.print(text)

    def _stage_bar_start(self, tagged: str, event: Any) -> None:
        if self.plain:
            return
        if self.stage_bars == "each":
            self._bars[(tagged, event.stage)] = self.progress.add_task(f"stage {event.stage}", total=event.total, info="")
            return
        # One bar per running point: a worker's point (`tagged`) replaces its own; in one process
        # the new stage replaces whatever bar there is.
        for run in [r for r in self._bars if r == tagged or not tagged]:
            self.progress.remove_task(self._bars.pop(run))
        label = f"  {self._who(tagged)}stage {event.stage}" if tagged else f"  stage {event.stage}"
        self._bars[tagged] = self.progress.add_task(label, total=event.total, info="")

    def _stage_bar_step(self, tagged: str, event: Any, terms: str, rate: float) -> None:
        if self.plain:
            return
        if self.stage_bars == "each":
            bar = self._bars.get((tagged, event.stage))
            info = f"{terms} lr={event.lr:.2e} {rate:.2f} it/s"
        else:
            bar = self._bars.get(tagged)
            info = f"{terms} {rate:.2f} it/s"
        if bar is not None:
            self.progress.update(bar, completed=event.step, info=info)

    # ---- sweeps
    def sweep_begin(self, name: str, points: int, jobs: int = 1) -> None:
        self._points = points
        self._grid = self.progress.add_task(f"sweep {name}", total=points, info="")
        self.log(f"sweep {name} started: {points} points, jobs {jobs}")

    def sweep_event(self, event: Any) -> None:
        """A `SweepEvent`: a point skipped (row already there), started, or its row written."""
        if event.total > self._points:
            self._points = event.total
            if self._grid is not None:
                self.progress.update(self._grid, total=event.total)
        point = event.index + 1
        self._point_of[event.run_id] = point
        now = self._clock()
        where = f"point {point}/{self._points}"
        if event.kind in ("skip", "unneeded"):
            self._skipped += 1
            self.log(f"{where} already done: {event.run_id}" if event.kind == "skip" else
                     f"{where} not needed: {event.run_id} (its run at r spends the target's GFLOPs already)")
        elif event.kind == "start":
            self._current = event.run_id
            self._point_t0[event.run_id] = now
            if self._first_start is None:
                self._first_start = now
            self.log(f"{where} started: {event.run_id}")
            if self._grid is not None:
                self.progress.update(self._grid, info=event.run_id)
        elif event.kind in ("done", "failed"):
            self._finished += 1
            took = hms(now - self._point_t0.get(event.run_id, now))
            left = max(0, self._points - self._finished - self._skipped)
            rate = (now - (self._first_start or now)) / self._finished
            status = "ok" if event.kind == "done" else "failed"
            error = f" ({(event.row or {}).get('error')})" if event.kind == "failed" else ""
            self.log(f"{where} row written ({status}) in {took}: {event.run_id}{error}; {left} left"
                     + (f", ETA {hms(left * rate)}" if left else ""))
            if not self.plain and self.show:
                if event.run_id in self._bars:  # a worker's point: its bar goes with it
                    self.progress.remove_task(self._bars.pop(event.run_id))
                if event.kind == "failed":
                    self.progress.console.print(f"[red]failed[/red] {event.run_id}: {(event.row or {}).get('error')}")
        elif event.kind == "held":
            self._skipped += 1
            self.log(f"{where} left to another process: {event.run_id} ({(event.row or {}).get('error')})")
        if event.kind in ("skip", "unneeded", "done", "failed", "held") and self._grid is not None:
            self.progress.advance(self._grid)

    def sweep_end(self, name: str, summary: Any) -> None:
        self.log(f"sweep {name} finished in {hms(self._clock() - self._t0)}: {summary.done} run, "
                 f"{summary.skipped} already done, {summary.failed} failed"
                 + (f", {summary.held} held by another process" if summary.held else ""))
