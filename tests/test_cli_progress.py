"""`mjpbench.cli.progress`: plain progress lines when not on a terminal, tables that keep their headers."""

import io
import re

from rich.console import Console

from mjpbench.cli import sweep as sweep_cli
from mjpbench.cli.progress import Reporter, hms
from mjpbench.store import write_row
from mjpbench.sweep.runner import SweepEvent, SweepSummary
from mjpbench.sweep.spec import parse_spec
from mjpbench.train.trainer import StageEvent

ANSI = re.compile(r"\x1b\[[0-9;]*m")


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _plain(clock: Clock, **kwargs) -> tuple[Reporter, io.StringIO]:
    stream = io.StringIO()
    return Reporter(Console(file=stream), clock=clock, **kwargs), stream


def _texts(stream: io.StringIO) -> list[str]:
    lines = stream.getvalue().splitlines()
    assert all(re.match(r"\d\d:\d\d:\d\d \[\d+:\d\d:\d\d\] ", line) for line in lines), lines
    return [line.split("] ", 1)[1] for line in lines]


def test_hms():
    assert hms(0) == "0:00:00" and hms(61.4) == "0:01:01" and hms(3 * 3600 + 5) == "3:00:05"


def test_step_lines_come_at_most_every_log_seconds_with_an_eta():
    clock = Clock()
    reporter, stream = _plain(clock, every_s=30.0)
    with reporter:
        reporter.stage_event(StageEvent("start", 2, 0, 100))
        for step in range(10, 101, 10):  # one event per 10 iterations, 10 s apart
            clock.now += 10
            reporter.stage_event(StageEvent("step", 2, step, 100, {"cons": 0.5}, 1e-3, 1.0))
        reporter.stage_event(StageEvent("done", 2))
    texts = _texts(stream)
    assert texts[0] == "stage 2 started: 100 iterations"
    steps = [t for t in texts if re.match(r"stage 2 \d+/100 ", t)]
    # the first, then one per 30 s, and the last
    assert [t.split()[2] for t in steps] == ["10/100", "40/100", "70/100", "100/100"]
    assert steps[0] == "stage 2 10/100 cons=0.5 lr=1.00e-03 1.00 it/s, stage time 0:00:10, ETA 0:01:30"
    assert texts[-1] == "stage 2 done in 0:01:40"
    lines = stream.getvalue().splitlines()
    assert "[0:00:00] stage 2 started" in lines[0] and "[0:01:40] stage 2 done" in lines[-1]  # time since the start


def test_an_event_without_a_rate_gets_one_from_the_clock():
    clock = Clock()
    reporter, stream = _plain(clock)
    reporter.stage_event(StageEvent("start", 4, 0, 40))
    clock.now += 20
    reporter.stage_event(StageEvent("step", 4, 10, 40, {"task": 2.0}, 1e-4))  # finetuning sends no its_per_s
    assert _texts(stream)[-1].endswith("0.50 it/s, stage time 0:00:20, ETA 0:01:00")


def test_a_resumed_stage_counts_its_rate_from_the_step_it_resumed_at():
    clock = Clock()
    reporter, stream = _plain(clock)
    reporter.stage_event(StageEvent("start", 4, 1000, 2250))  # 1000 iterations done by an earlier process
    clock.now += 40
    reporter.stage_event(StageEvent("step", 4, 1020, 2250, {"task": 2.0}, 1e-4))
    # 20 iterations in 40 s, not 1020: the ETA is the 1230 left at 0.5 it/s
    assert _texts(stream)[-1].endswith("0.50 it/s, stage time 0:00:40, ETA 0:41:00")


def test_sweep_lines_name_the_point_and_estimate_what_is_left():
    clock = Clock()
    reporter, stream = _plain(clock, stage_bars="current")
    with reporter:
        reporter.sweep_begin("r", 4, jobs=2)
        reporter.sweep_event(SweepEvent("skip", "a", 0, 4))
        reporter.sweep_event(SweepEvent("start", "b", 1, 4))
        reporter.sweep_event(SweepEvent("start", "c", 2, 4))
        # worker processes' events carry their run id
        reporter.stage_event(StageEvent("start", 3, 0, 5, run="c"))
        reporter.stage_event(StageEvent("start", 3, 0, 7, run="b"))
        clock.now += 100
        reporter.sweep_event(SweepEvent("done", "b", 1, 4, {"status": "ok"}))
        reporter.sweep_event(SweepEvent("start", "d", 3, 4))
        clock.now += 50
        reporter.sweep_event(SweepEvent("failed", "c", 2, 4, {"status": "failed", "error": "ValueError: x"}))
        clock.now += 50
        reporter.sweep_event(SweepEvent("done", "d", 3, 4, {"status": "ok"}))
        reporter.sweep_end("r", SweepSummary(total=4, skipped=1, done=2, failed=1))
    assert _texts(stream) == [
        "sweep r started: 4 points, jobs 2",
        "point 1/4 already done: a",
        "point 2/4 started: b",
        "point 3/4 started: c",
        "point 3/4 stage 3 started: 5 iterations",
        "point 2/4 stage 3 started: 7 iterations",
        "point 2/4 row written (ok) in 0:01:40: b; 2 left, ETA 0:03:20",
        "point 4/4 started: d",
        "point 3/4 row written (failed) in 0:02:30: c (ValueError: x); 1 left, ETA 0:01:15",
        "point 4/4 row written (ok) in 0:01:40: d; 0 left",
        "sweep r finished in 0:03:20: 2 run, 1 already done, 1 failed",
    ]


def test_on_a_terminal_there_are_bars_and_no_log_lines():
    stream = io.StringIO()
    reporter = Reporter(Console(file=stream, force_terminal=True, width=100), show=True)
    assert not reporter.plain
    with reporter:
        reporter.log("not for terminals")
        reporter.stage_event(StageEvent("start", 1, 0, 10))
        reporter.stage_event(StageEvent("step", 1, 10, 10, {"task": 1.0}, 1e-3, 3.0))
    out = stream.getvalue()
    assert "not for terminals" not in out and "started:" not in out
    assert "stage 1" in out and "100%" in out  # the bar


def test_nothing_at_all_when_not_shown():
    clock = Clock()
    reporter, stream = _plain(clock, show=False)
    with reporter:
        reporter.log("x")
        reporter.stage_event(StageEvent("start", 1, 0, 10))
    assert stream.getvalue() == ""


def test_the_sweep_table_at_80_columns_cuts_no_header_or_value(tmp_path, monkeypatch, capsys):
    spec = parse_spec({"name": "t", "preset": "tiny", "methods": ["random_cells", "mjp"], "ratios": [0.5],
                       "budget": {"iters": [1, 1, 1, 1]}}, "t.toml")
    store = tmp_path / "store"
    wide = {"task": "det", "preset": "tiny", "ratio": 0.5, "views": 1, "seed": 0, "knob": 0.4125,
            "gflops": 123.456, "latency_ms_median": 1234.56, "metric.mAP": 0.09123,
            "ratio_realized_voxels": 0.5, "ratio_realized_tokens": 0.5}
    for key, status in zip(spec.runs(), ("ok", "failed")):
        write_row(store, {**wide, "run_id": key.run_id, "method": key.method, "status": status})
    monkeypatch.setenv("TTY_COMPATIBLE", "1")  # rich: treat stdout as a terminal ...
    monkeypatch.setenv("COLUMNS", "80")  # ... 80 columns wide
    sweep_cli._print_summary(spec, store, SweepSummary(total=2, skipped=0, done=1, failed=1))
    out = ANSI.sub("", capsys.readouterr().out)
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 80, out
    assert "…" not in out, out
    words = " ".join(lines).split()
    for word in ("task", "method", "ratio", "views", "knob", "status", "GFLOPs", "(MACs)", "latency", "ms", "mAP",
                 "mIoU", "drop", "vox/tok", "random_cells", "failed", "123.46", "1234.6", "0.0912", "0.50/0.50"):
        assert word in words, (word, out)
