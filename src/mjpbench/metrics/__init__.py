"""Evaluation metrics that agree with the official evaluations.

* Detection: nuScenes mAP, TP errors and NDS (`evaluate_detection`), equal to the nuScenes devkit.
* Segmentation: BEVFusion's BEV map mIoU (`SegmentationMeter`).
* `io`: the results-JSON and `.npz` formats of `mjpbench eval`, with validation.
* `nuscenes_gt`: ground truth of a nuScenes dataroot in the results format (`mjpbench eval gt`).

Training-time evaluation and sweeps call the same functions as the CLI::

    gt = DetectionBoxes.from_sample_boxes(samples)                      # LiDAR-frame GT
    pred = DetectionBoxes.from_per_sample([s.token for s in samples], decoded_outputs,
                                          to_ego=[s.lidar_to_ego for s in samples],
                                          ego_to_global=[s.ego_to_global for s in samples])
    result = evaluate_detection(gt, pred)                               # result.mAP, result.NDS

    meter = SegmentationMeter()
    for probs, masks in batches:
        meter.update(probs, masks)
    meter.compute()                                                      # {"mIoU", "per_class_IoU"}
"""

from mjpbench.metrics.detection import (
    DETECTION_CVPR_2019,
    DetectionBoxes,
    DetectionConfig,
    DetectionResult,
    evaluate_detection,
)
from mjpbench.metrics.segmentation import SEG_THRESHOLDS, SegmentationMeter

__all__ = [
    "DETECTION_CVPR_2019",
    "SEG_THRESHOLDS",
    "DetectionBoxes",
    "DetectionConfig",
    "DetectionResult",
    "SegmentationMeter",
    "evaluate_detection",
]
