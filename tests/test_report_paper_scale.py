"""The paper-preset cost table (`report.paper_scale`, `mjpbench report --paper-scale`): exact cells
on a hand-built file, latency ratios only within one interleaved pass, one-line errors naming the
field, the CLI writing the section and refusing bad files before anything is written."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.errors import InputError
from mjpbench.report.paper_scale import latency_vs_anchor, paper_scale_table, parse_paper_scale
from mjpbench.store import write_row
from test_report import make_row

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _row(task: str, ratio: float, gflops: float, camera: float, latency_ms: float | None, pass_id: str = "p1") -> dict:
    row = {"preset": "paper", "task": task, "ratio": ratio, "gflops": gflops, "samples": 1,
           "by_module": {"camera_backbone": camera, "view_transform": 1.0, "sparse_encoder": 10.0,
                         "voxel_encoder": 0.0, "predictor": 0.0 if ratio == 0 else 50.0, "index_multiplier": 0.0,
                         "fuser": 20.0, "bev_encoder": 30.0, "head": 25.0, "other": 0.0},
           "drop": {"voxels": ratio, "points": ratio, "tokens": ratio}, "latency": None}
    if latency_ms is not None:
        row["latency"] = {"median_ms": latency_ms, "p90_ms": latency_ms + 1.0, "rounds": 3, "warmup": 1,
                          "device": "cpu (x86_64, 1 threads)", "pass": pass_id}
    return row


def _file() -> dict:
    return {"synthetic": [_row("det", 0.0, 600.0, 500.0, 14000.0), _row("det", 0.5, 300.0, 200.0, 7000.0),
                          _row("seg", 0.0, 800.0, 500.0, 15000.0), _row("seg", 0.3, 640.0, 350.0, 12000.0, "p2")]}


def test_cells_are_exact_and_the_paper_columns_are_tables_i_and_ii():
    rows = parse_paper_scale(_file(), "f.json")
    table = paper_scale_table(rows, "f.json")
    assert [table.text(i, "task") + " " + table.text(i, "ratio") for i in range(4)] == \
        ["det 0.00", "det 0.50", "seg 0.00", "seg 0.30"]
    assert table.text(1, "gflops") == "300.0" and table.text(1, "gflops_x") == "0.500"
    assert table.text(1, "camera") == "201.0"  # camera backbone + view transform
    assert table.text(1, "dense") == "75.00" and table.text(1, "predictor") == "50.00"
    assert table.text(1, "latency") == "7000.0" and table.text(1, "latency_x") == "0.500"
    assert table.text(1, "drop_vox") == "50.0"
    # the paper: det 423.8 / 652.4 GFLOPs and 97.3 / 141.2 ms at r = 0.5
    assert table.text(1, "paper_gflops") == "423.8" and table.text(1, "paper_gflops_x") == "0.650"
    assert table.text(1, "paper_latency") == "97.3" and table.text(1, "paper_latency_x") == "0.689"
    # seg r = 0.3 was timed in another pass than its anchor: no ratio is taken across passes
    assert table.text(3, "latency") == "12000.0" and table.text(3, "latency_x") == "–"
    assert latency_vs_anchor(rows, rows[3]) is None
    assert table.text(3, "paper_gflops") == "516.3"
    assert "2 rounds" not in table.caption and "3 rounds after 1 warm-up" in table.caption


def test_rows_without_latency_say_how_to_measure_it():
    data = {"synthetic": [_row("det", 0.0, 600.0, 500.0, None), _row("det", 0.6, 280.0, 150.0, None)]}
    table = paper_scale_table(parse_paper_scale(data, "f.json"), "f.json")
    assert table.text(1, "latency") == "–" and table.text(1, "paper_gflops") == "–"
    assert "--latency-rounds" in table.caption


def _broken(path: list, value: object) -> dict:
    data = copy.deepcopy(_file())
    target = data["synthetic"][1]
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


@pytest.mark.parametrize("path, value, message", [
    (["task"], "cls", "[1].task: expected one of det, seg"),
    (["gflops"], KeyError, "[1].gflops: expected a number, got None"),
    (["gflops"], 0, "[1].gflops: must be above 0"),
    (["ratio"], 1.0, "[1].ratio: must be below 1"),
    (["ratio"], 0.0, "[1]: a second det row at r = 0"),
    (["drop", "tokens"], "half", "[1].drop.tokens: expected a number"),
    (["preset"], "small", "[1].preset: this table is the paper preset's, got 'small'"),
    (["latency", "rounds"], 0, "[1].latency.rounds: expected a whole number of at least 1"),
    (["latency", "pass"], "", "[1].latency.pass: expected a non-empty string"),
])
def test_bad_fields_are_named(path, value, message):
    with pytest.raises(InputError) as err:
        parse_paper_scale(_broken(path, value), "f.json")
    assert str(err.value).startswith("f.json: ['synthetic']")
    assert message in str(err.value)


def test_empty_or_non_object_files_are_refused():
    for data, message in (({}, "holds no measurements"), ([], "expected an object"),
                          ({"synthetic": []}, "expected a non-empty list of rows")):
        with pytest.raises(InputError, match=message):
            parse_paper_scale(data, "f.json")


def test_the_committed_measurements_parse():
    path = REPO / "results" / "paper_gflops" / "paper_gflops.json"
    rows = parse_paper_scale(json.loads(path.read_text()), str(path))
    assert {(r.task, r.ratio) for r in rows} >= {("det", 0.0), ("det", 0.5), ("seg", 0.0), ("seg", 0.3)}


@pytest.fixture
def store(tmp_path: Path) -> Path:
    folder = tmp_path / "store"
    write_row(folder, make_row("det", ratio=0.0))
    write_row(folder, make_row("det", ratio=0.5, metric__mAP=0.4))
    return folder


def test_cli_adds_the_section_to_markdown_and_latex(store, tmp_path):
    scale = tmp_path / "paper_gflops.json"
    scale.write_text(json.dumps(_file()))
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--markdown", "--latex",
                                 "--paper-scale", str(scale)])
    assert result.exit_code == 0, result.output
    md = (out / "tables.md").read_text()
    assert "## Paper preset: GFLOPs and CPU latency" in md
    assert "| det | synthetic | 0.50 | 300.0 | 0.500 |" in md
    assert "tab:mjpbench-paper_scale" in (out / "tables.tex").read_text()
    plain = tmp_path / "plain"
    assert runner.invoke(app, ["report", "--store", str(store), "--out", str(plain), "--markdown"]).exit_code == 0
    assert "Paper preset" not in (plain / "tables.md").read_text()


@pytest.mark.parametrize("content, message", [
    ("{not json", "malformed JSON"),
    (json.dumps(_broken(["task"], "cls")), "--paper-scale"),
])
def test_cli_bad_file_is_one_line_exit_2_nothing_written(store, tmp_path, content, message):
    scale = tmp_path / "paper_gflops.json"
    scale.write_text(content)
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out), "--paper-scale", str(scale)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.output
    assert not out.exists()


def test_cli_missing_file_names_it(store, tmp_path):
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--store", str(store), "--out", str(out),
                                 "--paper-scale", str(tmp_path / "none.json")])
    assert result.exit_code == 2 and "none.json: cannot read" in result.output and not out.exists()
