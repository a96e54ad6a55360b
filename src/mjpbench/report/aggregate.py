"""From store rows to the numbers a report shows: which rows count, their mean and its 95 % CI.

Only rows with status "ok" are ever averaged; failed rows are listed, never mixed in. Several
rows of one (task, method, ratio, views) point are runs with different seeds: a cell is their
mean, their sample standard deviation (ddof = 1) and, when there are several, the 95 % interval
of the mean (`mjpbench.report.intervals.seed_interval`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import pandas as pd

from mjpbench.errors import InputError
from mjpbench.metrics.evidence import Bootstrap
from mjpbench.report.intervals import Delta, Spread, seed_interval
from mjpbench.store import DEFAULT_MATCH_TARGET, KNOB_SUFFIX_PREFIX, match_target_of

# Store metrics that are fractions in [0, 1] and the paper prints in percent.
PERCENT_METRICS: tuple[str, ...] = ("metric.mAP", "metric.NDS", "metric.mIoU")
DROP_COLUMNS: tuple[str, ...] = (
    "ratio_realized_voxels", "ratio_realized_points", "ratio_realized_tokens", "object_voxels_kept",
    "object_tokens_kept",
)


@dataclass(frozen=True)
class Stat:
    """A cell: the mean over `n` runs and, when n > 1, the sample std and the 95 % interval of
    the mean (`spread`); mean None = no value. A `delta` cell is a difference from the control."""

    mean: float | None
    std: float | None = None
    n: int = 0
    spread: Spread | None = None

    def scaled(self, factor: float) -> Stat:
        """The same statistic in other units (e.g. fraction → percent)."""
        if self.mean is None:
            return self
        spread = None if self.spread is None else self.spread.scaled(factor)
        return Stat(self.mean * factor, None if self.std is None else self.std * factor, self.n, spread)

    @property
    def significant(self) -> bool:
        """Whether the interval excludes 0 (for differences)."""
        return self.spread is not None and self.spread.excludes_zero


MISSING = Stat(None, None, 0)


def stat(values: Iterable[object]) -> Stat:
    """Mean, sample std and 95 % interval of the finite numbers in `values` (None and NaN are
    skipped).

    >>> stat([1.0, 3.0]).std, stat([1.0, 3.0]).spread.half   # t(0.975, 1) * sqrt(2) / sqrt(2)
    (1.4142135623730951, 12.706204736174698)
    """
    numbers = [float(v) for v in values if is_number(v)]
    if not numbers:
        return MISSING
    n = len(numbers)
    mean = math.fsum(numbers) / n
    if n == 1:
        return Stat(mean, None, 1)
    var = math.fsum((v - mean) ** 2 for v in numbers) / (n - 1)
    return Stat(mean, math.sqrt(var), n, seed_interval(numbers))


def delta_stat(delta: Delta | None) -> Stat:
    """A difference from the control as a cell (MISSING when there is none)."""
    if delta is None:
        return MISSING
    return Stat(delta.estimate, None, delta.pairs, delta.spread)


def is_number(value: object) -> bool:
    """Whether `value` converts to a finite float (None, NaN and bools do not count)."""
    if value is None or isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def column(frame: pd.DataFrame, name: str) -> list[object]:
    """A column's values as a list; all None when the rows do not have that column."""
    if name not in frame.columns:
        return [None] * len(frame)
    return frame[name].tolist()


@dataclass(frozen=True)
class Selection:
    """The rows a report is built from: `ok` (status "ok") and `failed`, of one preset, and the
    runs' scene-bootstrap replicates by run id (those the store holds)."""

    preset: str
    ok: pd.DataFrame
    failed: pd.DataFrame
    source: str  # the store (or other origin) named in messages
    bootstraps: Mapping[str, Bootstrap] = field(default_factory=dict)


def select_rows(frame: pd.DataFrame, source: str, preset: str | None = None, sweep: str | None = None,
                bootstraps: Mapping[str, Bootstrap] | None = None) -> Selection:
    """Rows of one preset (and optionally one sweep), split into ok and failed.

    A report never mixes presets (they are different models): with `preset` None the rows must
    hold exactly one. Raises `InputError` when no rows are left.
    """
    if frame.empty:
        raise InputError(f"{source}: no result rows")
    rows = frame
    if sweep is not None:
        sweeps = sorted({str(s) for s in column(rows, "sweep") if s is not None and s == s})
        rows = rows[[s == sweep for s in column(rows, "sweep")]]
        if rows.empty:
            raise InputError(f"--sweep: no rows of sweep {sweep!r} in {source} (it holds: {', '.join(sweeps) or 'none'})")
    presets = sorted({str(p) for p in column(rows, "preset")})
    if preset is None:
        if len(presets) > 1:
            raise InputError(f"--preset: {source} holds rows of several presets ({', '.join(presets)}); choose one")
        preset = presets[0]
    elif preset not in presets:
        raise InputError(f"--preset: no rows of preset {preset!r} in {source} (it holds: {', '.join(presets)})")
    rows = rows[[str(p) == preset for p in column(rows, "preset")]]
    status = column(rows, "status")
    ok = rows[[s == "ok" for s in status]].reset_index(drop=True)
    failed = rows[[s != "ok" for s in status]].reset_index(drop=True)
    return Selection(preset, ok, failed, source, dict(bootstraps or {}))


def ratio_key(value: object) -> float:
    """Ratios as grouping keys: rounded so 0.1 + 0.2 and 0.3 are one point."""
    return round(float(value), 6)  # type: ignore[arg-type]


def subset(frame: pd.DataFrame, **equal: object) -> pd.DataFrame:
    """Rows whose columns equal the given values (ratio compared after `ratio_key`)."""
    mask = [True] * len(frame)
    for name, want in equal.items():
        values = column(frame, name)
        if name == "ratio":
            target = ratio_key(want)
            mask = [m and is_number(v) and ratio_key(v) == target for m, v in zip(mask, values)]
        else:
            mask = [m and v == want for m, v in zip(mask, values)]
    return frame[mask].reset_index(drop=True)


def primary_views(frame: pd.DataFrame) -> int | None:
    """The predictor view count the main tables use: 1 (the paper's front view) when present,
    else the smallest present."""
    views = int_values(frame, "views")
    if not views:
        return None
    return 1 if 1 in views else views[0]


def int_values(frame: pd.DataFrame, name: str) -> list[int]:
    """The distinct integer values of a column (views, seed), sorted; missing values skipped."""
    return sorted({int(v) for v in column(frame, name) if is_number(v)})  # type: ignore[call-overload]


def sorted_ratios(frame: pd.DataFrame) -> list[float]:
    return sorted({ratio_key(v) for v in column(frame, "ratio") if is_number(v)})


def base_config(config_hash: str | None) -> str | None:
    """A row's configuration without the suffix a matched-GFLOPs or knob-curve run adds to its
    hash ("f56f9008-matched" -> "f56f9008"): those runs share the preset, budgets and options."""
    return None if config_hash is None else config_hash.split("-", 1)[0]


def _suffix(config_hash: object) -> str:
    text = str(config_hash) if config_hash is not None and config_hash == config_hash else ""
    return text.split("-", 1)[1] if "-" in text else ""


def comparison(config_hash: object) -> str:
    """How a run was compared, from the suffix its run adds to the configuration hash:
    "matched" (`compare-methods`: at MJP's GFLOPs), "matched_to" (`compare-methods --match-to`: at
    another method's GFLOPs, see `match_target`), "knob" (a point of `compare-methods --knobs`'
    curves, "-k0.300") or "plain" (at the sweep's ratio and the method's own knob)."""
    suffix = _suffix(config_hash)
    target = match_target_of(suffix)
    if target is not None:
        return "matched" if target == DEFAULT_MATCH_TARGET else "matched_to"
    return "knob" if suffix.startswith(KNOB_SUFFIX_PREFIX) else "plain"


def match_target(config_hash: object) -> str | None:
    """The method whose GFLOPs a matched run was matched to ("mjp" for Table III's), None for a run
    that was not matched."""
    return match_target_of(_suffix(config_hash))


def matched_to(frame: pd.DataFrame, target: str) -> pd.DataFrame:
    """The rows of runs matched to `target`'s GFLOPs ("mjp": Table III's matched rows)."""
    return frame[[match_target(h) == target for h in column(frame, "config_hash")]].reset_index(drop=True)


def compared(frame: pd.DataFrame, kind: str) -> pd.DataFrame:
    """The rows of one comparison kind (see `comparison`)."""
    return frame[[comparison(h) == kind for h in column(frame, "config_hash")]].reset_index(drop=True)


def preferring(frame: pd.DataFrame, kinds: tuple[str, ...]) -> pd.DataFrame:
    """For each method and task, its rows of the first comparison kind in `kinds` it has: a method
    run both at the comparison ratio and at MJP's GFLOPs is never averaged across the two, and a
    method matched on one task only keeps its plain rows of the other (see `kinds_chosen`)."""
    chosen = kinds_chosen(frame, kinds)
    kinds_of = [comparison(h) for h in column(frame, "config_hash")]
    keys = zip(column(frame, "method"), column(frame, "task"))
    mask = [k == chosen[(str(m), str(t))] for k, (m, t) in zip(kinds_of, keys)]
    return frame[mask].reset_index(drop=True)


def kinds_chosen(frame: pd.DataFrame, kinds: tuple[str, ...]) -> dict[tuple[str, str], str]:
    """(method, task) -> the first comparison kind in `kinds` that method has rows of on that task
    ("" where it has none of them)."""
    have: dict[tuple[str, str], set[str]] = {}
    for h, m, t in zip(column(frame, "config_hash"), column(frame, "method"), column(frame, "task")):
        have.setdefault((str(m), str(t)), set()).add(comparison(h))
    return {key: next((k for k in kinds if k in got), "") for key, got in have.items()}


def mixed_configs(frame: pd.DataFrame) -> list[str]:
    """The distinct configurations of a group's rows, when there are several (a warning: rows of
    different budgets or options are being averaged together)."""
    hashes = sorted({str(base_config(str(h))) for h in column(frame, "config_hash") if h is not None and h == h})
    return hashes if len(hashes) > 1 else []


def devices(frame: pd.DataFrame) -> list[str]:
    return sorted({str(d) for d in column(frame, "device") if d is not None and d == d})
