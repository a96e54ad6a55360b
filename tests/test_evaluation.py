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


def test_object_voxels_kept_counts_the_kept_share_of_in_box_voxels(tmp_path):
    """The content-awareness figure: 1.0 unpruned, 1.0 for the oracle when r leaves room for every
    object voxel, and the exact kept share of an arbitrary mask."""
    from _model_fixtures import TINY, synthetic_sample

    from mjpbench.evaluation import evaluate_model
    from mjpbench.methods import input_refs as refs
    from mjpbench.model.mjp_model import KeepMasks, MJPModel
    from mjpbench.object_voxels import build_truth, object_voxel_mask

    torch.manual_seed(0)
    model = MJPModel(TINY, "det").eval()
    samples = [synthetic_sample(0), synthetic_sample(1)]
    unpruned = evaluate_model(model, samples, mode="off")
    assert unpruned.drop["object_voxels_kept"] == 1.0
    # the report carries the boxes it scored: every ground-truth box of both samples, in their samples
    gt, pred = unpruned.boxes
    assert len(gt.label) == sum(len(s.boxes.names) for s in samples) and gt.sample_tokens == pred.sample_tokens
    model.keep_policy = refs.OracleKeep(model, build_truth(samples, model.cfg.point_range), margin=0.0)
    assert evaluate_model(model, samples, ratio=0.3, mode="hard").drop["object_voxels_kept"] == 1.0

    # A hand-made policy that keeps every other voxel: the figure is the kept share of the vital ones.
    batch = collate(samples[:1], TINY, with_targets=False)
    voxels = model.voxelize(batch)
    vital = object_voxel_mask(voxels, batch.points, build_truth(samples, model.cfg.point_range), "det",
                              model.cfg.point_range, model.cfg.voxel_size)
    alternate = torch.arange(len(voxels)) % 2 == 0
    n_tok = model.camera_backbone.num_tokens
    model.keep_policy = lambda b, v, r: KeepMasks(voxels=alternate, tokens=torch.ones(1, 6, n_tok, dtype=torch.bool))
    got = evaluate_model(model, samples[:1], ratio=0.5, mode="hard").drop["object_voxels_kept"]
    assert int(vital.sum()) > 0
    assert got == int((vital & alternate).sum()) / int(vital.sum())
