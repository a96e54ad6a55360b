"""`mjpbench eval det|seg` through Typer's CliRunner: outputs, JSON, and one-line input errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mjpbench.cli import app
from mjpbench.data.classes import MAP_LAYERS
from mjpbench.metrics import SegmentationMeter, evaluate_detection
from mjpbench.metrics.io import parse_detection_results

runner = CliRunner()
GOLDEN = json.loads((Path(__file__).parent / "data" / "devkit_golden.json").read_text())["cases"]
CASE = next(c for c in GOLDEN if c["name"] == "random_2")


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


@pytest.fixture
def det_files(tmp_path):
    return _write(tmp_path / "gt.json", CASE["gt"]), _write(tmp_path / "pred.json", CASE["pred"])


def _box(token="tok", **over):
    b = {"sample_token": token, "translation": [10.0, 0.0, 0.0], "size": [1.9, 4.5, 1.6], "rotation": [1.0, 0, 0, 0],
         "velocity": [0.0, 0.0], "detection_name": "car", "detection_score": 0.5, "attribute_name": "vehicle.moving"}
    b.update(over)
    return b


def _errors(result):
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    return lines[0]


def test_det_json_equals_library_and_devkit(det_files):
    gt, pred = det_files
    result = runner.invoke(app, ["eval", "det", str(gt), str(pred), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert set(out) == {"mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "per_class"}
    assert set(out["per_class"]["car"]) == {"AP", "ATE", "ASE", "AOE", "AVE", "AAE"}
    assert out["per_class"]["traffic_cone"]["AAE"] is None and out["per_class"]["barrier"]["AVE"] is None
    assert abs(out["mAP"] - CASE["expected"]["mean_ap"]) < 1e-9
    assert abs(out["NDS"] - CASE["expected"]["nd_score"]) < 1e-9
    lib = evaluate_detection(parse_detection_results(CASE["gt"], "g", True), parse_detection_results(CASE["pred"], "p", False))
    assert out["mAP"] == lib.mAP and out["per_class"]["car"]["ATE"] == lib.per_class["car"]["ATE"]


def test_det_table(det_files):
    gt, pred = det_files
    result = runner.invoke(app, ["eval", "det", str(gt), str(pred)])
    assert result.exit_code == 0, result.output
    expected = CASE["expected"]
    assert f"{expected['mean_ap']:.4f}" in result.stdout and f"{expected['nd_score']:.4f}" in result.stdout
    for name in ("car", "construction_vehicle", "traffic_cone", "barrier"):
        assert name in result.stdout
    assert "nan" in result.stdout  # cone attribute error


def test_det_gt_without_scores_and_nan_velocity_literal(tmp_path):
    # GT boxes may omit detection_score; NaN velocities may be JSON NaN or null.
    gt = {"results": {"tok": [dict(_box(velocity=[float("nan"), None]), num_pts=3)]}}
    del gt["results"]["tok"][0]["detection_score"]
    g = tmp_path / "gt.json"
    g.write_text(json.dumps(gt))  # writes a NaN literal
    p = _write(tmp_path / "pred.json", {"meta": {}, "results": {"tok": [_box(detection_score=0.9)]}})
    result = runner.invoke(app, ["eval", "det", str(g), str(p), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["per_class"]["car"]["AP"] == pytest.approx(1.0)
    assert out["per_class"]["car"]["AVE"] == 1.0  # all matched GT velocities unknown


@pytest.mark.parametrize(
    "pred_results, message",
    [
        ("{not json", "malformed JSON"),
        ({"meta": {}}, "missing field 'results'"),
        ({"results": {"tok": [_box(), {k: v for k, v in _box().items() if k != "size"}]}}, 'results["tok"][1]: missing field \'size\''),
        ({"results": {"tok": [_box(detection_name="tram")]}}, 'results["tok"][0].detection_name: unknown class "tram"'),
        ({"results": {"tok": [_box(attribute_name="vehicle.flying")]}}, 'results["tok"][0].attribute_name: unknown attribute'),
        ({"results": {"tok": [_box(), _box(), _box(), _box(detection_score=float("nan"))]}},
         'results["tok"][3].detection_score: must be a finite number'),
        ({"results": {"tok": [_box(translation=[1, 2])]}}, 'results["tok"][0].translation: expected a list of 3 numbers'),
        ({"results": {"tok": [_box(size=[1, 0, 1])]}}, "size: w, l, h must be > 0"),
        ({"results": {"tok": [_box(token="other")]}}, "sample_token: 'other' differs from its key 'tok'"),
        ({"results": {"tok": [_box(detection_score=-0.1)]}}, "detection_score: must be >= 0"),
        ({"results": {"tok": [], "zzz": []}}, "sample 'zzz' is not in the ground truth"),
    ],
)
def test_det_bad_prediction_file(tmp_path, pred_results, message):
    g = _write(tmp_path / "gt.json", {"meta": {}, "results": {"tok": [dict(_box(), num_pts=2)]}})
    p = tmp_path / "pred.json"
    p.write_text(pred_results if isinstance(pred_results, str) else json.dumps(pred_results))
    line = _errors(runner.invoke(app, ["eval", "det", str(g), str(p)]))
    assert message in line
    assert str(p) in line  # names the file


def test_det_missing_file(tmp_path):
    line = _errors(runner.invoke(app, ["eval", "det", str(tmp_path / "nope.json"), str(tmp_path / "p.json")]))
    assert "nope.json: cannot read" in line


def _seg_npz(path: Path, n=3, shape=(6, 5, 7), seed=0, **over):
    rng = np.random.default_rng(seed)
    arrays = {"pred": rng.random((n, *shape)).astype(np.float32), "gt": rng.random((n, *shape)) < 0.4}
    arrays.update(over)
    np.savez(path, **arrays)
    return arrays


def test_seg_json_and_table(tmp_path):
    path = tmp_path / "seg.npz"
    arrays = _seg_npz(path)
    meter = SegmentationMeter()
    meter.update(arrays["pred"], arrays["gt"])
    expected = meter.compute()
    result = runner.invoke(app, ["eval", "seg", str(path), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out == expected and list(out["per_class_IoU"]) == list(MAP_LAYERS)
    table = runner.invoke(app, ["eval", "seg", str(path)])
    assert table.exit_code == 0
    assert "mIoU" in table.stdout and f"{expected['mIoU']:.4f}" in table.stdout and "carpark_area" in table.stdout


def test_seg_bad_inputs(tmp_path):
    path = tmp_path / "shape.npz"
    _seg_npz(path, gt=np.zeros((3, 6, 5, 6), bool))
    line = _errors(runner.invoke(app, ["eval", "seg", str(path)]))
    assert str(path) in line and "does not match pred shape" in line
    path = tmp_path / "missing.npz"
    np.savez(path, pred=np.zeros((1, 6, 2, 2), np.float32))
    assert "missing array 'gt'" in _errors(runner.invoke(app, ["eval", "seg", str(path)]))
    path = tmp_path / "classes.npz"
    _seg_npz(path, shape=(4, 3, 3))
    assert "expected shape (N, 6, H, W)" in _errors(runner.invoke(app, ["eval", "seg", str(path)]))
    path = tmp_path / "text.npz"
    path.write_text("hello")
    assert "not an .npz archive" in _errors(runner.invoke(app, ["eval", "seg", str(path)]))


def test_eval_group_in_help():
    result = runner.invoke(app, ["eval", "--help"])
    assert result.exit_code == 0 and "det" in result.stdout and "seg" in result.stdout


NUSCENES_SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"


@pytest.mark.skipif(not (NUSCENES_SAMPLE / "v1.0-mini").is_dir(), reason="shared/nuscenes-sample not present")
def test_gt_export_then_eval_perfect_predictions(tmp_path):
    out = tmp_path / "gt.json"
    result = runner.invoke(app, ["eval", "gt", str(NUSCENES_SAMPLE), str(out), "--version", "v1.0-mini"])
    assert result.exit_code == 0, result.output
    assert "1 samples, 68 boxes" in result.stdout
    gt = json.loads(out.read_text())
    # The GT itself, scored as predictions, is perfect for every class present within range.
    for boxes in gt["results"].values():
        for b in boxes:
            b["detection_score"] = 0.5
            b["velocity"] = [0.0, 0.0]
    pred = _write(tmp_path / "pred.json", gt)
    out_json = json.loads(runner.invoke(app, ["eval", "det", str(out), str(pred), "--json"]).stdout)
    assert out_json["per_class"]["car"]["AP"] == pytest.approx(1.0, abs=1e-12)
    assert out_json["per_class"]["car"]["ATE"] == 0.0
    assert out_json["per_class"]["trailer"]["AP"] == 0.0  # no trailer in the sample


def test_gt_export_bad_dataroot(tmp_path):
    line = _errors(runner.invoke(app, ["eval", "gt", str(tmp_path), str(tmp_path / "gt.json"), "--version", "v1.0-mini"]))
    assert "no such nuScenes table folder" in line
    assert not (tmp_path / "gt.json").exists()
