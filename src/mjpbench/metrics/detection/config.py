"""Detection evaluation settings (the nuScenes devkit's `DetectionConfig`), validated on creation.

`DETECTION_CVPR_2019` is the devkit's `detection_cvpr_2019.json`, the configuration every
published nuScenes mAP / NDS uses. The class order of `class_range` is the devkit's, and it is the
order in which per-class results are averaged and reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from mjpbench.data.classes import CLASS_RANGE, DETECTION_CLASSES
from mjpbench.errors import InputError

# The devkit's DETECTION_NAMES order (constants.py), used for reporting and averaging.
DEVKIT_CLASS_ORDER: tuple[str, ...] = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)

# The devkit's TP_METRICS order and the short names of the mean errors in reports.
TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
TP_METRIC_SHORT: dict[str, str] = {
    "trans_err": "ATE",
    "scale_err": "ASE",
    "orient_err": "AOE",
    "vel_err": "AVE",
    "attr_err": "AAE",
}

# TP errors that are undefined for a class and therefore NaN (DetectionEval.evaluate): cones have
# no attributes, no velocity and no heading; barriers have no attributes and no velocity.
UNDEFINED_TP_METRICS: dict[str, frozenset[str]] = {
    "traffic_cone": frozenset({"attr_err", "vel_err", "orient_err"}),
    "barrier": frozenset({"attr_err", "vel_err"}),
}


@dataclass(frozen=True)
class DetectionConfig:
    """How detections are filtered, matched and scored.

    Attributes:
        class_range: evaluation radius in metres per class (ego distance in the xy plane); its key
            order is the reporting order.
        dist_ths: center-distance thresholds (m) for matching; AP is averaged over them.
        dist_th_tp: the threshold whose matches give the TP errors; must be one of `dist_ths`.
        min_recall, min_precision: operating points below which AP and TP errors ignore the curve.
        max_boxes_per_sample: more predictions than this in one sample is an input error.
        mean_ap_weight: weight of mAP in NDS (the five TP scores have weight 1 each).
    """

    class_range: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType({name: CLASS_RANGE[name] for name in DEVKIT_CLASS_ORDER})
    )
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5.0

    def __post_init__(self) -> None:
        if set(self.class_range) != set(DETECTION_CLASSES):
            raise InputError(
                f"class_range: must name exactly the classes {sorted(DETECTION_CLASSES)}, got {sorted(self.class_range)}"
            )
        for name, rng in self.class_range.items():
            if not rng > 0:
                raise InputError(f"class_range.{name}: must be > 0, got {rng}")
        object.__setattr__(self, "class_range", MappingProxyType(dict(self.class_range)))
        object.__setattr__(self, "dist_ths", tuple(float(t) for t in self.dist_ths))
        if not self.dist_ths or any(not t > 0 for t in self.dist_ths):
            raise InputError(f"dist_ths: must be a non-empty list of positive distances, got {self.dist_ths}")
        if self.dist_th_tp not in self.dist_ths:
            raise InputError(f"dist_th_tp: {self.dist_th_tp} must be one of dist_ths {self.dist_ths}")
        if not 0 <= self.min_recall <= 1:
            raise InputError(f"min_recall: must lie in [0, 1], got {self.min_recall}")
        if not 0 <= self.min_precision < 1:
            raise InputError(f"min_precision: must lie in [0, 1), got {self.min_precision}")
        if self.max_boxes_per_sample < 1:
            raise InputError(f"max_boxes_per_sample: must be >= 1, got {self.max_boxes_per_sample}")
        if self.mean_ap_weight < 0:
            raise InputError(f"mean_ap_weight: must be >= 0, got {self.mean_ap_weight}")

    @property
    def class_names(self) -> tuple[str, ...]:
        """Classes in reporting order."""
        return tuple(self.class_range)


DETECTION_CVPR_2019 = DetectionConfig()
