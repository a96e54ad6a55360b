"""Evaluation metrics that agree with the official evaluations.

* Detection: nuScenes mAP, TP errors and NDS (`evaluate_detection`), equal to the nuScenes devkit.
* Segmentation: BEVFusion's BEV map mIoU (`SegmentationMeter`).
* `io`: the results-JSON and `.npz` formats of `mjpbench eval`, with validation.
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
