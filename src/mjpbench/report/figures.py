"""The paper's figures from the rows: accuracy vs ratio, the views ablation, and a Pareto plot.

Figures are built on matplotlib's object API (no pyplot global state) under matplotlib's default
style, so a user's matplotlibrc cannot change them, and `png_bytes` writes PNGs without the
"Software" metadata (which names the matplotlib version): the same rows give byte-identical files.
"""

from __future__ import annotations

import io

import matplotlib
import matplotlib.style
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import pandas as pd

from mjpbench.model.design import BEST_DESIGN
from mjpbench.report.aggregate import (
    Selection,
    Stat,
    column,
    compared,
    int_values,
    preferring,
    primary_views,
    sorted_ratios,
    stat,
    subset,
)
from mjpbench.report.learning_curves import curve_figure
from mjpbench.report.cells import MAIN_METHOD, METHOD_LABELS, method_order
from mjpbench.report.paper_tables import best_design_rows, ratio_blocks, views_rows

DPI = 100
# Eleven markers against matplotlib's ten colours: method i and i + 10 (Table III has a dozen) get
# the same colour, so they must differ in marker; every (colour, marker) pair is unique up to 110.
MARKERS: tuple[str, ...] = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h")
TASK_METRIC: dict[str, tuple[str, str]] = {"det": ("metric.mAP", "mAP (%)"), "seg": ("metric.mIoU", "mIoU (%)")}


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG bytes, reproducibly (fixed dpi, no Software metadata)."""
    buf = io.BytesIO()
    with matplotlib.style.context("default"):
        FigureCanvasAgg(fig)
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def _new_figure(width: float, height: float) -> Figure:
    with matplotlib.style.context("default"):
        fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
        FigureCanvasAgg(fig)
    return fig


def _series(frame: pd.DataFrame, x_col: str, y_col: str, scale: float = 1.0) -> tuple[list[float], list[Stat]]:
    """Mean (and 95 % interval) of `y_col` at each distinct `x_col` value, in x order."""
    if x_col == "ratio":
        xs = sorted_ratios(frame)
    else:
        xs = [float(v) for v in int_values(frame, x_col)]
    points = [(x, stat(column(subset(frame, **{x_col: x if x_col == "ratio" else int(x)}), y_col)).scaled(scale))
              for x in xs]
    points = [(x, s) for x, s in points if s.mean is not None]
    return [p[0] for p in points], [p[1] for p in points]


ERRORBAR_NOTE = "points: mean over seeds; bars: 95 % CI"


def _plot(ax: Axes, xs: list[float], ys: list[Stat], label: str, marker: str) -> bool:
    """One line of means; 95 % interval bars where a point has several runs. True if bars were drawn."""
    means = [s.mean for s in ys]
    below = [0.0 if s.spread is None else s.mean - s.spread.low for s in ys]
    above = [0.0 if s.spread is None else s.spread.high - s.mean for s in ys]
    (line,) = ax.plot(xs, means, marker=marker, label=label)
    drawn = any(below) or any(above)
    if drawn:
        ax.errorbar(xs, means, yerr=[below, above], fmt="none", ecolor=line.get_color(), capsize=3)
    return drawn


def _empty(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def ratio_figure(sel: Selection) -> Figure | str:
    """mAP (det) and mIoU (seg) of MJP against the pruning ratio, one line per task."""
    lines = []
    for task, (metric, name) in TASK_METRIC.items():
        # the paper's MJP, then every other MJP design with a ratio sweep of its own (Tables I-II's blocks)
        for method, frame in ratio_blocks(sel, task)[0]:
            xs, ys = _series(frame, "ratio", metric, 100.0)
            if len(xs) >= 2:
                label = f"{task}: {name.split(' ')[0]}" + ("" if method == MAIN_METHOD else f" ({method})")
                lines.append((method, label, [x * 100 for x in xs], ys))
    if not lines:
        return "Ratio figure omitted: no task has mjp rows at two or more ratios."
    fig = _new_figure(6.0, 4.0)
    ax = fig.add_subplot()
    bars = False
    for i, (_, label, xs, ys) in enumerate(lines):
        bars |= _plot(ax, xs, ys, label, MARKERS[i % len(MARKERS)])
    ax.set_xlabel("pruning ratio r (%)")
    ax.set_ylabel("accuracy (%)")
    who = "mjp" if {method for method, *_ in lines} == {MAIN_METHOD} else "MJP designs"
    ax.set_title(f"Accuracy vs pruning ratio ({who}, preset {sel.preset})" + (f"\n{ERRORBAR_NOTE}" if bars else ""))
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig


def views_figure(sel: Selection) -> Figure | str:
    """Four panels against the predictor's view count: mAP, mIoU, GFLOPs and latency; the best MJP
    design at the same ratio as a dashed level per task (the views table's reference row)."""
    rows, ratio = views_rows(sel)
    if rows.empty:
        return "Views figure omitted: no mjp rows with two or more predictor view counts at one ratio."
    best = best_design_rows(sel, ratio)
    fig = _new_figure(9.0, 6.5)
    axes = fig.subplots(2, 2)
    panels = [
        (axes[0][0], "metric.mAP", "mAP (%)", 100.0, ("det",)),
        (axes[0][1], "metric.mIoU", "mIoU (%)", 100.0, ("seg",)),
        (axes[1][0], "gflops", "GFLOPs (MACs)", 1.0, ("det", "seg")),
        (axes[1][1], "latency_ms_median", "latency (ms, median)", 1.0, ("det", "seg")),
    ]
    bars = False
    for ax, metric, name, scale, tasks in panels:
        drawn = 0
        for i, task in enumerate(tasks):
            xs, ys = _series(subset(rows, task=task), "views", metric, scale)
            if xs:
                bars |= _plot(ax, xs, ys, task, MARKERS[i])
                drawn += 1
        levels = 0
        for i, task in enumerate(tasks):
            level = stat(column(subset(best, task=task), metric)).scaled(scale)
            if drawn and level.mean is not None:
                ax.axhline(level.mean, linestyle="--", color=f"C{i}", label=f"{task}: {BEST_DESIGN}")
                levels += 1
        if not drawn:
            _empty(ax, f"no {'/'.join(tasks)} rows")
        elif len(tasks) > 1 or levels:
            ax.legend()
        ax.set_xlabel("predictor views")
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Predictor views (mjp, r = {ratio:.2f}, preset {sel.preset})" + (f"; {ERRORBAR_NOTE}" if bars else ""))
    return fig


def _mean_points(group: pd.DataFrame, by: str, metric: str) -> list[tuple[float, float, float]]:
    """(mean GFLOPs, mean accuracy in %, value) for each distinct value of `by` ("ratio" or "knob"),
    by GFLOPs."""
    values = sorted_ratios(group) if by == "ratio" else sorted({float(k) for k in column(group, by) if k == k})
    points = []
    for value in values:
        at = subset(group, ratio=value) if by == "ratio" else group[[k == value for k in column(group, by)]]
        g, acc = stat(column(at, "gflops")), stat(column(at, metric)).scaled(100.0)
        if g.mean is not None and acc.mean is not None:
            points.append((g.mean, acc.mean, value))
    return sorted(points)


def pareto_figure(sel: Selection) -> Figure | str:
    """Accuracy against GFLOPs, one marker and line per method over its ratios, and a dashed line
    over its knobs where `compare-methods --knobs` ran it at several; det and seg panels."""
    # A method run both at a ratio and at MJP's GFLOPs: its plain rows (one point per ratio).
    pool = preferring(sel.ok, ("plain", "matched"))
    views = primary_views(pool)
    rows = subset(pool, views=views) if views is not None else pool
    knob_rows = compared(sel.ok, "knob")
    knob_rows = subset(knob_rows, views=views) if views is not None else knob_rows
    if rows.empty:
        return "Pareto figure omitted: no successful rows."
    methods = method_order({str(m) for m in column(rows, "method")} | {str(m) for m in column(knob_rows, "method")})
    # One legend for both panels, below them and as wide as the figure: the design labels are long,
    # and a legend under each panel squeezed the axes to nothing (the figure grows with the legend).
    fig = _new_figure(10.0, 5.0 + 0.2 * len(methods))
    axes = fig.subplots(1, 2)
    entries: dict[str, object] = {}
    for ax, (task, (metric, name)) in zip(axes, TASK_METRIC.items()):
        drawn = 0
        for i, method in enumerate(methods):
            # Colour and marker follow the method, so it looks the same in both panels.
            style = dict(marker=MARKERS[i % len(MARKERS)], color=f"C{i % 10}")
            points = _mean_points(subset(rows, task=task, method=method), "ratio", metric)
            if points:
                label = METHOD_LABELS.get(method, method)
                (line,) = ax.plot([p[0] for p in points], [p[1] for p in points], label=label, **style)
                entries.setdefault(label, line)
                for gx, ay, ratio in points:
                    ax.annotate(f"{ratio:g}", (gx, ay), textcoords="offset points", xytext=(4, 4), fontsize=7)
                drawn += 1
            knobs = _mean_points(subset(knob_rows, task=task, method=method), "knob", metric)
            if len(knobs) >= 2:
                label = f"{METHOD_LABELS.get(method, method)} (knobs)"
                (line,) = ax.plot([p[0] for p in knobs], [p[1] for p in knobs], linestyle="--", fillstyle="none",
                                  label=label, **style)
                entries.setdefault(label, line)
                for gx, ay, knob in knobs:
                    ax.annotate(f"k{knob:g}", (gx, ay), textcoords="offset points", xytext=(4, -9), fontsize=7)
                drawn += 1
        if not drawn:
            _empty(ax, f"no {task} rows")
        ax.set_xlabel("GFLOPs (MACs)")
        ax.set_ylabel(name)
        ax.set_title(f"{task}: {name.split(' ')[0]} vs GFLOPs")
        ax.grid(True, alpha=0.3)
    if entries:
        fig.legend(list(entries.values()), list(entries), loc="outside lower center", ncol=1, fontsize=7,
                   frameon=False)
    fig.suptitle(f"Accuracy vs compute (preset {sel.preset}, views {views}; means over seeds; labels: ratio r, "
                 "or knob k on dashed knob curves)")
    return fig


FIGURES = {"ratio.png": ratio_figure, "views.png": views_figure, "pareto.png": pareto_figure,
           "learning_curves.png": curve_figure}
