"""The stage-1 anchors' learning curves: a table that says whether each anchor reached its
plateau (issue 13: its last quarter gains < 1 point of the task metric), and a figure.

Rows of runs that start from an anchor (every MJP design, r = 0 included) carry `anchor_curve`:
the held-out metric at evenly spaced points of stage 1 (four by default, so the last two points
bound the last quarter).
"""

from __future__ import annotations

from dataclasses import dataclass

from matplotlib.figure import Figure

from mjpbench.report.aggregate import MISSING, Selection, Stat, column
from mjpbench.report.table import Cell, Column, Table

PLATEAU_POINTS = 1.0  # percentage points the last quarter may still gain
HEADLINE = {"det": "mAP", "seg": "mIoU"}


@dataclass(frozen=True)
class Curve:
    task: str
    seed: int
    steps: tuple[int, ...]
    values: tuple[float, ...]  # the headline metric, in %

    @property
    def last_quarter_gain(self) -> float | None:
        """Metric gained from 3/4 of the stage to its end (points); None without such points."""
        if len(self.steps) < 2:
            return None
        end = self.steps[-1]
        marks = [i for i, s in enumerate(self.steps) if s <= 0.75 * end + 1e-9]
        return None if not marks else self.values[-1] - self.values[marks[-1]]


def anchor_curves(sel: Selection) -> list[Curve]:
    """One curve per (task, seed): every MJP run of a seed starts from the same anchor and carries
    its curve, so a store without the ratio sweep's r = 0 row (the anchor's own) still has it;
    that row is preferred where it exists, else the first run id."""
    rows = sel.ok
    if rows.empty or "anchor_curve" not in rows.columns:
        return []
    rows = rows[[isinstance(c, list) for c in rows["anchor_curve"]]]
    if rows.empty:
        return []
    own = [m == "mjp" and r == 0.0 and s != "threshold"
           for m, r, s in zip(column(rows, "method"), column(rows, "ratio"), column(rows, "selection"))]
    rows = rows.assign(_own=own).sort_values(["task", "seed", "_own", "run_id"], ascending=[True, True, False, True],
                                             kind="stable")
    curves = []
    for rec in rows.drop_duplicates(["task", "seed"]).to_dict("records"):
        metric = HEADLINE.get(str(rec.get("task")))
        if metric is None:
            continue
        points = [p for p in rec["anchor_curve"] if isinstance(p, dict) and metric in p]
        if points:
            curves.append(Curve(str(rec["task"]), int(rec["seed"]), tuple(int(p["step"]) for p in points),
                                tuple(100.0 * float(p[metric]) for p in points)))
    return curves


def curve_table(sel: Selection, options: object = None) -> Table | str:
    """One row per anchor with a curve (`options` unused: the paper has no such table)."""
    curves = anchor_curves(sel)
    if not curves:
        return "Anchor learning-curve table omitted: no anchor rows carry a stage-1 learning curve."
    width = max(len(c.steps) for c in curves)
    columns = [Column("task", "Task", "Task"), Column("seed", "Seed", "Seed"),
               *(Column(f"p{i}", f"Point {i + 1}", f"Point {i + 1}") for i in range(width)),
               Column("gain", "Last-quarter gain", "Last-quarter gain", "delta"),
               Column("plateau", "Plateau", "Plateau")]
    rows: list[tuple[Cell, ...]] = []
    for c in curves:
        points: list[Cell] = [f"{v:.1f} @ {s}" for s, v in zip(c.steps, c.values)]
        points += [""] * (width - len(points))
        gain = c.last_quarter_gain
        verdict = "–" if gain is None else ("yes" if gain < PLATEAU_POINTS else "no")
        rows.append((c.task, str(c.seed), *points, MISSING if gain is None else Stat(gain, None, 1), verdict))
    caption = (f"Stage-1 anchors (preset {sel.preset}): the held-out metric (det mAP, seg mIoU, %) at each "
               "evaluated iteration of stage 1, and what its last quarter gained. An anchor is on its plateau when "
               f"that gain is below {PLATEAU_POINTS:g} point.")
    return Table("anchor_curves", "Anchor learning curves", caption, tuple(columns), tuple(rows))


def curve_figure(sel: Selection) -> Figure | str:
    from mjpbench.report.figures import MARKERS, _new_figure

    curves = anchor_curves(sel)
    if not curves:
        return "Learning-curve figure omitted: no anchor rows carry a stage-1 learning curve."
    fig = _new_figure(6.0, 4.0)
    ax = fig.add_subplot()
    for i, c in enumerate(curves):
        ax.plot(c.steps, c.values, marker=MARKERS[i % len(MARKERS)], label=f"{c.task} seed {c.seed} ({HEADLINE[c.task]})")
    ax.set_xlabel("stage-1 iteration")
    ax.set_ylabel("held-out metric (%)")
    ax.set_title(f"Anchor learning curves (preset {sel.preset})")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig
