"""The detection evaluation chain end to end: head targets → decode → ego frame → nuScenes metrics.

Predictions that encode the ground truth exactly must score close to perfect; what is lost is only
what the BEV grid cannot represent (two objects in one cell) — so a broken frame, unit or class
mapping anywhere in the chain shows up as a collapse of mAP."""

import pytest
import torch

from mjpbench.data.dataset import SceneDataset
from mjpbench.evaluation import detections_to_columns
from mjpbench.metrics.detection.boxes import DetectionBoxes
from mjpbench.metrics.detection.evaluate import evaluate_detection
from mjpbench.model.batch import collate
from mjpbench.model.heads.centerpoint import CenterPointHead, GridSpec
from mjpbench.presets import SMALL
from test_heads import _perfect_preds


def test_perfect_predictions_score_near_perfect(tmp_path):
    samples = [SceneDataset.synthetic(SMALL, 0, "val", 3, cache_dir=tmp_path)[i] for i in range(3)]
    grid = GridSpec.from_range(SMALL.model.point_range, SMALL.model.bev_size)
    head = CenterPointHead(8, grid)
    columns = []
    for sample in samples:
        batch = collate([sample], SMALL)
        preds = _perfect_preds(batch.gt_boxes[0], batch.gt_labels[0], grid)
        columns.extend(detections_to_columns(*p) for p in head.decode(preds))
    gt = DetectionBoxes.from_sample_boxes(samples)
    pred = DetectionBoxes.from_per_sample([s.token for s in samples], columns, to_ego=[s.lidar_to_ego for s in samples])
    result = evaluate_detection(gt, pred).to_dict()
    assert result["mAP"] > 0.45  # 0.52 on these three samples (0.83 on ten): rare classes dominate a small mean
    matched = [c for c, v in result["per_class"].items() if v["AP"] > 0]
    assert len(matched) >= 5
    for c in matched:  # where boxes matched, they matched exactly
        assert result["per_class"][c]["ATE"] < 0.05 and result["per_class"][c]["ASE"] < 0.05
    # A shifted frame must destroy it: the same predictions moved by 3 m score far lower.
    for c in columns:
        c["translation"] = c["translation"] + torch.tensor([3.0, 0.0, 0.0]).numpy()
    shifted = DetectionBoxes.from_per_sample([s.token for s in samples], columns, to_ego=[s.lidar_to_ego for s in samples])
    assert evaluate_detection(gt, shifted).to_dict()["mAP"] < result["mAP"] / 2
