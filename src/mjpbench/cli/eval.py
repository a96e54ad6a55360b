"""`mjpbench eval ...`: detection (nuScenes mAP / NDS) and map segmentation (mIoU) metrics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.table import Table

from mjpbench.cli import app
from mjpbench.cli.progress import output_console, print_table
from mjpbench.errors import InputError
from mjpbench.metrics import evaluate_detection
from mjpbench.metrics.detection.boxes import DetectionBoxes
from mjpbench.metrics.detection.config import TP_METRIC_SHORT, TP_METRICS
from mjpbench.fileio import atomic_write_text, json_ready
from mjpbench.metrics.io import evaluate_segmentation_npz
from mjpbench.metrics.nuscenes_gt import nuscenes_gt_results

eval_app = typer.Typer(help="Evaluate detection results (nuScenes mAP/NDS) or map segmentation (mIoU).", no_args_is_help=True)
app.add_typer(eval_app, name="eval")

_UNITS = {"ATE": "m", "ASE": "1-IoU", "AOE": "rad", "AVE": "m/s", "AAE": "1-acc"}


def _fmt(value: float, digits: int = 4) -> str:
    return "nan" if math.isnan(value) else f"{value:.{digits}f}"


@eval_app.command("det")
def det_cli(
    gt: Path = typer.Argument(..., help="Ground truth in the nuScenes detection-results JSON format."),
    pred: Path = typer.Argument(..., help="Predictions in the nuScenes detection-results JSON format."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object (NaN as null)."),
) -> None:
    """nuScenes detection metrics (devkit `detection_cvpr_2019`): mAP, TP errors, NDS, per class."""
    gt_boxes = DetectionBoxes.from_results_json(gt, is_gt=True)
    pred_boxes = DetectionBoxes.from_results_json(pred, is_gt=False)
    try:
        result = evaluate_detection(gt_boxes, pred_boxes).to_dict()
    except InputError as err:  # sample sets or box counts that do not fit: name the file
        raise InputError(f"{pred}: {err}") from None
    if as_json:
        typer.echo(json.dumps(json_ready(result)))
        return
    console = output_console(highlight=True)
    summary = Table(title="nuScenes detection", caption="config detection_cvpr_2019; no bike-rack filter")
    for key in ("mAP", "NDS", *("m" + TP_METRIC_SHORT[m] for m in TP_METRICS)):
        summary.add_column(key, justify="right")
    summary.add_row(*(_fmt(result[k]) for k in ("mAP", "NDS", *("m" + TP_METRIC_SHORT[m] for m in TP_METRICS))))
    print_table(console, summary)
    units = ", ".join(f"{k} in {v}" for k, v in _UNITS.items())
    per_class = Table(title="per class", caption=units)
    per_class.add_column("class", no_wrap=True)
    per_class.add_column("AP", justify="right")
    for metric in TP_METRICS:
        per_class.add_column(TP_METRIC_SHORT[metric], justify="right")
    for name, row in result["per_class"].items():
        per_class.add_row(name, _fmt(row["AP"]), *(_fmt(row[TP_METRIC_SHORT[m]]) for m in TP_METRICS))
    print_table(console, per_class)


@eval_app.command("seg")
def seg_cli(
    pred: Path = typer.Argument(..., help=".npz with 'pred' (N, 6, H, W) probabilities and 'gt' (N, 6, H, W) booleans."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """BEVFusion map-segmentation IoU: best over thresholds 0.35..0.65 per class, mean over classes."""
    result = evaluate_segmentation_npz(pred)
    if as_json:
        typer.echo(json.dumps(json_ready(result)))
        return
    table = Table(title="BEV map segmentation", caption="IoU: best over thresholds 0.35..0.65")
    table.add_column("class", no_wrap=True)
    table.add_column("IoU", justify="right")
    for name, value in result["per_class_IoU"].items():
        table.add_row(name, _fmt(value))
    table.add_row("[bold]mIoU[/bold]", f"[bold]{_fmt(result['mIoU'])}[/bold]")
    print_table(output_console(highlight=True), table)


@eval_app.command("gt")
def gt_cli(
    dataroot: Path = typer.Argument(..., help="nuScenes dataroot (real or synthetic, v1.0 table layout)."),
    out: Path = typer.Argument(..., help="Where to write the GT.JSON for `mjpbench eval det`."),
    version: str = typer.Option("v1.0-trainval", "--version", help="Table folder under the dataroot."),
) -> None:
    """Write the ground truth of a nuScenes dataroot in the detection-results format (as the devkit's load_gt)."""
    results = nuscenes_gt_results(dataroot, version)
    atomic_write_text(out, json.dumps(results))
    n_boxes = sum(len(v) for v in results["results"].values())
    typer.echo(f"wrote {out}: {len(results['results'])} samples, {n_boxes} boxes")
