"""The README's headline: Table III's det columns as the report computes them (GFLOPs over the same
seed's control included), pasted between marker lines by `mjpbench report --readme`, and the
committed README's block equal to the committed report's."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.errors import InputError
from mjpbench.report import build_report, methods_table, select
from mjpbench.report.headline import (
    BEGIN_MARKER,
    END_MARKER,
    HEADLINE_FILE,
    headline_markdown,
    headline_table,
    paste_headline,
    pasted_headline,
)
from mjpbench.store import write_row
from test_report import frame_of, make_row

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def control_rows() -> list[dict]:
    """Control and MJP over two seeds whose worlds differ in compute (10 and 20 GFLOPs unpruned), and
    a method with seg rows only, which the det headline leaves out."""
    rows = []
    for seed, base in ((0, 10.0), (1, 20.0)):
        rows.append(make_row("det", "anchor_ft", 0.5, seed=seed, sweep="methods", gflops=base, metric__mAP=0.50,
                             metric__NDS=0.45))
        rows.append(make_row("det", "mjp", 0.5, seed=seed, sweep="methods", gflops=base * (0.6 if seed == 0 else 0.7),
                             metric__mAP=0.40 + 0.02 * seed, metric__NDS=0.40))
    rows.append(make_row("seg", "random", 0.5, sweep="methods", metric__mIoU=0.3))
    return rows


def test_table_iii_gives_gflops_as_a_fraction_of_the_same_seeds_control():
    table = methods_table(select(frame_of(*control_rows()), "store"))
    labels = [table.text(i, "method") for i in range(len(table.rows))]
    mjp, control = labels.index("MJP"), labels.index("Anchor + finetune (control, nothing pruned)")
    # Per seed 6/10 = 0.6 and 14/20 = 0.7: mean 0.65, t(1) 12.706 x s.e. 0.05 = 0.635.
    assert table.text(mjp, "gflops_vs_control") == "0.650 ± 0.635"
    assert table.text(mjp, "gflops") == "10.00 ± 50.82"  # absolute GFLOPs: mostly the worlds' spread
    assert table.text(control, "gflops_vs_control") == "1.000 ± 0.000"
    assert table.text(mjp, "NDS") == "40.0 ± 0.0" and table.text(mjp, "d_mAP") == "-9.0 [-21.7, +3.7]"
    assert "GFLOPs / control: each seed's GFLOPs over the same seed's control's" in table.caption
    no_control = methods_table(select(frame_of(*control_rows()[1::2]), "store"))
    assert all(col.key != "gflops_vs_control" for col in no_control.columns)


def test_headline_keeps_table_iii_det_rows_and_columns():
    sel = select(frame_of(*control_rows()), "store")
    table = headline_table(sel)
    assert [c.key for c in table.columns] == ["method", "ratio", "gflops", "gflops_vs_control", "mAP", "d_mAP", "NDS",
                                              "object_kept", "object_tokens_kept", "runs"]
    assert [table.text(i, "method") for i in range(len(table.rows))] == [
        "MJP", "Anchor + finetune (control, nothing pruned)"]  # random has no det run
    assert table.text(0, "gflops_vs_control") == "0.650 ± 0.635" and table.text(0, "runs") == "2/0"
    text = headline_markdown(sel, "results/store-x")
    lines = text.splitlines()
    assert lines[0].startswith("| Method | r | GFLOPs (MACs) | GFLOPs / control | mAP | Δ mAP | NDS |")
    assert lines[2].startswith("| MJP | 0.50 | 10.00 ± 50.82 | 0.650 ± 0.635 | 41.0 ± 12.7 | -9.0 [-21.7, +3.7] |")
    assert "Table III of `mjpbench report --store results/store-x` over its det runs alone" in lines[-1]
    assert headline_markdown(select(frame_of(make_row("det")), "s"), "s") is None  # no Table III
    assert headline_markdown(select(frame_of(make_row("seg", "anchor_ft", 0.5, sweep="methods")), "s"), "s") is None


def test_a_seg_run_of_the_control_moves_table_iii_but_not_the_det_headline():
    """Table III averages each seed's det and seg GFLOPs (the paper's convention); the headline is
    the det rows' alone, so the control's seg run of seed 0 (4 GFLOPs) leaves it as it was."""
    rows = control_rows() + [make_row("seg", "anchor_ft", 0.5, seed=0, sweep="methods", gflops=4.0, metric__mIoU=0.5)]
    sel = select(frame_of(*rows), "store")
    table = methods_table(sel)
    control = [table.text(i, "method") for i in range(len(table.rows))].index("Anchor + finetune (control, nothing pruned)")
    assert table.text(control, "gflops") == "13.50 ± 82.59" and table.text(control, "runs") == "2/1"  # (7 + 20) / 2
    assert "Anchor + finetune (control, nothing pruned): det runs on seeds 0, 1, seg runs on seed 0, so its " \
           "GFLOPs, latency and drops average the two tasks only for the seeds with both." in table.notes
    head = headline_table(sel)
    assert head.text(1, "gflops") == "15.00 ± 63.53" and head.text(1, "runs") == "2/0"  # (10 + 20) / 2
    assert headline_markdown(sel, "s") == headline_markdown(select(frame_of(*control_rows()), "s"), "s")


def test_paste_replaces_only_the_block_between_the_markers():
    readme = f"# title\n\nbefore\n{BEGIN_MARKER}\nold table\n{END_MARKER}\nafter\n"
    pasted = paste_headline(readme, "| new |\n", "README.md")
    assert pasted == f"# title\n\nbefore\n{BEGIN_MARKER}\n| new |\n{END_MARKER}\nafter\n"
    assert pasted_headline(pasted) == "| new |\n"
    assert paste_headline(pasted, "| new |\n", "README.md") == pasted  # idempotent
    for broken in ("no markers\n", f"{END_MARKER}\n{BEGIN_MARKER}\n", f"{BEGIN_MARKER}\n{BEGIN_MARKER}\n{END_MARKER}\n"):
        with pytest.raises(InputError, match="^README.md: needs one line"):
            paste_headline(broken, "x\n", "README.md")
    assert pasted_headline("no markers\n") is None


def test_cli_pastes_the_headline_and_refuses_a_readme_without_markers(tmp_path):
    store = tmp_path / "store"
    for row in control_rows():
        write_row(store, row)
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{BEGIN_MARKER}\n{END_MARKER}\nrest\n")
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--readme", str(readme)])
    assert result.exit_code == 0, result.output
    assert pasted_headline(readme.read_text()) == (out / HEADLINE_FILE).read_text()
    assert f"pasted {HEADLINE_FILE} into {readme}" in result.stdout

    plain = tmp_path / "PLAIN.md"
    plain.write_text("no markers here\n")
    other = tmp_path / "other"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(other), "--readme", str(plain)])
    assert result.exit_code == 2
    assert f"--readme {plain}: needs one line" in result.output and "Traceback" not in result.output
    assert plain.read_text() == "no markers here\n" and not other.exists()  # nothing written


def test_the_committed_readme_holds_the_committed_reports_headline():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    committed = ROOT / "results" / "report-small" / HEADLINE_FILE
    assert pasted_headline(readme) == committed.read_text(encoding="utf-8"), (
        "README's headline differs from results/report-small/headline.md: run `mjpbench report --store "
        "results/store-small --out results/report-small --readme README.md --paper-scale "
        "results/paper_gflops/paper_gflops.json`")
