"""`mjpbench sweep ratio|views`, `mjpbench compare-methods`, `mjpbench run SPEC.toml` and
`mjpbench results merge|list`: grids of runs into a results store (see `mjpbench.sweep`)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from mjpbench.cli import app
from mjpbench.cli.progress import Reporter, output_console, print_table
from mjpbench.errors import InputError

sweep_app = typer.Typer(help="Ablation sweeps over the pruning ratio or the predictor's views.", no_args_is_help=True)
app.add_typer(sweep_app, name="sweep")
results_app = typer.Typer(help="Inspect and merge results stores.", no_args_is_help=True)

DEFAULT_STORE = Path("results/store")
QUICK_STORE = Path("runs/quick/store")
DEFAULT_WORK = Path("runs")
# --quick: the same grid shape at a budget of a few minutes (not results to quote).
QUICK_BUDGET = dict(iters=(40, 10, 10, 10), train_samples=24, val_samples=8)

StoreOpt = typer.Option(None, "--store", help="Results store folder (default results/store; runs/quick/store with --quick).")
WorkOpt = typer.Option(DEFAULT_WORK, "--work", help="Folder for checkpoints, anchors and the scene cache.")
JobsOpt = typer.Option(1, "--jobs", "-j", help="Runs in parallel processes on this machine.")
ShardOpt = typer.Option(None, "--shard", help="i/n: run every n-th point starting at i (one machine's share).")
QuickOpt = typer.Option(False, "--quick", help="A few-minute version: tiny budgets, coarse grid.")
PresetOpt = typer.Option("small", "--preset", "-p", help="Preset name (small, small-v1, paper, tiny).")
SeedOpt = typer.Option("0", "--seeds", help="Comma-separated seeds (0, 1, 2 are the project's benchmark seeds).")
LeftOpt = typer.Option(False, "--left", help="Train nothing: list the runs with no finished row yet and what each "
                       "holds to resume from (saved stages, a stage's step, a knob search).")


def _ints(text: str, option: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(f"{option}: expected comma-separated integers, got {text!r}") from None


def _seeds(text: str) -> tuple[int, ...]:
    """Distinct non-negative integer seeds; anything else is an error naming --seeds."""
    parts = [v.strip() for v in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise InputError(f"--seeds: expected comma-separated non-negative integers, got {text!r}")
    for p in parts:
        if not p.isdigit():
            raise InputError(f"--seeds: {p!r} is not a non-negative integer")
    seeds = tuple(int(p) for p in parts)
    if len(set(seeds)) != len(seeds):
        raise InputError(f"--seeds: has duplicates: {text!r}")
    return seeds


def _names(text: str, option: str) -> tuple[str, ...]:
    """Distinct non-empty comma-separated names; anything else is an error naming the option."""
    names = tuple(p.strip() for p in text.split(","))
    if not all(names):
        raise InputError(f"{option}: expected comma-separated names, got {text!r}")
    if len(set(names)) != len(names):
        raise InputError(f"{option}: has duplicates: {text!r}")
    return names


def _floats(text: str, option: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(f"{option}: expected comma-separated numbers, got {text!r}") from None


def _tasks(task: str) -> tuple[str, ...]:
    if task == "both":
        return ("det", "seg")
    if task not in ("det", "seg"):
        raise InputError(f"--task: must be det, seg or both, got {task!r}")
    return (task,)


def _spec(name: str, quick: bool, **fields):
    from mjpbench.sweep.spec import Budget, MeasureOptions, SweepSpec

    budget = Budget(**QUICK_BUDGET) if quick else Budget()
    measure = MeasureOptions(samples=1, repeats=3) if quick else MeasureOptions()
    return SweepSpec(name=f"{name}-quick" if quick else name, budget=budget, measure=measure, **fields)


def execute(spec, store: Path | None, work: Path, jobs: int, shard: str | None, quick: bool = False,
            match_to: str | None = None, knobs: tuple[float, ...] = (), left: bool = False) -> None:
    """Run a sweep with progress on stderr (bars on a terminal, plain lines otherwise; see
    `mjpbench.cli.progress`) and a summary table on stdout.

    `match_to`: that method (MJP for Table III) first, then the other methods at its GFLOPs; `knobs`:
    the other methods at each of these settings instead (accuracy-vs-GFLOPs curves); see
    `mjpbench.sweep.matched`."""
    from mjpbench.sweep.runner import parse_shard, run_sweep

    store = store or (QUICK_STORE if quick else DEFAULT_STORE)
    shard_t = parse_shard(shard)
    if left:
        _print_left(spec, store, work, match_to, knobs, shard_t)
        return
    keys = spec.runs()[shard_t[0]:: shard_t[1]]
    points = sum(len(knobs) if knobs and k.method != "mjp" else 1 for k in keys)
    if match_to is not None:  # a design other than the target: its run at r, then at the target's GFLOPs
        from mjpbench.sweep.matched import is_design

        points += sum(1 for k in keys if k.method != match_to and is_design(k.method))
    reporter = Reporter(Console(stderr=True), TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TextColumn("{task.fields[info]}"), stage_bars="current")
    with reporter:
        reporter.sweep_begin(spec.name, points, jobs)
        on_event, on_train = reporter.sweep_event, reporter.stage_event
        if knobs:
            from mjpbench.sweep.matched import run_knob_curves

            summary = run_knob_curves(spec, store, work, knobs, on_event=on_event, on_train_event=on_train)
        elif match_to is not None:
            from mjpbench.sweep.matched import run_matched

            summary = run_matched(spec, store, work, on_event=on_event, on_train_event=on_train,
                                  target_method=match_to)
        else:
            summary = run_sweep(spec, store, work, jobs=jobs, shard=shard_t, on_event=on_event, on_train_event=on_train)
        reporter.sweep_end(spec.name, summary)
    _print_summary(spec, store, summary, match_to, knobs)
    if summary.failed:
        raise typer.Exit(1)


def _print_left(spec, store: Path, work: Path, match_to: str | None, knobs: tuple[float, ...],
                shard: tuple[int, int]) -> None:
    from mjpbench.sweep.left import grid_left

    found = grid_left(spec, store, work, match_to, knobs, shard)
    console = output_console()
    if found.left:
        table = Table()
        for col in ("run", "holds", "note"):
            table.add_column(col)
        for run in found.left:
            table.add_row(run.run_id, run.progress, run.note)
        print_table(console, table)
    console.print(f"sweep {spec.name}: {len(found.left)} of {found.total} runs left (rows in {store})", soft_wrap=True)


def _print_summary(spec, store: Path, summary, match_to: str | None = None, knobs: tuple[float, ...] = ()) -> None:
    from mjpbench.store import load_rows

    console = output_console()
    frame = load_rows(store)
    from mjpbench.sweep.left import grid_points

    ids = {k.run_id for k, _ in grid_points(spec, match_to, knobs)}
    frame = frame[frame["run_id"].isin(ids)] if not frame.empty else frame
    held = f", {summary.held} held by another process (its rows come from there)" if summary.held else ""
    table = Table(title=f"sweep {spec.name}: {summary.done} run, {summary.skipped} already done, {summary.failed} failed{held}",
                  title_justify="left")
    for col in ("task", "method", "ratio", "views", "knob", "status", "GFLOPs (MACs)", "latency ms", "mAP / mIoU", "drop vox/tok"):
        table.add_column(col)
    for _, r in frame.iterrows():
        metric = r.get("metric.mAP") if r["task"] == "det" else r.get("metric.mIoU")
        table.add_row(
            r["task"], r["method"], f"{r['ratio']:.2f}", str(r["views"]), _fmt(r.get("knob"), ".3f"), r["status"],
            _fmt(r.get("gflops"), ".2f"), _fmt(r.get("latency_ms_median"), ".1f"), _fmt(metric, ".4f"),
            f"{_fmt(r.get('ratio_realized_voxels'), '.2f')}/{_fmt(r.get('ratio_realized_tokens'), '.2f')}",
        )
    print_table(console, table)
    console.print(f"rows in {store}")


def _fmt(value, spec: str) -> str:
    try:
        if value is None or value != value:  # NaN
            return "-"
        return format(float(value), spec)
    except (TypeError, ValueError):
        return "-"


@sweep_app.command("ratio")
def sweep_ratio(
    start: float = typer.Option(0.0, "--from", help="First ratio."),
    stop: float = typer.Option(0.6, "--to", help="Last ratio (inclusive)."),
    step: float = typer.Option(0.1, "--step", help="Ratio step."),
    task: str = typer.Option("det", "--task", help="det, seg or both."),
    preset: str = PresetOpt,
    method: str = typer.Option("mjp", "--method", help="Pruning method (see `mjpbench methods`)."),
    views: int = typer.Option(1, "--views", help="Predictor views."),
    seeds: str = SeedOpt,
    store: Path = StoreOpt,
    work: Path = WorkOpt,
    jobs: int = JobsOpt,
    shard: str = ShardOpt,
    quick: bool = QuickOpt,
    left: bool = LeftOpt,
) -> None:
    """The cropping-ratio ablation (the paper's ratio figure): one run per ratio."""
    from mjpbench.sweep.spec import ratio_range

    if not 0.0 <= start < 1.0:
        raise InputError(f"--from: must be in [0, 1), got {start}")
    if not 0.0 <= stop < 1.0:
        raise InputError(f"--to: must be in [0, 1), got {stop}")
    if start > stop:
        raise InputError(f"--from ({start}) is above --to ({stop})")
    ratios = ratio_range(start, stop, 0.3 if quick and step < 0.3 else step, where="--step")
    spec = _spec("ratio", quick, preset=preset, tasks=_tasks(task), methods=(method,), ratios=ratios,
                 views=(views,), seeds=_seeds(seeds))
    execute(spec, store, work, jobs, shard, quick, left=left)


@sweep_app.command("views")
def sweep_views(
    views: str = typer.Option("1,2,4,6", "--views", help="Comma-separated view counts (1..6)."),
    ratio: float = typer.Option(0.5, "--ratio", help="Drop ratio for every run (the paper: 0.5)."),
    task: str = typer.Option("det", "--task", help="det, seg or both."),
    preset: str = PresetOpt,
    seeds: str = SeedOpt,
    store: Path = StoreOpt,
    work: Path = WorkOpt,
    jobs: int = JobsOpt,
    shard: str = ShardOpt,
    quick: bool = QuickOpt,
    left: bool = LeftOpt,
) -> None:
    """The number-of-views ablation (the paper's views figure)."""
    spec = _spec("views", quick, preset=preset, tasks=_tasks(task), methods=("mjp",), ratios=(ratio,),
                 views=_ints(views, "--views"), seeds=_seeds(seeds))
    execute(spec, store, work, jobs, shard, quick, left=left)


@app.command("compare-methods")
def compare_methods(
    methods: str = typer.Option(None, "--methods", help="Comma-separated methods (default: every registered one "
                                "but the MJP design ablations, which sweeps/mjp_design.toml runs)."),
    ratio: float = typer.Option(0.5, "--ratio", help="The comparison ratio."),
    task: str = typer.Option("both", "--task", help="det, seg or both."),
    preset: str = PresetOpt,
    seeds: str = SeedOpt,
    store: Path = StoreOpt,
    work: Path = WorkOpt,
    jobs: int = JobsOpt,
    shard: str = ShardOpt,
    quick: bool = QuickOpt,
    match_gflops: bool = typer.Option(True, "--match-gflops/--no-match-gflops",
                                      help="Search each method's knob so its GFLOPs are within 5 % of MJP's (default)."),
    knobs: str = typer.Option(None, "--knobs", help="Comma-separated knob values: each other method at each of them "
                                                   "(accuracy-vs-GFLOPs curves; replaces the matching)."),
    plan: bool = typer.Option(False, "--plan", help="Run and record every knob search, train nothing, and list "
                              "the matched runs left with their knobs (the runs that follow train at them)."),
    match_to: str = typer.Option("mjp", "--match-to",  # store.DEFAULT_MATCH_TARGET, without importing pandas
                                 help="The method whose GFLOPs the others are matched to (default: the paper's MJP, "
                                      "Table III's; e.g. the best MJP design, which spends more at the same r)."),
    left: bool = LeftOpt,
) -> None:
    """Table III: every method at the comparison ratio, at MJP's compute unless --no-match-gflops."""
    from mjpbench.methods import METHODS

    names = (_names(methods, "--methods") if methods
             else tuple(n for n, m in METHODS.items() if not getattr(m, "ablation", False)))
    targets = tuple(n for n, m in METHODS.items() if not hasattr(m, "apply_knob"))
    if match_to not in targets:
        raise InputError(f"--match-to: must be a method whose compute its ratio sets (one without a knob to "
                         f"search): one of {', '.join(targets)}; got {match_to!r}")
    knob_values = _floats(knobs, "--knobs") if knobs else ()
    for value in knob_values:
        if not 0.0 <= value < 1.0:
            raise InputError(f"--knobs: each knob must be in [0, 1), got {value}")
    match_gflops = match_gflops and not knob_values
    if match_gflops or knob_values:
        if jobs != 1 or shard is not None:
            raise InputError("--jobs/--shard: a matched comparison runs in one process (use --no-match-gflops to split it)")
        names = (match_to,) + tuple(n for n in names if n != match_to)  # its GFLOPs are the target
    spec = _spec("methods", quick, preset=preset, tasks=_tasks(task), methods=names, ratios=(ratio,),
                 views=(1,), seeds=_seeds(seeds))
    if plan:
        if left:
            raise InputError("--plan/--left: choose one (--plan runs the knob searches, --left only reads)")
        if not match_gflops:
            raise InputError("--plan: lists the searches of a matched comparison (not with --no-match-gflops or --knobs)")
        _print_plan(spec, store or (QUICK_STORE if quick else DEFAULT_STORE), work, match_to)
        return
    execute(spec, store, work, jobs, shard, quick, match_to=match_to if match_gflops else None, knobs=knob_values,
            left=left)


def _print_plan(spec, store: Path, work: Path, match_to: str) -> None:
    from mjpbench.sweep.matched import plan_matched

    planned = plan_matched(spec, store, work, target_method=match_to)
    table = Table(title=f"matched runs left ({len(planned)}), at {match_to}'s GFLOPs", title_justify="left")
    for col in ("run", "knob", "GFLOPs (search)", "target", "matched", "note"):
        table.add_column(col)
    for p in planned:
        table.add_row(p.run_id, _fmt(p.knob, ".4f"), _fmt(p.search_gflops, ".3f"), _fmt(p.target_gflops, ".3f"),
                      "yes" if p.matched else "no", p.note)
    print_table(output_console(), table)


@app.command("run")
def run_spec(
    spec_path: Path = typer.Argument(..., help="A sweep spec, e.g. sweeps/ratio.toml."),
    store: Path = StoreOpt,
    work: Path = WorkOpt,
    jobs: int = JobsOpt,
    shard: str = ShardOpt,
    seeds: str = typer.Option(None, "--seeds", help="Comma-separated seeds replacing the spec's, in every grid."),
    methods: str = typer.Option(None, "--methods", help="Comma-separated methods of the spec: run only theirs "
                                "(the same run ids as the whole spec)."),
    left: bool = LeftOpt,
) -> None:
    """Run any grid from a TOML spec (see `mjpbench.sweep.spec` for the format)."""
    from mjpbench.sweep.spec import load_spec

    spec = load_spec(spec_path)
    if seeds is not None:
        spec = spec.with_seeds(_seeds(seeds))
    if methods is not None:
        spec = spec.with_methods(_names(methods, "--methods"))
    execute(spec, store, work, jobs, shard, left=left)


@app.command("methods")
def list_methods() -> None:
    """List the registered pruning methods."""
    from mjpbench.methods import METHODS

    table = Table(title="pruning methods", title_justify="left")
    table.add_column("name")
    table.add_column("kind")
    table.add_column("what it does")
    for m in METHODS.values():
        table.add_row(m.name, m.kind, m.summary)
    print_table(output_console(), table)


app.add_typer(results_app, name="results")


@results_app.command("merge")
def results_merge(
    sources: list[Path] = typer.Argument(..., help="Stores to merge (e.g. one per shard)."),
    into: Path = typer.Option(DEFAULT_STORE, "--into", help="Target store."),
) -> None:
    """Join stores written by shards on several machines into one."""
    from mjpbench.store import merge_stores

    counts = merge_stores(sources, into)
    typer.echo(f"{counts['copied']} rows copied; {into} holds {counts['rows']} rows")


@results_app.command("list")
def results_list(store: Path = typer.Option(DEFAULT_STORE, "--store", help="Results store.")) -> None:
    """One line per stored run."""
    from mjpbench.store import load_rows

    frame = load_rows(store)
    cols = [c for c in ("run_id", "status", "gflops", "metric.mAP", "metric.mIoU", "error") if c in frame.columns]
    output_console().print(frame[cols].to_string(index=False) if not frame.empty else f"{store}: no rows")
