"""Sweep specs: a grid of runs, from a TOML file (`mjpbench run sweeps/NAME.toml`) or built by
the `sweep` commands. Validation names the file and field at fault.

```toml
name = "ratio"            # required
preset = "small"          # small | small-v1 | paper | tiny
tasks = ["det"]           # det, seg
methods = ["mjp"]
views = [1]
seeds = [0]
selection = "topk"        # or "threshold"
ratios = [0.0, 0.3, 0.5]  # or a range table:  [ratio]  from = 0.0  to = 0.6  step = 0.1

[budget]                  # optional: override the preset's training budget
iters = [600, 150, 150, 150]
train_samples = 400
val_samples = 50
finetune_lr_scale = 0.1   # stages 2-4 and baselines at a tenth of the schedule's learning rates

[measure]                 # optional
samples = 2               # samples averaged for GFLOPs
repeats = 10              # latency repeats after warm-up

[data]                    # optional: nuScenes-format dataroots instead of synthetic scenes
train = "/data/nuscenes"
val = "/data/nuscenes"

[[grid]]                  # optional, repeatable: the runs are the union of these sub-grids, each
ratios = [0.5]            # taking tasks/methods/ratios/views/seeds from the top level unless it
views = [1, 2, 4, 6]      # sets them (e.g. a ratio sweep at 1 view plus a views sweep at r = 0.5)
```
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mjpbench import synth
from mjpbench.config_hash import config_hash
from mjpbench.data.classes import PREDICTOR_VIEW_ORDER
from mjpbench.errors import InputError
from mjpbench.presets import PRESETS, Preset, get_preset
from mjpbench.store import RunKey

TASKS = ("det", "seg")
SELECTIONS = ("topk", "threshold")


def known_methods() -> tuple[str, ...]:
    from mjpbench.methods import METHODS

    return tuple(METHODS)


@dataclass(frozen=True)
class Budget:
    iters: tuple[int, int, int, int] | None = None
    train_samples: int | None = None
    val_samples: int | None = None
    finetune_lr_scale: float | None = None  # `TrainConfig.finetune_lr_scale`


@dataclass(frozen=True)
class MeasureOptions:
    samples: int = 2
    repeats: int = 10


@dataclass(frozen=True)
class Grid:
    """One product grid of runs."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    ratios: tuple[float, ...]
    views: tuple[int, ...]
    seeds: tuple[int, ...]


@dataclass(frozen=True)
class SweepSpec:
    name: str
    preset: str = "small"
    tasks: tuple[str, ...] = ("det",)
    methods: tuple[str, ...] = ("mjp",)
    ratios: tuple[float, ...] = (0.5,)
    views: tuple[int, ...] = (1,)
    seeds: tuple[int, ...] = (0,)
    selection: str = "topk"
    budget: Budget = field(default_factory=Budget)
    measure: MeasureOptions = field(default_factory=MeasureOptions)
    train_data: str | None = None
    val_data: str | None = None
    grids: tuple[Grid, ...] = ()  # empty: the one grid of the fields above

    def __post_init__(self) -> None:
        validate(self, source="sweep")

    def preset_obj(self) -> Preset:
        """The preset with this sweep's budget overrides applied."""
        p = get_preset(self.preset)
        t = p.train
        if self.budget.iters is not None:
            t = replace(t, stage_iters=self.budget.iters)
        if self.budget.train_samples is not None:
            t = replace(t, train_samples=self.budget.train_samples)
        if self.budget.val_samples is not None:
            t = replace(t, val_samples=self.budget.val_samples)
        if self.budget.finetune_lr_scale is not None:
            t = replace(t, finetune_lr_scale=self.budget.finetune_lr_scale)
        return replace(p, train=t)

    @property
    def variant(self) -> str:
        """Hash of what, besides the run key, a run's result depends on."""
        return config_hash({"preset": self.preset_obj(), "selection": self.selection, "measure": self.measure,
                            "data": (self.train_data, self.val_data), "world": synth.WORLD_VERSION}, length=8)

    def with_seeds(self, seeds: tuple[int, ...]) -> SweepSpec:
        """The same sweep over other seeds (in every sub-grid)."""
        return replace(self, seeds=seeds, grids=tuple(replace(g, seeds=seeds) for g in self.grids))

    def with_methods(self, methods: tuple[str, ...]) -> SweepSpec:
        """The same sweep over only `methods` (each one the spec runs), in the spec's order; a
        sub-grid left with none of them is dropped. The run ids are those of the whole spec."""
        listed = {m for g in self.all_grids() for m in g.methods}
        for m in methods:
            if m not in listed:
                raise InputError(f"--methods: {m!r} is not in sweep {self.name!r} (it runs {', '.join(sorted(listed))})")
        wanted = set(methods)
        grids = tuple(replace(g, methods=tuple(m for m in g.methods if m in wanted)) for g in self.all_grids())
        kept = tuple(g for g in grids if g.methods)
        return replace(self, methods=kept[0].methods, grids=kept)

    def all_grids(self) -> tuple[Grid, ...]:
        return self.grids or (Grid(self.tasks, self.methods, self.ratios, self.views, self.seeds),)

    def runs(self) -> list[RunKey]:
        """Every run once, in a fixed order: per grid, task, method, views, ratio, seed."""
        variant = self.variant
        keys: dict[str, RunKey] = {}
        for g in self.all_grids():
            for task in g.tasks:
                for method in g.methods:
                    for views in g.views:
                        for ratio in g.ratios:
                            for seed in g.seeds:
                                key = RunKey(task, self.preset, method, float(ratio), views, seed, variant)
                                keys.setdefault(key.run_id, key)
        return list(keys.values())


def ratio_range(start: float, stop: float, step: float, where: str = "ratio") -> tuple[float, ...]:
    """Inclusive range start..stop by step, rounded to 1e-6 (no float drift in run ids)."""
    if not step > 0:
        raise InputError(f"{where}.step: must be positive, got {step}")
    if start > stop:
        raise InputError(f"{where}: from ({start}) is above to ({stop})")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return tuple(round(start + i * step, 6) for i in range(n))


def validate(spec: SweepSpec, source: str) -> None:
    def bad(fieldname: str, message: str) -> InputError:
        return InputError(f"{source}: {fieldname}: {message}")

    if not spec.name or not isinstance(spec.name, str):
        raise bad("name", "must be a non-empty string")
    if spec.preset not in PRESETS:
        raise bad("preset", f"unknown preset {spec.preset!r} (choose from {', '.join(PRESETS)})")
    for i, g in enumerate(spec.all_grids()):
        _validate_grid(g, source if not spec.grids else f"{source}: grid[{i}]")
    _validate_rest(spec, source)


def _validate_grid(spec: Grid, source: str) -> None:
    def bad(fieldname: str, message: str) -> InputError:
        return InputError(f"{source}: {fieldname}: {message}")

    for name, values in (("tasks", spec.tasks), ("methods", spec.methods), ("ratios", spec.ratios),
                         ("views", spec.views), ("seeds", spec.seeds)):
        if not values:
            raise bad(name, "must not be empty")
        if len(set(values)) != len(values):
            raise bad(name, f"has duplicates: {list(values)}")
    for t in spec.tasks:
        if t not in TASKS:
            raise bad("tasks", f"unknown task {t!r} (choose from {', '.join(TASKS)})")
    methods = known_methods()
    for m in spec.methods:
        if m not in methods:
            raise bad("methods", f"unknown method {m!r} (choose from {', '.join(methods)})")
    for r in spec.ratios:
        if not isinstance(r, (int, float)) or isinstance(r, bool) or not 0.0 <= r < 1.0:
            raise bad("ratios", f"each ratio must be in [0, 1), got {r!r}")
    for v in spec.views:
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= len(PREDICTOR_VIEW_ORDER):
            raise bad("views", f"each view count must be an integer in 1..6, got {v!r}")
    for s in spec.seeds:
        if not isinstance(s, int) or isinstance(s, bool) or s < 0:
            raise bad("seeds", f"each seed must be a non-negative integer, got {s!r}")


def _validate_rest(spec: SweepSpec, source: str) -> None:
    def bad(fieldname: str, message: str) -> InputError:
        return InputError(f"{source}: {fieldname}: {message}")

    if spec.selection not in SELECTIONS:
        raise bad("selection", f"must be 'topk' or 'threshold', got {spec.selection!r}")
    b = spec.budget
    if b.iters is not None and (len(b.iters) != 4 or any(not isinstance(i, int) or i < 1 for i in b.iters)):
        raise bad("budget.iters", f"must be four positive integers (stages 1..4), got {list(b.iters)}")
    for name in ("train_samples", "val_samples"):
        v = getattr(b, name)
        if v is not None and (not isinstance(v, int) or v < 1):
            raise bad(f"budget.{name}", f"must be a positive integer, got {v!r}")
    scale = b.finetune_lr_scale
    if scale is not None and (isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < scale <= 10):
        raise bad("budget.finetune_lr_scale", f"must be a number in (0, 10], got {scale!r}")
    m = spec.measure
    if not isinstance(m.samples, int) or m.samples < 1:
        raise bad("measure.samples", f"must be a positive integer, got {m.samples!r}")
    if not isinstance(m.repeats, int) or m.repeats < 1:
        raise bad("measure.repeats", f"must be a positive integer, got {m.repeats!r}")


_TOP_KEYS = {"name", "preset", "tasks", "methods", "ratios", "ratio", "views", "seeds", "selection", "budget", "measure",
             "data", "description", "grid"}
_GRID_KEYS = {"tasks", "methods", "ratios", "ratio", "views", "seeds"}
_TABLE_KEYS = {"budget": {"iters", "train_samples", "val_samples", "finetune_lr_scale"}, "measure": {"samples", "repeats"},
               "ratio": {"from", "to", "step"}, "data": {"train", "val"}}


def _list(doc: dict[str, Any], key: str, default: tuple, source: str) -> tuple:
    if key not in doc:
        return default
    value = doc[key]
    if not isinstance(value, list):
        raise InputError(f"{source}: {key}: must be a list, got {type(value).__name__}")
    return tuple(value)


def parse_spec(doc: dict[str, Any], source: str) -> SweepSpec:
    """A `SweepSpec` from a parsed TOML document; errors name `source` and the field."""
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise InputError(f"{source}: {unknown[0]}: unknown field (known: {', '.join(sorted(_TOP_KEYS))})")
    for table, keys in _TABLE_KEYS.items():
        if table in doc and table != "ratio":
            if not isinstance(doc[table], dict):
                raise InputError(f"{source}: {table}: must be a table")
            extra = sorted(set(doc[table]) - keys)
            if extra:
                raise InputError(f"{source}: {table}.{extra[0]}: unknown field (known: {', '.join(sorted(keys))})")
    if "name" not in doc:
        raise InputError(f"{source}: name: missing")
    ratios = _ratios(doc, (0.5,), source)
    tasks = _list(doc, "tasks", ("det",), source)
    methods = _list(doc, "methods", ("mjp",), source)
    views = _list(doc, "views", (1,), source)
    seeds = _list(doc, "seeds", (0,), source)
    grids = []
    grid_docs = doc.get("grid", [])
    if not isinstance(grid_docs, list) or not all(isinstance(g, dict) for g in grid_docs):
        raise InputError(f"{source}: grid: must be an array of tables ([[grid]])")
    for i, g in enumerate(grid_docs):
        where = f"{source}: grid[{i}]"
        extra = sorted(set(g) - _GRID_KEYS)
        if extra:
            raise InputError(f"{where}.{extra[0]}: unknown field (known: {', '.join(sorted(_GRID_KEYS))})")
        grids.append(Grid(
            tasks=_list(g, "tasks", tasks, where), methods=_list(g, "methods", methods, where),
            ratios=_ratios(g, ratios, where), views=_list(g, "views", views, where), seeds=_list(g, "seeds", seeds, where),
        ))
    budget_doc = doc.get("budget", {})
    iters = budget_doc.get("iters")
    budget = Budget(
        iters=None if iters is None else tuple(iters),
        train_samples=budget_doc.get("train_samples"),
        val_samples=budget_doc.get("val_samples"),
        finetune_lr_scale=budget_doc.get("finetune_lr_scale"),
    )
    measure_doc = doc.get("measure", {})
    measure = MeasureOptions(samples=measure_doc.get("samples", 2), repeats=measure_doc.get("repeats", 10))
    data = doc.get("data", {})
    try:
        return SweepSpec(
            name=doc["name"],
            preset=doc.get("preset", "small"),
            tasks=tasks,
            methods=methods,
            ratios=ratios,
            views=views,
            seeds=seeds,
            grids=tuple(grids),
            selection=doc.get("selection", "topk"),
            budget=budget,
            measure=measure,
            train_data=data.get("train"),
            val_data=data.get("val"),
        )
    except InputError as err:
        # __post_init__ reports "sweep: field: ..."; name the file instead.
        raise InputError(str(err).replace("sweep:", f"{source}:", 1)) from None


def _ratios(doc: dict[str, Any], default: tuple, source: str) -> tuple:
    if "ratios" in doc and "ratio" in doc:
        raise InputError(f"{source}: ratio: give either 'ratios' or a [ratio] range, not both")
    if "ratio" not in doc:
        return _list(doc, "ratios", default, source)
    r = doc["ratio"]
    if not isinstance(r, dict):
        raise InputError(f"{source}: ratio: must be a table with from, to, step")
    extra = sorted(set(r) - _TABLE_KEYS["ratio"])
    if extra:
        raise InputError(f"{source}: ratio.{extra[0]}: unknown field (known: from, step, to)")
    for k in ("from", "to"):
        if k not in r:
            raise InputError(f"{source}: ratio.{k}: missing")
        if not isinstance(r[k], (int, float)) or isinstance(r[k], bool):
            raise InputError(f"{source}: ratio.{k}: must be a number, got {r[k]!r}")
    return ratio_range(float(r["from"]), float(r["to"]), float(r.get("step", 0.1)), where=f"{source}: ratio")


def load_spec(path: Path) -> SweepSpec:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: no such sweep spec") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: malformed TOML ({err})") from None
    return parse_spec(doc, str(path))
