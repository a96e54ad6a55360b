"""Issue 14's targets design by design, and the best-design rule read off the store: hand-built
three-seed rows with hand-computed paired t-intervals; the rule's challenger replaces its
incumbent only when every condition holds over seeds 0-2."""

from __future__ import annotations

from test_report import frame_of, make_row

from mjpbench.model.design import BEST_DESIGN
from mjpbench.report import select
from mjpbench.report.design_targets import (
    RULE_CHALLENGER,
    RULE_INCUMBENT,
    design_targets_table,
    rule_outcome,
)
from mjpbench.report.latex import latex_escape

# seed -> det mAP. Against the incumbent the challenger is +1.0, -1.0, +1.5 (mean +0.5, s = 1.32,
# half = 4.3027 * 1.32 / sqrt(3) = 3.29): within 1 point, its interval spanning 0.
MAP = {RULE_INCUMBENT: (0.47, 0.46, 0.49), RULE_CHALLENGER: (0.48, 0.45, 0.505),
       "anchor_ft": (0.48, 0.47, 0.50), "random": (0.40, 0.39, 0.41), "random_cells": (0.30, 0.29, 0.31),
       "geometric": (0.20, 0.21, 0.22)}


def design_rows(values: dict[str, tuple[float, ...]] = MAP, voxels: float = 0.95, predictor_gflops: float = 0.01,
                seeds: tuple[int, ...] = (0, 1, 2)) -> list[dict]:
    rows = []
    for method, per_seed in values.items():
        designed = method.startswith("mjp")
        for seed in seeds:
            extra = {"object_voxels_kept": voxels, "gflops__predictor": predictor_gflops} if designed else {}
            rows.append(make_row("det", method, 0.5, seed=seed, sweep="mjp_design", metric__mAP=per_seed[seed],
                                 gflops=1.0, **extra))
    return rows


def test_each_design_gets_its_targets_with_paired_intervals_and_a_verdict() -> None:
    table = design_targets_table(select(frame_of(*design_rows()), "store"))
    assert len(table.rows) == 2  # the designs only; the references are the columns
    i = next(r for r in range(2) if "Gumbel" in table.text(r, "method"))
    assert table.text(i, "seeds") == "0, 1, 2"
    assert table.text(i, "voxels") == "95.0 ± 0.0" and table.text(i, "predictor") == "1.0 ± 0.0"
    # vs control 0.0, -2.0, +0.5: mean -0.5, s = 1.32, half = 3.29 -> met (mean >= -2)
    assert table.text(i, "control") == "-0.5 [-3.8, +2.8]"
    # vs random +8.0, +6.0, +9.5: mean +7.83, s = 1.76, half = 4.36 -> [+3.5, +12.2], met
    assert table.text(i, "random") == "+7.8 [+3.5, +12.2] *"
    assert table.text(i, "met") == "6 of 6"


def test_a_bound_met_by_the_mean_but_not_significant_counts_as_missed() -> None:
    values = dict(MAP, random=(0.40, 0.39, 0.48))  # vs random +8.0, +6.0, +2.5: mean 5.5, interval spans 0
    table = design_targets_table(select(frame_of(*design_rows(values)), "store"))
    i = next(r for r in range(len(table.rows)) if "Gumbel" in table.text(r, "method"))
    assert table.text(i, "random").startswith("+5.5 [-1.4, ")
    assert not table.text(i, "random").endswith("*")
    assert table.text(i, "met") == "5 of 6; missed: Δ vs random ≥ +5, > 0"


def test_the_rule_picks_the_challenger_only_when_every_condition_holds() -> None:
    outcome = rule_outcome(select(frame_of(*design_rows()), "store"))
    assert (outcome.design, outcome.decided) == (RULE_CHALLENGER, True)
    assert outcome.reason.startswith(f"{RULE_CHALLENGER} replaces {RULE_INCUMBENT}: +0.5 [-2.8, +3.8]")

    # more than a point below the incumbent
    lower = dict(MAP, **{RULE_CHALLENGER: (0.46, 0.43, 0.48)})  # -1, -3, -1: mean -1.67
    outcome = rule_outcome(select(frame_of(*design_rows(lower)), "store"))
    assert (outcome.design, outcome.decided) == (RULE_INCUMBENT, True)
    assert "its mAP is -1.7 from mjp_ada3d_long's, below -1" in outcome.reason

    # within a point, but the interval of the difference lies below 0: -0.5, -0.6, -0.55
    below = dict(MAP, **{RULE_CHALLENGER: (0.465, 0.454, 0.4845)})
    outcome = rule_outcome(select(frame_of(*design_rows(below)), "store"))
    assert outcome.design == RULE_INCUMBENT and "lies below 0" in outcome.reason

    # a target missed: too few object voxels kept
    outcome = rule_outcome(select(frame_of(*design_rows(voxels=0.80)), "store"))
    assert outcome.design == RULE_INCUMBENT and "it misses Obj. vox. kept (%) ≥ 85" in outcome.reason


def test_the_rule_is_undecided_until_both_designs_have_every_target_seed() -> None:
    rows = [r for r in design_rows() if not (r["method"] == RULE_CHALLENGER and r["seed"] == 2)]
    outcome = rule_outcome(select(frame_of(*rows), "store"))
    assert (outcome.design, outcome.decided) == (RULE_INCUMBENT, False)
    assert outcome.reason == f"undecided: {RULE_CHALLENGER} has seeds 0, 1 of 0, 1, 2"
    table = design_targets_table(select(frame_of(*rows), "store"))
    assert "Outcome: mjp_ada3d_long (undecided" in table.caption and not table.notes


def test_a_decided_rule_that_disagrees_with_best_design_is_flagged() -> None:
    table = design_targets_table(select(frame_of(*design_rows()), "store"))
    if BEST_DESIGN == RULE_CHALLENGER:
        assert not table.notes
    else:
        assert table.notes == (f"Warning: the rule picks {RULE_CHALLENGER} but BEST_DESIGN (model/design.py) is "
                               f"{BEST_DESIGN}; the ratio sweep, the views ablation and Table III's best-design row "
                               "follow BEST_DESIGN.",)


def test_no_design_rows_no_table_and_the_bounds_escape_in_latex() -> None:
    assert design_targets_table(select(frame_of(make_row("det")), "store")) == ""
    assert latex_escape("≥ 85, ≤ 5") == r"$\geq$ 85, $\leq$ 5"
    table = design_targets_table(select(frame_of(*design_rows()), "store"))
    assert table.columns[table.index("voxels")].latex == r"Obj.\ vox.\ kept (\%) $\geq$ 85"


def test_the_seg_targets_compare_each_ratio_with_the_one_control() -> None:
    from mjpbench.report.design_targets import seg_design_targets_table

    # the control ran once per seed (at r = 0.5); it prunes nothing, so it serves r = 0.3 too
    miou = {("anchor_ft", 0.5): (0.54, 0.52, 0.53), (RULE_CHALLENGER, 0.3): (0.535, 0.515, 0.52),
            (RULE_CHALLENGER, 0.5): (0.52, 0.49, 0.50), (RULE_INCUMBENT, 0.5): (0.45, 0.44, 0.46)}
    rows = [make_row("seg", method, ratio, seed=seed, sweep="seg_core", metric__mIoU=value)
            for (method, ratio), per_seed in miou.items() for seed, value in enumerate(per_seed)]
    table = seg_design_targets_table(select(frame_of(*rows), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    sample = next(i for i, label in enumerate(labels) if "Gumbel" in label)
    long = 1 - sample
    # r = 0.3: -0.5, -0.5, -1.0: mean -0.67, s = 0.289, half = 4.3027 * 0.289 / sqrt(3) = 0.72
    assert table.text(sample, "r0.30") == "-0.7 [-1.4, +0.1]"
    # r = 0.5: -2, -3, -3: mean -2.67 (met, >= -3)
    assert table.text(sample, "r0.50").startswith("-2.7 [")
    assert table.text(sample, "met") == "2 of 2"
    assert table.text(long, "r0.30") == "–"  # no row at r = 0.3
    assert table.text(long, "met") == "0 of 1; missed: Δ mIoU at r = 0.5 ≥ -3"
    assert seg_design_targets_table(select(frame_of(*rows[:3]), "store")) == ""  # the control alone
    assert seg_design_targets_table(select(frame_of(*rows[3:]), "store")) == ""  # no control: no Δ


def test_each_design_is_compared_with_the_reference_runs_that_spend_its_compute() -> None:
    """Issue 14's targets are at matched GFLOPs. The challenger spends 1.2 GFLOPs, the incumbent 1.0:
    random at r (1.19) is the challenger's match, random cells run with --match-to the challenger
    (1.21) beats its run at MJP's GFLOPs (0.98), and the geometric rule, at r only (0.75), is named
    as not at the challenger's compute. The incumbent takes random cells at MJP's GFLOPs (0.98x)
    over the run at r (0.90x)."""
    gflops = {RULE_CHALLENGER: 1.2, RULE_INCUMBENT: 1.0, "random": 1.19, "random_cells": 0.90, "geometric": 0.9}
    rows = [dict(r, gflops=gflops.get(r["method"], 1.0)) for r in design_rows()]
    for seed in (0, 1, 2):
        rows.append(make_row("det", "random_cells", 0.5, seed=seed, sweep="methods", config="c0ffee00-matched",
                             metric__mAP=(0.25, 0.26, 0.27)[seed], gflops=0.98))
        rows.append(make_row("det", "random_cells", 0.5, seed=seed, sweep="methods",
                             config=f"c0ffee00-matched-{RULE_CHALLENGER}", metric__mAP=(0.33, 0.32, 0.34)[seed],
                             gflops=1.21))
    table = design_targets_table(select(frame_of(*rows), "store"))
    i = next(r for r in range(2) if "Gumbel" in table.text(r, "method"))
    j = 1 - i
    assert table.text(i, "compute") == ("random 0.99× (same r); random_cells 1.01× (mjp_ada3d_sample's GFLOPs); "
                                        "geometric 0.75× (same r)")
    # vs its own random cells: +15.0, +13.0, +16.5: mean +14.83, s = 1.76, half = 4.3027 * 1.76 / sqrt(3) = 4.36
    assert table.text(i, "random_cells") == "+14.8 [+10.5, +19.2] *"
    assert table.text(i, "met") == "6 of 6; not at its compute: geometric"
    assert table.text(j, "compute") == ("random 1.19× (same r); random_cells 0.98× (MJP's GFLOPs); "
                                        "geometric 0.90× (same r)")
    # vs random cells at MJP's GFLOPs: +22, +20, +22: mean +21.33
    assert table.text(j, "random_cells").startswith("+21.3 [")
    assert table.text(j, "met").endswith("not at its compute: random, geometric")
    assert "compare-methods --match-to" in table.caption


def test_a_reference_run_with_fewer_seeds_than_the_design_is_named_in_a_note() -> None:
    """Random cells matched to the challenger's GFLOPs on seed 0 only: its Δ pairs seed 0 (the scene
    bootstrap), and the table says so once for that design and reference."""
    gflops = {RULE_CHALLENGER: 1.2}
    rows = [dict(r, gflops=gflops.get(r["method"], 1.0)) for r in design_rows()]
    rows.append(make_row("det", "random_cells", 0.5, seed=0, sweep="methods",
                         config=f"c0ffee00-matched-{RULE_CHALLENGER}", metric__mAP=0.33, gflops=1.21))
    table = design_targets_table(select(frame_of(*rows), "store"))
    notes = [n for n in table.notes if "Δ vs random_cells" in n]
    assert len(notes) == 1 and notes[0].startswith("MJP, Ada3D's recipe and schedule, predictor to its plateau, Gumbel")
    assert notes[0].endswith(f"its run at {RULE_CHALLENGER}'s GFLOPs has seed 0 only so far, so the Δ pairs just the "
                             "seeds both have (one seed: the paired scene bootstrap).")


def test_a_reference_with_fewer_seeds_is_set_against_the_designs_compute_on_those_seeds() -> None:
    """Each seed is its own world with its own compute: the challenger spends 1.0 / 1.4 / 1.4 GFLOPs on
    seeds 0 / 1 / 2 (mean 1.27), the geometric rule matched to it has seed 0 only, at 1.01. Set against
    the challenger's seed 0 it is at its compute (1.01x), not 0.80x of its three-seed mean; random
    thinning at r, on every seed (1.0 / 1.4 / 1.4 less 1 %), reads 0.99x either way; random cells at r,
    1.0 on every seed, 0.79x."""
    per_seed = {0: 1.0, 1: 1.4, 2: 1.4}
    rows = [dict(r, gflops=per_seed[r["seed"]] * (0.99 if r["method"] == "random" else 1.0))
            if r["method"] in (RULE_CHALLENGER, "random") else r for r in design_rows()]
    rows.append(make_row("det", "geometric", 0.5, seed=0, sweep="methods", config=f"c0ffee00-matched-{RULE_CHALLENGER}",
                         metric__mAP=0.25, gflops=1.01))
    table = design_targets_table(select(frame_of(*rows), "store"))
    i = next(r for r in range(2) if "Gumbel" in table.text(r, "method"))
    assert table.text(i, "compute").startswith("random 0.99× (same r);")
    assert table.text(i, "compute").endswith(f"geometric 1.01× ({RULE_CHALLENGER}'s GFLOPs)")
    assert table.text(i, "met").endswith("not at its compute: random_cells")  # at r, 1.0 on every seed: 0.79x
