"""The report as data: which tables were built, which were omitted and why, the failed runs.

`build_report` is a pure function of the selected rows: the same rows (in any order) give an
equal `Report`, and so byte-identical Markdown, LaTeX and figures.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import pandas as pd

from mjpbench.fileio import dumps
from mjpbench.metrics.evidence import Bootstrap

from mjpbench.report import paper_reference as paper
from mjpbench.model.design import NAMED_DESIGNS
from mjpbench.report.aggregate import Selection, base_config, column, compared, match_target, select_rows
from mjpbench.report.baseline_contrasts import baseline_contrasts_table, seg_baseline_contrasts_table
from mjpbench.report.cells import BuildOptions
from mjpbench.report.design_tables import (
    DESIGN_REFERENCES,
    design_classes_table,
    design_contrasts_table,
    design_table,
    seg_design_contrasts_table,
)
from mjpbench.report.design_targets import design_targets_table, seg_design_targets_table
from mjpbench.report.learning_curves import curve_table
from mjpbench.report.paper_tables import (
    detection_table,
    failed_table,
    methods_table,
    segmentation_table,
    views_table,
)
from mjpbench.report.table import Table
from mjpbench.report.training_time import training_time_table


@dataclass(frozen=True)
class Report:
    preset: str
    tables: tuple[Table, ...]
    omitted: tuple[str, ...]
    failed: Table | None
    rows_ok: int
    rows_failed: int
    with_paper: bool
    paper_statements: tuple[str, ...] = ()  # the paper's ratio-ablation statements (with_paper)


def canonical(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows in a fixed order (by run id) with columns sorted, whatever order they were read in."""
    if frame.empty:
        return frame
    frame = frame[sorted(frame.columns)]
    # Ties in run_id (frames concatenated from several stores) are broken by the whole row's
    # content, so no order of the input leaks into the output.
    content = [dumps(rec) for rec in frame.to_dict("records")]
    run_ids = [str(r) for r in frame["run_id"]] if "run_id" in frame.columns else [""] * len(frame)
    order = sorted(range(len(frame)), key=lambda i: (run_ids[i], content[i]))
    return frame.iloc[order].reset_index(drop=True)


def build_report(sel: Selection, with_paper: bool = False, paper_scale: Table | None = None) -> Report:
    """Tables I, II, III and the views table from the selected rows (omitted ones get a note), the
    training time the runs cost; `paper_scale` (`report.paper_scale`: measured apart from the store's runs) goes last.

    Rows of different configurations (budgets, options: `config_hash`) or evaluated on different
    held-out scenes (`eval_scenes`) are never averaged together: each such variant gets tables of
    its own, titled with it, and a note says so."""
    options = BuildOptions(with_paper=with_paper)
    tables: list[Table] = []
    omitted: list[str] = []
    knob_points = len(compared(sel.ok, "knob"))
    if knob_points:
        omitted.append(f"{knob_points} knob-curve rows (compare-methods --knobs) are in no table: each is one point "
                       "of a method's accuracy-against-GFLOPs curve (the Pareto figure's dashed lines), not a run "
                       "at the comparison ratio.")
    to_others = compared(sel.ok, "matched_to")
    hidden = to_others[[not (str(m) in DESIGN_REFERENCES and match_target(h) in NAMED_DESIGNS)
                        for m, h in zip(column(to_others, "method"), column(to_others, "config_hash"))]]
    if not hidden.empty:
        # Table III is at the paper MJP's GFLOPs; the design tables show only the input references.
        omitted.append(f"{len(hidden)} rows matched to another method's GFLOPs (compare-methods --match-to: "
                       f"{', '.join(sorted({str(m) for m in column(hidden, 'method')}))}) are in no table: Table III "
                       "compares at the paper MJP's GFLOPs, and the design tables show only the input references.")
    parts = variants(sel)
    if len(parts) > 1:
        omitted.append(f"The rows hold {len(parts)} variants (configuration / held-out scenes): "
                       f"{', '.join(label for label, _ in parts)}; each has tables of its own, never averaged together.")
    for label, part in parts:
        for build in (detection_table, segmentation_table, methods_table, design_table, design_contrasts_table,
                      baseline_contrasts_table, design_targets_table, seg_design_contrasts_table,
                      seg_baseline_contrasts_table, seg_design_targets_table, design_classes_table, views_table,
                      curve_table):
            result = build(part, options)
            if isinstance(result, str):
                if result:  # empty: another table's omission already gives the reason
                    omitted.append(result if len(parts) == 1 else f"[{label}] {result}")
            elif len(parts) == 1:
                tables.append(result)
            else:
                tables.append(replace(result, key=f"{result.key}-{variant_slug(label)}", title=f"{result.title} [{label}]"))
    # The cost of every run together, whatever its variant: one table for the store.
    timed = training_time_table(sel)
    if isinstance(timed, str):
        omitted.append(timed)
    else:
        tables.append(timed)
    if paper_scale is not None:
        tables.append(paper_scale)
    return Report(sel.preset, tuple(tables), tuple(omitted), failed_table(sel), len(sel.ok), len(sel.failed),
                  with_paper, paper.RATIO_STATEMENTS if with_paper else ())


def variants(sel: Selection) -> list[tuple[str, Selection]]:
    """The successful rows split by configuration (`config_hash`) and held-out set, labelled, in
    label order.

    A seed draws its own world, so every seed's held-out scenes, and their hash `eval_scenes`, are
    its own: rows of different seeds belong together when their held-out sets come from one recipe
    (the configuration and the number of held-out scenes, `eval_samples`). What never mixes is two
    recipes, or two held-out sets within one seed of a recipe (then that recipe's rows split by
    `eval_scenes`, so no seed's runs are compared across sets)."""
    def value(rec: dict, name: str) -> str | None:
        v = rec.get(name)
        return None if v is None or v != v else str(v)

    records = sel.ok.to_dict("records")
    recipes = [(base_config(value(r, "config_hash")), value(r, "eval_samples")) for r in records]
    scenes = [value(r, "eval_scenes") for r in records]
    sets: dict[tuple, set] = {}
    for recipe, scene, r in zip(recipes, scenes, records):
        sets.setdefault((recipe, value(r, "seed")), set()).add(scene)
    clashing = {recipe for (recipe, _), found in sets.items() if len(found) > 1}
    keys = [(recipe, scene if recipe in clashing else None) for recipe, scene in zip(recipes, scenes)]

    def order(key: tuple) -> tuple:
        (config, samples), scene = key
        return config or "", float(samples) if samples else -1.0, scene or ""

    distinct = sorted(set(keys), key=order)
    if len(distinct) <= 1:
        return [("", sel)]
    counts_per_config: dict[str | None, set] = {}
    for (config, samples), _ in distinct:
        counts_per_config.setdefault(config, set()).add(samples)
    out = []
    for key in distinct:
        (config, samples), scene = key
        label = f"config {config or 'unknown'}"
        if len(counts_per_config[config]) > 1:
            label += f", {samples or '?'} held-out scenes"
        if scene:
            label += f", scenes {scene}"
        mask = [k == key for k in keys]
        out.append((label, Selection(sel.preset, sel.ok[mask].reset_index(drop=True), sel.failed, sel.source,
                                     sel.bootstraps)))
    return out


def variant_slug(label: str) -> str:
    """A label as a file-name / LaTeX-label fragment."""
    return "".join(c if c.isalnum() else "-" for c in label).strip("-")


def select(frame: pd.DataFrame, source: str, preset: str | None = None, sweep: str | None = None,
           bootstraps: Mapping[str, Bootstrap] | None = None) -> Selection:
    """`select_rows` on the rows in canonical order (so shuffled inputs give the same report)."""
    sel = select_rows(canonical(frame), source, preset, sweep, bootstraps)
    return Selection(sel.preset, canonical(sel.ok), canonical(sel.failed), sel.source, sel.bootstraps)
