"""The paper-preset model's cost beside the paper's: GFLOPs per module and CPU latency (issue 15).

No paper-scale weights exist here, so these rows are not runs of the store: they come from
`benchmarks/paper_gflops.py`, which builds the paper preset untrained and measures it (MACs
depend only on shapes and on which input units are kept; latency, when asked for, is the anchor
and every ratio of a task timed interleaved in one process on one thread). `parse_paper_scale`
reads that file's content, checking every field it uses, and `paper_scale_table` turns it into a
report table. Nothing here reads a file: the CLI does.

The file: {source name: [row, ...]}, each row {"task", "ratio", "gflops", "by_module": {module:
GFLOPs}, "drop": {"voxels", "tokens", ...}, "samples", "preset" ("paper"; files from before it was
recorded lack it and were the paper preset's), optionally "latency": {"median_ms",
"p90_ms", "rounds", "warmup", "device", "pass"}}. A latency ratio is taken only between rows of
one source and task whose latency carries the same "pass" (timed in one interleaved loop).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from mjpbench.errors import InputError
from mjpbench.report import paper_reference as paper
from mjpbench.report.aggregate import MISSING, Stat
from mjpbench.report.table import Cell, Column, Table

# Module groups of the table: the three the paper's argument turns on, and the dense rest that
# does not shrink with the input.
CAMERA = ("camera_backbone", "view_transform")
LIDAR = ("voxel_encoder", "sparse_encoder")
PREDICTOR = ("predictor", "index_multiplier")
DENSE = ("fuser", "bev_encoder", "head")
PRESET = "paper"


@dataclass(frozen=True)
class PaperScaleLatency:
    median_ms: float
    p90_ms: float
    rounds: int
    warmup: int
    device: str
    pass_id: str  # rows timed in one interleaved loop share it


@dataclass(frozen=True)
class PaperScaleRow:
    source: str  # "synthetic", "real nuScenes sample", ...
    task: str
    ratio: float
    gflops: float
    by_module: Mapping[str, float]
    drop_voxels: float
    drop_tokens: float
    samples: int
    latency: PaperScaleLatency | None

    def module_sum(self, names: tuple[str, ...]) -> float:
        return math.fsum(self.by_module.get(n, 0.0) for n in names)


def _number(value: object, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: expected a number, got {value!r}")
    if positive and value <= 0:
        raise InputError(f"{where}: must be above 0, got {value!r}")
    if value < 0:
        raise InputError(f"{where}: must not be negative, got {value!r}")
    return float(value)


def _count(value: object, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{where}: expected a whole number of at least {minimum}, got {value!r}")
    return value


def _mapping(value: object, where: str) -> Mapping[str, object]:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected an object, got {type(value).__name__}")
    return value


def _latency(value: object, where: str) -> PaperScaleLatency | None:
    if value is None:
        return None
    lat = _mapping(value, where)
    for key in ("device", "pass"):
        if not isinstance(lat.get(key), str) or not lat.get(key):
            raise InputError(f"{where}.{key}: expected a non-empty string, got {lat.get(key)!r}")
    return PaperScaleLatency(_number(lat.get("median_ms"), f"{where}.median_ms", positive=True),
                             _number(lat.get("p90_ms"), f"{where}.p90_ms", positive=True),
                             _count(lat.get("rounds"), f"{where}.rounds", 1),
                             _count(lat.get("warmup"), f"{where}.warmup", 0),
                             str(lat["device"]), str(lat["pass"]))


def parse_paper_scale(data: object, source: str) -> tuple[PaperScaleRow, ...]:
    """The rows of a paper-scale measurement file's parsed JSON; `source` (the file's path) starts
    every error message, which names the field at fault. Raises `InputError`."""
    top = _mapping(data, source)
    if not top:
        raise InputError(f"{source}: holds no measurements")
    rows: list[PaperScaleRow] = []
    seen: set[tuple[str, str, float]] = set()
    for name, entries in top.items():
        if not isinstance(entries, list) or not entries:
            raise InputError(f"{source}: [{name!r}]: expected a non-empty list of rows")
        for i, entry in enumerate(entries):
            where = f"{source}: [{name!r}][{i}]"
            row = _mapping(entry, where)
            if row.get("preset", PRESET) != PRESET:
                raise InputError(f"{where}.preset: this table is the {PRESET} preset's, got {row.get('preset')!r}")
            task = row.get("task")
            if task not in paper.BY_TASK:  # the tasks the paper's Tables I and II report
                raise InputError(f"{where}.task: expected one of {', '.join(paper.BY_TASK)}, got {task!r}")
            ratio = _number(row.get("ratio"), f"{where}.ratio")
            if ratio >= 1:
                raise InputError(f"{where}.ratio: must be below 1, got {ratio!r}")
            if (name, str(task), ratio) in seen:
                raise InputError(f"{where}: a second {task} row at r = {ratio:g}")
            seen.add((name, str(task), ratio))
            modules = _mapping(row.get("by_module"), f"{where}.by_module")
            by_module = {str(k): _number(v, f"{where}.by_module.{k}") for k, v in modules.items()}
            drop = _mapping(row.get("drop"), f"{where}.drop")
            rows.append(PaperScaleRow(
                name, str(task), ratio, _number(row.get("gflops"), f"{where}.gflops", positive=True), by_module,
                _number(drop.get("voxels"), f"{where}.drop.voxels"), _number(drop.get("tokens"), f"{where}.drop.tokens"),
                _count(row.get("samples"), f"{where}.samples", 1), _latency(row.get("latency"), f"{where}.latency")))
    return tuple(sorted(rows, key=lambda r: (r.task, r.source, r.ratio)))


def _anchor(rows: tuple[PaperScaleRow, ...], row: PaperScaleRow) -> PaperScaleRow | None:
    for other in rows:
        if other.source == row.source and other.task == row.task and other.ratio == 0.0:
            return other
    return None


def latency_vs_anchor(rows: tuple[PaperScaleRow, ...], row: PaperScaleRow) -> float | None:
    """`row`'s median latency over its anchor's, when both were timed in one interleaved pass."""
    anchor = _anchor(rows, row)
    if anchor is None or row.latency is None or anchor.latency is None or anchor.latency.pass_id != row.latency.pass_id:
        return None
    return row.latency.median_ms / anchor.latency.median_ms


def _paper_ratio(task: str, ratio: float, name: str) -> float | None:
    value, anchor = paper.reported_value(task, ratio, name), paper.reported_value(task, 0.0, name)
    return None if value is None or anchor is None else value / anchor


def _cell(value: float | None) -> Cell:
    return MISSING if value is None else Stat(value, None, 1)


COLUMNS: tuple[Column, ...] = (
    Column("task", "Task", "Task"),
    Column("input", "Input", "Input"),
    Column("ratio", "r", "$r$", "ratio"),
    Column("gflops", "GFLOPs (MACs)", "GFLOPs (MACs)", "sig"),
    Column("gflops_x", "× anchor GFLOPs", r"$\times$ anchor GFLOPs", "frac"),
    Column("camera", "Camera backbone", "Camera backbone", "sig"),
    Column("lidar", "LiDAR encoder", "LiDAR encoder", "sig"),
    Column("predictor", "Predictor", "Predictor", "sig"),
    Column("dense", "Fuser + BEV encoder + head", "Fuser + BEV encoder + head", "sig"),
    Column("drop_vox", "Drop vox. (%)", r"Drop vox. (\%)", "pct"),
    Column("drop_tok", "Drop tok. (%)", r"Drop tok. (\%)", "pct"),
    Column("latency", "CPU latency (ms)", "CPU latency (ms)", "ms"),
    Column("latency_x", "× anchor latency", r"$\times$ anchor latency", "frac"),
    Column("paper_gflops", "Paper GFLOPs", "Paper GFLOPs", "sig"),
    Column("paper_gflops_x", "Paper × anchor GFLOPs", r"Paper $\times$ anchor GFLOPs", "frac"),
    Column("paper_latency", "Paper latency (ms, RTX 4090)", "Paper latency (ms, RTX 4090)", "ms"),
    Column("paper_latency_x", "Paper × anchor latency", r"Paper $\times$ anchor latency", "frac"),
)


def paper_scale_table(rows: tuple[PaperScaleRow, ...], file_name: str) -> Table:
    """One line per measured (task, input, ratio), in that order, with the paper's reported
    totals where it reports that row (Table I: det anchor and 50 %; Table II: seg anchor and 30 %)."""
    lines: list[tuple[Cell, ...]] = []
    for row in rows:
        anchor = _anchor(rows, row)
        lines.append((
            row.task, row.source, Stat(row.ratio, None, 1), Stat(row.gflops, None, 1),
            _cell(None if anchor is None else row.gflops / anchor.gflops),
            Stat(row.module_sum(CAMERA), None, 1), Stat(row.module_sum(LIDAR), None, 1),
            Stat(row.module_sum(PREDICTOR), None, 1), Stat(row.module_sum(DENSE), None, 1),
            Stat(100.0 * row.drop_voxels, None, 1), Stat(100.0 * row.drop_tokens, None, 1),
            _cell(None if row.latency is None else row.latency.median_ms), _cell(latency_vs_anchor(rows, row)),
            _cell(paper.reported_value(row.task, row.ratio, "gflops")),
            _cell(_paper_ratio(row.task, row.ratio, "gflops")),
            _cell(paper.reported_value(row.task, row.ratio, "latency_ms_median")),
            _cell(_paper_ratio(row.task, row.ratio, "latency_ms_median")),
        ))
    timed = [r.latency for r in rows if r.latency is not None]
    if timed:
        devices = sorted({t.device for t in timed})
        rounds = sorted({(t.rounds, t.warmup) for t in timed})
        timing = (f"CPU latency: median of batch-1 forwards on {', '.join(devices)}, the anchor and every ratio of a "
                  "task and input timed interleaved in one process ("
                  + "; ".join(f"{n} rounds after {w} warm-up" for n, w in rounds)
                  + "), voxelization included and the predictor for pruned rows; × anchor within that pass. ")
    else:
        timing = "CPU latency: not measured in this file (benchmarks/paper_gflops.py --latency-rounds N). "
    samples = sorted({r.samples for r in rows})
    caption = ("The paper preset (DeiT camera backbone, paper-scale BEV grid and head), untrained: no paper-scale "
               "weights exist here, and MACs depend only on the shapes and on which input units are kept, so the "
               "anchor's count is exact and a pruned row's is that of region-wise top-k masks from an untrained "
               "predictor (exactly r of the voxels and camera tokens, not the cells a trained one picks). GFLOPs: "
               f"MACs (fvcore), the mean over {'/'.join(str(s) for s in samples)} sample(s) of each input. LiDAR "
               "encoder: voxel + sparse encoder; Predictor: the predictor and the index multiplier. " + timing
               + "Paper columns: Tables I and II as reported (nuScenes val, RTX 4090), where the paper reports "
               f"that row. From {file_name}.")
    return Table("paper_scale", "Paper preset: GFLOPs and CPU latency", caption, COLUMNS, tuple(lines))
