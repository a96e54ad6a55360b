"""Issue 14's detection targets, design by design, and the best-design rule fixed before the rows
that decide it (results/lanes/README.md, "Which design is the best").

Every MJP design of the design ablation is checked against each target with the same paired
differences the contrasts table prints; the rule then says whether its challenger replaces its
incumbent, so the choice of `BEST_DESIGN` is read off the store by a command rather than by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd

from mjpbench.model.design import BEST_DESIGN, NAMED_DESIGNS
from mjpbench.report.aggregate import (
    MISSING,
    Selection,
    Stat,
    column,
    compared,
    int_values,
    primary_views,
    ratio_key,
    subset,
)
from mjpbench.report.cells import (
    CONTROL_METHOD,
    METHOD_LABELS,
    control_at,
    delta_cell,
    mean_cell,
    method_order,
    seed_means,
    seeds_text,
)
from mjpbench.report.design_tables import design_rows, matched_reference_rows
from mjpbench.report.table import Cell, Column, Table
from mjpbench.store import DEFAULT_MATCH_TARGET, MATCH_TOLERANCE

# Issue 14 states its targets over seeds 0-2.
TARGET_SEEDS: tuple[int, ...] = (0, 1, 2)

# The rule, as written down before the challenger's first row (2026-12-22): the challenger replaces
# the incumbent when, over the target seeds, its mean mAP is at least the incumbent's minus
# `RULE_MARGIN` points with the seed-paired interval of the difference reaching 0 or above, and it
# meets the targets in `RULE_TARGETS`.
RULE_INCUMBENT = "mjp_ada3d_long"
RULE_CHALLENGER = "mjp_ada3d_sample"
RULE_MARGIN = 1.0


@dataclass(frozen=True)
class Target:
    """One of issue 14's targets: a measure of a design, its bound, and whether the difference it
    bounds must also be significant (interval above 0). The measure is either the design's own row
    field `own` (in %) or its mAP minus that of the method `reference`."""

    key: str
    header: str
    latex: str  # the header in LaTeX
    kind: str  # the column kind of its value
    reference: str | None  # the method a difference is taken against; None for a design's own measure
    own: str | None = None  # the row field of a design's own measure (a fraction)
    at_least: float | None = None
    at_most: float | None = None
    significant: bool = False

    def met(self, value: Stat) -> bool | None:
        """Whether `value` meets the target; None where there is no value."""
        if value.mean is None:
            return None
        if self.at_least is not None and value.mean < self.at_least:
            return False
        if self.at_most is not None and value.mean > self.at_most:
            return False
        if self.significant:
            return value.spread is not None and value.spread.low > 0
        return True


TARGETS: tuple[Target, ...] = (
    Target("voxels", "Obj. vox. kept (%) ≥ 85", r"Obj.\ vox.\ kept (\%) $\geq$ 85", "pct", None,
           own="object_voxels_kept", at_least=85.0),
    Target("predictor", "Pred. MACs (%) ≤ 5", r"Pred.\ MACs (\%) $\leq$ 5", "pct", None, own="predictor_macs",
           at_most=5.0),
    Target("control", "Δ vs control ≥ -2", r"$\Delta$ vs control $\geq -2$", "delta", CONTROL_METHOD, at_least=-2.0),
    Target("random", "Δ vs random ≥ +5, > 0", r"$\Delta$ vs random $\geq +5$, $> 0$", "delta", "random",
           at_least=5.0, significant=True),
    Target("random_cells", "Δ vs random cells ≥ +5, > 0", r"$\Delta$ vs random cells $\geq +5$, $> 0$", "delta",
           "random_cells", at_least=5.0, significant=True),
    Target("geometric", "Δ vs geometric > 0", r"$\Delta$ vs geometric $> 0$", "delta", "geometric", significant=True),
)
RULE_TARGETS: tuple[Target, ...] = tuple(t for t in TARGETS
                                         if t.key in ("voxels", "predictor", "random", "random_cells"))

# Issue 14's segmentation targets: mIoU within 1 point of the control at r = 0.3, within 3 at 0.5.
SEG_TARGETS: tuple[tuple[float, Target], ...] = tuple(
    (ratio, Target(f"r{ratio:.2f}", f"Δ mIoU at r = {ratio:.1f} ≥ {bound:g}",
                   rf"$\Delta$ mIoU at r = {ratio:.1f} $\geq {bound:g}$", "delta", CONTROL_METHOD, at_least=bound))
    for ratio, bound in ((0.3, -1.0), (0.5, -3.0)))


@dataclass(frozen=True)
class RuleOutcome:
    """What the rule says: the design it picks, whether the rows decide it yet, and why."""

    design: str
    decided: bool
    reason: str


@dataclass(frozen=True)
class Reference:
    """The rows a design is compared with for one reference method: which of that method's runs
    (`source`), and their mean GFLOPs as a multiple of the design's over the seeds both have
    (`compute`; None where they share none)."""

    rows: pd.DataFrame
    source: str
    compute: float | None

    @property
    def at_matched_compute(self) -> bool:
        return self.compute is not None and abs(self.compute - 1.0) <= MATCH_TOLERANCE


def _reference(rows: pd.DataFrame, matched: dict[str, pd.DataFrame], design: str, method: str) -> Reference:
    """The runs of reference `method` that spend the design's compute, as issue 14 states its
    targets at matched GFLOPs: those matched to the design itself (compare-methods --match-to) where
    they exist, else whichever of its runs at MJP's GFLOPs and at the same r comes closest to the
    design's GFLOPs. The same-budget control is always its run at r (it prunes nothing)."""
    if method == CONTROL_METHOD:
        return Reference(subset(rows, method=method), "same r", None)
    ours = seed_means(subset(rows, method=design), "gflops")
    none = rows.iloc[0:0]
    to_design = subset(matched.get(design, none), method=method) if design != DEFAULT_MATCH_TARGET else none
    candidates = [(source, theirs) for source, theirs in
                  ((f"{design}'s GFLOPs", to_design),
                   ("MJP's GFLOPs", subset(matched.get(DEFAULT_MATCH_TARGET, none), method=method)),
                   ("same r", subset(rows, method=method)))
                  if not theirs.empty]
    if not candidates:
        return Reference(none, "none", None)

    def compute(frame: pd.DataFrame) -> float | None:
        # over the seeds both have: each seed is its own world with its own compute, so a reference
        # with one seed so far is set against the design's run of that seed, not its mean
        theirs = seed_means(frame, "gflops")
        shared = set(theirs) & set(ours)
        mine = sum(ours[s] for s in shared)
        return sum(theirs[s] for s in shared) / mine if shared and mine > 0 else None

    if to_design.empty and ours:
        # closest in compute, as a ratio either way (1.1x and 1/1.1x are as far)
        candidates.sort(key=lambda c: abs(math.log(compute(c[1]) or 1e-9)))
    source, theirs = candidates[0]
    return Reference(theirs, source, compute(theirs))


def _met_text(targets: tuple[Target, ...], values: list[Stat]) -> str:
    """"k of n" targets met (n: those with a value), and the missed ones by name."""
    verdicts = [t.met(v) for t, v in zip(targets, values)]
    missed = [t.header for t, ok in zip(targets, verdicts) if ok is False]
    known = sum(ok is not None for ok in verdicts)
    return f"{sum(ok is True for ok in verdicts)} of {known}" + (f"; missed: {', '.join(missed)}" if missed else "")


def _measure(sel: Selection, rows: pd.DataFrame, matched: dict[str, pd.DataFrame], design: str,
             target: Target) -> Stat:
    group = subset(rows, method=design)
    if target.own is not None:
        return mean_cell(group, target.own, 100.0)
    theirs = _reference(rows, matched, design, str(target.reference)).rows
    if theirs.empty:
        return MISSING
    return delta_cell(sel, group, theirs, "metric.mAP")


def _matched_by_target(sel: Selection, ratio: float, views: int | None, designs: list[str]) -> dict[str, pd.DataFrame]:
    """The references matched to MJP's GFLOPs and to each design's (compare-methods --match-to), by target."""
    targets = [DEFAULT_MATCH_TARGET, *(d for d in designs if d != DEFAULT_MATCH_TARGET)]
    return {t: matched_reference_rows(sel, ratio, views, target=t) for t in targets}


def _references(rows: pd.DataFrame, matched: dict[str, pd.DataFrame], design: str) -> dict[str, Reference]:
    """The run chosen for each pruning reference of the targets (the control aside), by method."""
    return {str(t.reference): _reference(rows, matched, design, str(t.reference)) for t in TARGETS
            if t.reference not in (None, CONTROL_METHOD)}


def _compute_text(refs: dict[str, Reference]) -> str:
    """Each reference's compute beside the design's: "random 0.99× (same r); …", the runs its Δ uses."""
    return "; ".join(f"{m} {r.compute:.2f}× ({r.source})" for m, r in refs.items() if r.compute is not None) or "–"


def _unmatched(refs: dict[str, Reference]) -> list[str]:
    """The references whose chosen runs spend more than the tolerance away from the design's GFLOPs."""
    return [m for m, r in refs.items() if r.compute is not None and not r.at_matched_compute]


def _on_target_seeds(frame: pd.DataFrame) -> bool:
    return set(TARGET_SEEDS) <= set(int_values(frame, "seed"))


def rule_outcome(sel: Selection) -> RuleOutcome:
    """The best-design rule applied to the selected rows: the challenger where it qualifies over
    every target seed, the incumbent otherwise (undecided while either lacks a target seed)."""
    chosen = design_rows(sel)
    if chosen is None:
        return RuleOutcome(RULE_INCUMBENT, False, "no det rows of the design ablation")
    rows, ratio, views = chosen
    return _rule_outcome(sel, rows, _matched_by_target(sel, ratio, views, [RULE_CHALLENGER]))


def _rule_outcome(sel: Selection, rows: pd.DataFrame, matched: dict[str, pd.DataFrame]) -> RuleOutcome:
    """`rule_outcome` on the design ablation's rows and its references at MJP's GFLOPs."""
    rows = rows[[int(s) in TARGET_SEEDS for s in column(rows, "seed")]].reset_index(drop=True)
    challenger, incumbent = subset(rows, method=RULE_CHALLENGER), subset(rows, method=RULE_INCUMBENT)
    missing = [f"{name} has seed{'s' if len(have) != 1 else ''} {', '.join(map(str, have)) or 'none'}"
               for name, frame in ((RULE_CHALLENGER, challenger), (RULE_INCUMBENT, incumbent))
               if not _on_target_seeds(frame) for have in [int_values(frame, "seed")]]
    if missing:
        seeds = ", ".join(map(str, TARGET_SEEDS))
        return RuleOutcome(RULE_INCUMBENT, False, f"undecided: {'; '.join(missing)} of {seeds}")
    gap = delta_cell(sel, challenger, incumbent, "metric.mAP")
    failed = []
    if gap.mean is None or gap.spread is None:
        failed.append(f"no seed-paired difference from {RULE_INCUMBENT}")
    else:
        if gap.mean < -RULE_MARGIN:
            failed.append(f"its mAP is {gap.mean:+.1f} from {RULE_INCUMBENT}'s, below -{RULE_MARGIN:g}")
        if gap.spread.high < 0:
            failed.append(f"the interval of its difference from {RULE_INCUMBENT} lies below 0 "
                          f"([{gap.spread.low:+.1f}, {gap.spread.high:+.1f}])")
    for target in RULE_TARGETS:
        if target.met(_measure(sel, rows, matched, RULE_CHALLENGER, target)) is not True:
            failed.append(f"it misses {target.header}")
    if failed:
        return RuleOutcome(RULE_INCUMBENT, True, f"{RULE_CHALLENGER} does not replace it: {'; '.join(failed)}")
    spread = gap.spread
    return RuleOutcome(RULE_CHALLENGER, True,
                       f"{RULE_CHALLENGER} replaces {RULE_INCUMBENT}: {gap.mean:+.1f} [{spread.low:+.1f}, "
                       f"{spread.high:+.1f}] mAP from it and every rule target met")


def design_targets_table(sel: Selection, options: object = None) -> Table | str:
    """Each MJP design of the ablation against issue 14's det targets (values with their intervals,
    and which it meets), with the best-design rule's outcome beside `BEST_DESIGN`. An empty string
    where the design table is omitted (its reason is reported once)."""
    del options  # the paper has no such table
    chosen = design_rows(sel)
    if chosen is None:
        return ""
    rows, ratio, views = chosen
    designs = method_order({str(m) for m in column(rows, "method")} & set(NAMED_DESIGNS))
    matched = _matched_by_target(sel, ratio, views, designs)
    columns = [Column("method", "Method", "Method"), Column("seeds", "Seeds", "Seeds"),
               *(Column(t.key, t.header, t.latex, t.kind) for t in TARGETS),
               Column("met", "Targets met", "Targets met"),
               Column("compute", "References' GFLOPs (× the design's)", "References' GFLOPs ($\\times$ the design's)")]
    body: list[tuple[Cell, ...]] = []
    notes = []
    for design in designs:
        values = [_measure(sel, rows, matched, design, t) for t in TARGETS]
        met = _met_text(TARGETS, values)
        if not _on_target_seeds(subset(rows, method=design)):
            met += " (not every target seed yet)"
        refs = _references(rows, matched, design)
        unmatched = _unmatched(refs)
        if unmatched:
            met += f"; not at its compute: {', '.join(unmatched)}"
        body.append((METHOD_LABELS.get(design, design), seeds_text(subset(rows, method=design)), *values, met,
                     _compute_text(refs)))
        # said once per pair: a reference with fewer seeds pairs only the shared ones
        mine = set(int_values(subset(rows, method=design), "seed"))
        for method, ref in refs.items():
            theirs = set(int_values(ref.rows, "seed"))
            if theirs and mine - theirs:
                at = "the same r" if ref.source == "same r" else ref.source
                notes.append(f"{METHOD_LABELS.get(design, design)}, Δ vs {method}: its run at {at} has "
                             f"seed{'s' if len(theirs) > 1 else ''} {', '.join(map(str, sorted(theirs)))} only so far, "
                             "so the Δ pairs just the seeds both have"
                             + (" (one seed: the paired scene bootstrap)." if len(theirs & mine) == 1 else "."))
    outcome = _rule_outcome(sel, rows, matched)
    caption = (f"Detection at r = {ratio:.2f} (preset {sel.preset}, predictor views {views}): each MJP design "
               f"against issue 14's targets, stated over seeds {', '.join(map(str, TARGET_SEEDS))}. Values as in the "
               "design ablation (means, ± over seeds); Δ in mAP points paired as the contrasts are. A bound is met "
               "by the mean; a target marked > 0 also needs the interval of its difference to lie above 0. "
               + "Issue 14 states its targets at matched compute, so each design is compared with the run of each "
               "reference that spends its GFLOPs: the one matched to the design itself (compare-methods --match-to) "
               "where there is one, else whichever of its run at MJP's GFLOPs (compare-methods) and its run at the "
               "same r comes closer to the design's GFLOPs. The last column gives that run's GFLOPs as a multiple of "
               f"the design's; one more than {MATCH_TOLERANCE * 100:g} % away is listed under \"not at its compute\" "
               "(its target is still scored, against the closest run there is). "
               + f"The best-design rule (results/lanes/README.md): {RULE_CHALLENGER} replaces {RULE_INCUMBENT} if "
               f"over those seeds its mAP is within {RULE_MARGIN:g} of it, the seed-paired interval of the "
               f"difference reaching 0 or above, and it meets {'; '.join(t.header for t in RULE_TARGETS)}. "
               f"Outcome: {outcome.design} ({outcome.reason}).")
    if outcome.decided and outcome.design != BEST_DESIGN:
        notes.append(f"Warning: the rule picks {outcome.design} but BEST_DESIGN (model/design.py) is {BEST_DESIGN}; "
                     "the ratio sweep, the views ablation and Table III's best-design row follow BEST_DESIGN.")
    return Table("design_targets", "MJP designs against issue 14's targets", caption, tuple(columns), tuple(body),
                 (), tuple(notes))


def seg_design_targets_table(sel: Selection, options: object = None) -> Table | str:
    """Each MJP design with seg rows against issue 14's segmentation targets: its mIoU minus the
    same-budget control's at r = 0.3 and at r = 0.5 (paired as Tables I-II pair them). An empty
    string without a seg row of an MJP design at those ratios, or without a control to take Δ from."""
    del options  # the paper has no such table
    pool = subset(compared(sel.ok, "plain"), task="seg")
    views = primary_views(pool)
    pool = subset(pool, views=views) if views is not None else pool
    wanted = {ratio_key(ratio) for ratio, _ in SEG_TARGETS}
    pool = pool[[ratio_key(r) in wanted for r in column(pool, "ratio")]]
    designs = method_order({str(m) for m in column(pool, "method")} & set(NAMED_DESIGNS))
    if not designs:
        return ""
    targets = tuple(t for _, t in SEG_TARGETS)
    columns = [Column("method", "Method", "Method"), Column("seeds", "Seeds", "Seeds"),
               *(Column(t.key, t.header, t.latex, t.kind) for t in targets),
               Column("met", "Targets met", "Targets met")]
    controls = {ratio: control_at(sel, "seg", views, ratio) for ratio, _ in SEG_TARGETS}
    body: list[tuple[Cell, ...]] = []
    measured = False
    for design in designs:
        values = []
        for ratio, control in controls.items():
            group = subset(pool, method=design, ratio=ratio)
            values.append(MISSING if group.empty or control.empty else delta_cell(sel, group, control, "metric.mIoU"))
        measured = measured or any(v.mean is not None for v in values)
        body.append((METHOD_LABELS.get(design, design), seeds_text(subset(pool, method=design)), *values,
                     _met_text(targets, values)))
    if not measured:
        return ""  # no control beside the designs: Table II says as much
    caption = (f"Segmentation (preset {sel.preset}, predictor views {views}): each MJP design's mIoU minus the "
               "same-budget control's, in points, at the two ratios issue 14 sets targets for (within 1 point at "
               "r = 0.3, within 3 at r = 0.5), paired as in Table II; a bound is met by the mean. – where the design "
               "has no row at that ratio.")
    return Table("seg_design_targets", "MJP designs against issue 14's segmentation targets", caption,
                 tuple(columns), tuple(body))
