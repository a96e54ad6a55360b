"""Evaluate a model on a dataset: the task metric (through `mjpbench.metrics`, the one
implementation used everywhere), the realized input drop per modality, and the share of object
voxels kept (`object_voxels_kept`: non-empty voxels whose centre lies in a ground-truth box for
det, on a map element for seg; 1.0 when no input is pruned; random pruning keeps 1 - r of them)
and of object tokens (`object_tokens_kept`: camera tokens whose frustum meets a ground-truth box
for det or show a map element for seg, `mjpbench.object_tokens`; 1.0 likewise).

Detection predictions are decoded in the LiDAR frame, mapped to each sample's ego frame and
scored with `evaluate_detection` against the samples' own boxes (nuScenes detection_cvpr_2019);
segmentation probabilities stream into a `SegmentationMeter` (BEVFusion's mIoU).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mjpbench.data.classes import ATTRIBUTES, DETECTION_CLASSES
from mjpbench.data.sample import Sample
from mjpbench.metrics.detection.boxes import NO_ATTRIBUTE, DetectionBoxes
from mjpbench.metrics.detection.evidence import DetectionEvidence, evaluate_with_evidence
from mjpbench.metrics.segmentation import SegmentationEvidence, SegmentationMeter
from mjpbench.model.batch import Batch, collate
from mjpbench.model.heads.det_output import default_attribute
from mjpbench.model.mjp_model import MJPModel, MJPOutput
from mjpbench.object_tokens import object_token_mask
from mjpbench.object_voxels import Truth, build_truth, cloud_key, object_voxel_mask


@dataclass
class EvalReport:
    """Metrics (det: mAP, NDS, mATE..mAAE, per_class; seg: mIoU, per_class_IoU) and the realized
    drop fractions averaged over the evaluated samples."""

    task: str
    metrics: dict[str, Any]
    drop: dict[str, float] = field(default_factory=dict)
    samples: int = 0
    # What the metrics were computed from, scene by scene (for bootstrap intervals).
    evidence: DetectionEvidence | SegmentationEvidence | None = None
    # det: the ground truth and the predictions scored, ego frame (diagnostics read them).
    boxes: tuple[DetectionBoxes, DetectionBoxes] | None = None

    @property
    def headline(self) -> float:
        return float(self.metrics["mAP"] if self.task == "det" else self.metrics["mIoU"])


def detections_to_columns(boxes: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor) -> dict[str, np.ndarray]:
    """One sample's decoded detections (LiDAR frame) as the columns `DetectionBoxes` takes."""
    b = boxes.detach().cpu().double().numpy().reshape(-1, 9)
    lab = labels.detach().cpu().numpy().astype(np.int64).reshape(-1)
    attrs = []
    for i in range(len(b)):
        name = default_attribute(DETECTION_CLASSES[int(lab[i])], (float(b[i, 7]), float(b[i, 8])))
        attrs.append(ATTRIBUTES.index(name) if name else NO_ATTRIBUTE)
    return {
        "translation": b[:, :3],
        "size": b[:, 3:6],
        "yaw": b[:, 6],
        "velocity": b[:, 7:9],
        "label": lab,
        "score": scores.detach().cpu().double().numpy().reshape(-1),
        "attribute": np.asarray(attrs, np.int64),
    }


@torch.no_grad()
def evaluate_model(
    model: MJPModel,
    samples: Sequence[Sample],
    ratio: float = 0.0,
    mode: str = "hard",
    selection: str = "topk",
    batch_size: int = 1,
    device: torch.device | str = "cpu",
    on_progress: Callable[[int, int], None] | None = None,
) -> EvalReport:
    """Run `model` over `samples` (eval mode) and score it. The model's mode is restored after."""
    was_training = model.training
    model.eval()
    preset = model.preset
    seg_meter = SegmentationMeter() if model.task == "seg" else None
    det_columns: list[dict[str, np.ndarray]] = []
    drops = {"voxels": 0.0, "points": 0.0, "tokens": 0.0}
    objects_total = objects_kept = tokens_total = tokens_kept = 0
    n = len(samples)
    try:
        for start in range(0, n, batch_size):
            chunk = [samples[i] for i in range(start, min(n, start + batch_size))]
            batch = collate(chunk, preset, with_targets=model.task == "seg").to(device)
            out = model(batch, ratio=ratio, mode=mode, selection=selection)
            for key in drops:
                drops[key] += getattr(out.drop, key) * len(chunk)
            truth = build_truth(chunk, model.cfg.point_range)
            total, kept = _object_voxels(model, batch.points, truth, out)
            objects_total, objects_kept = objects_total + total, objects_kept + kept
            total, kept = _object_tokens(model, batch, [truth[cloud_key(p)] for p in batch.points], out)
            tokens_total, tokens_kept = tokens_total + total, tokens_kept + kept
            pred = model.predict(out)
            if seg_meter is not None:
                seg_meter.update(pred, batch.bev_map > 0.5)
            else:
                det_columns.extend(detections_to_columns(*p) for p in pred)
            if on_progress is not None:
                on_progress(min(n, start + batch_size), n)
    finally:
        model.train(was_training)
    tokens = tuple(s.token for s in samples)
    boxes = None
    if seg_meter is not None:
        metrics = seg_meter.compute()
        evidence: DetectionEvidence | SegmentationEvidence = seg_meter.evidence(tokens)
    else:
        gt = DetectionBoxes.from_sample_boxes(samples)
        pred_boxes = DetectionBoxes.from_per_sample(tokens, det_columns, to_ego=[s.lidar_to_ego for s in samples])
        result, evidence = evaluate_with_evidence(gt, pred_boxes)
        metrics = result.to_dict()
        boxes = (gt, pred_boxes)
    drop = {k: v / max(n, 1) for k, v in drops.items()}
    drop["object_voxels_kept"] = objects_kept / objects_total if objects_total else 1.0
    drop["object_tokens_kept"] = tokens_kept / tokens_total if tokens_total else 1.0
    return EvalReport(task=model.task, metrics=metrics, drop=drop, samples=n, evidence=evidence, boxes=boxes)


def _object_voxels(model: MJPModel, clouds: Sequence[torch.Tensor], truth: dict[str, Truth],
                   out: MJPOutput) -> tuple[int, int]:
    """(object voxels in the batch, how many of them the keep mask kept)."""
    voxel_keep = None if out.keep is None else out.keep.voxels
    cfg = model.cfg
    vital = object_voxel_mask(out.voxels, clouds, truth, model.task, cfg.point_range, cfg.voxel_size)
    total = int(vital.sum())
    if voxel_keep is None:
        return total, total
    return total, int((vital & (voxel_keep > 0.5)).sum())


def _object_tokens(model: MJPModel, batch: Batch, truths: Sequence[Truth], out: MJPOutput) -> tuple[int, int]:
    """(object tokens in the batch, how many of them the keep mask kept)."""
    token_keep = None if out.keep is None else out.keep.tokens
    backbone = model.camera_backbone
    vital = object_token_mask(model.task, truths, batch.intrinsics, batch.img_aug, batch.camera_to_lidar,
                              backbone.token_grid, backbone.patch_size, batch.lidar_to_ego)
    total = int(vital.sum())
    if token_keep is None:
        return total, total
    return total, int((vital & (token_keep.cpu() > 0.5)).sum())
