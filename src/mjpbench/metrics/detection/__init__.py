"""nuScenes detection evaluation (mAP, TP errors, NDS), equal to the official devkit.

Files follow the devkit's split: `config` (settings), `boxes` (data), `utils` (per-pair errors),
`algo` (filtering, matching, curves, AP, TP), `evaluate` (the public entry point).
"""

from mjpbench.metrics.detection.boxes import DetectionBoxes
from mjpbench.metrics.detection.config import DETECTION_CVPR_2019, DetectionConfig
from mjpbench.metrics.detection.evaluate import DetectionResult, evaluate_detection

__all__ = ["DETECTION_CVPR_2019", "DetectionBoxes", "DetectionConfig", "DetectionResult", "evaluate_detection"]
