"""The committed reports are what `mjpbench report` makes of the committed stores (issue 15): the
tables byte for byte, the figures by name (their PNG bytes depend on the matplotlib release, which
the project does not pin). A row added to a store without regenerating its report, or a table
edited by hand, fails here."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mjpbench.cli import app

RESULTS = Path(__file__).resolve().parents[1] / "results"
# The rerun's report carries the paper preset's cost table (benchmark.sh's report lines pass it).
PAIRS = [("store", "report", ()), ("store-small", "report-small",
                                   ("--paper-scale", "results/paper_gflops/paper_gflops.json"))]


@pytest.mark.parametrize("store, report, extra", PAIRS)
def test_the_committed_report_is_the_report_of_the_committed_store(tmp_path, monkeypatch, store, report, extra):
    committed = RESULTS / report
    if not (RESULTS / store).is_dir():
        pytest.skip(f"results/{store} is not committed")
    out = tmp_path / report
    monkeypatch.chdir(RESULTS.parent)  # headline.md names the store as the command was given it
    result = CliRunner().invoke(app, ["report", "--store", f"results/{store}", "--out", str(out), *extra])
    assert result.exit_code == 0, result.output
    made = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    kept = sorted(p.relative_to(committed) for p in committed.rglob("*") if p.is_file())
    assert made == kept
    tables = [p for p in made if p.suffix in (".md", ".tex")]
    assert tables
    differ = [str(p) for p in tables if (out / p).read_bytes() != (committed / p).read_bytes()]
    assert differ == [], f"results/{report} differs from the report of results/{store}: {differ}"


def test_best_design_is_what_the_rule_reads_off_the_committed_store():
    """BEST_DESIGN (model/design.py) follows the best-design rule fixed before its rows: once the
    committed det rows decide it, the code must name the design the rule picks."""
    from mjpbench.model.design import BEST_DESIGN
    from mjpbench.report import select
    from mjpbench.report.design_targets import rule_outcome
    from mjpbench.store import load_bootstraps, load_rows

    store = RESULTS / "store-small"
    if not store.is_dir():
        pytest.skip("results/store-small is not committed")
    # with the scene bootstraps, as the report reads them: a reference with one seed so far is
    # compared by the paired scene bootstrap
    outcome = rule_outcome(select(load_rows(store), str(store), bootstraps=load_bootstraps(store)))
    assert outcome.decided, outcome.reason  # seeds 0-2 of both designs are committed
    assert outcome.design == BEST_DESIGN, outcome.reason
