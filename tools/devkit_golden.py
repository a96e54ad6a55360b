"""Golden detection metrics computed by the official nuScenes devkit, for mjpbench's tests.

Runs in a separate environment that has the devkit (it needs numpy < 2, mjpbench itself does
not need the devkit at all):

    python3 -m venv /tmp/devkit-venv
    PIP_CONSTRAINT= /tmp/devkit-venv/bin/pip install "numpy<2" nuscenes-devkit
    /tmp/devkit-venv/bin/python tools/devkit_golden.py            # writes tests/data/devkit_golden.json

Each case is a pair of nuScenes results files (ground truth and predictions) built here: random
scenes and the edge cases the metric's rules are about (empty classes, no predictions, equal
scores, barrier yaw flipped by pi, boxes beyond the class range, zero-point ground truth, NaN
ground-truth velocities, missing attributes, exact threshold distances, several samples whose
order decides ties). The devkit then does what `DetectionEval` does, with its own code:

1. `load_prediction` reads both files (`EvalBoxes.deserialize`, the per-sample box limit);
2. `add_center_dist` sets each box's ego translation from the sample's ego pose;
3. `filter_eval_boxes` applies the class ranges and the zero-point rule;
4. `DetectionEval.evaluate` runs `accumulate`, `calc_ap`, `calc_tp` and the NaN rules, and
   `DetectionMetrics` gives mAP, the mean TP errors and NDS.

No nuScenes database is needed: a stand-in answers the three lookups those functions make (the
sample's LiDAR ego pose, and its annotations for the bike-rack filter, which are empty: results
files carry no bike racks, so mjpbench cannot apply that filter either). Cases in the "global"
frame give translations in world coordinates plus an ego pose, and the file mjpbench reads gets
the devkit-computed `ego_translation`; cases in the "ego" frame have the ego vehicle at the origin.

The output holds, per case, both input files and the devkit's metrics (NaN as null).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

# The devkit is imported inside the functions that run it, so that tests can import the
# prediction recipe below (`perturbed_predictions`) without the devkit installed.

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "tests" / "data" / "devkit_golden.json"
NUSCENES_SAMPLE = REPO.parent / "shared" / "nuscenes-sample"
DETECTION_NAMES = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle",
                   "bicycle", "traffic_cone", "barrier")  # the devkit's DETECTION_NAMES

# Size priors (w, l, h) and attributes per class, close enough to nuScenes to make realistic curves.
SIZES = {
    "car": (1.95, 4.6, 1.7), "truck": (2.5, 6.9, 2.8), "bus": (2.9, 11.0, 3.5), "trailer": (2.9, 12.3, 3.9),
    "construction_vehicle": (2.7, 6.4, 3.2), "pedestrian": (0.67, 0.73, 1.77), "motorcycle": (0.77, 2.1, 1.47),
    "bicycle": (0.6, 1.7, 1.3), "traffic_cone": (0.41, 0.41, 1.07), "barrier": (2.5, 0.5, 0.98),
}
VEHICLE = ("vehicle.moving", "vehicle.parked", "vehicle.stopped")
ATTRS = {
    "car": VEHICLE, "truck": VEHICLE, "bus": VEHICLE, "trailer": VEHICLE, "construction_vehicle": VEHICLE,
    "pedestrian": ("pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"),
    "motorcycle": ("cycle.with_rider", "cycle.without_rider"), "bicycle": ("cycle.with_rider", "cycle.without_rider"),
    "traffic_cone": (), "barrier": (),
}


class _NoDatabase:
    """Stands in for `NuScenes` in `add_center_dist` and `filter_eval_boxes`: one LiDAR ego pose
    per sample, and no annotations (so no bike racks)."""

    def __init__(self, ego_xyz: dict[str, list[float]]):
        self.ego_xyz = ego_xyz

    def get(self, table: str, token: str) -> dict:
        if table == "sample":
            return {"anns": [], "data": {"LIDAR_TOP": token}}
        if table == "sample_data":
            return {"ego_pose_token": token}
        if table == "ego_pose":
            return {"translation": self.ego_xyz.get(token, [0.0, 0.0, 0.0])}
        raise KeyError(table)


def _r(x: float, nd: int = 4) -> float:
    return float(round(float(x), nd))


def quat(yaw: float, tilt: float = 0.0, scale: float = 1.0) -> list[float]:
    """w, x, y, z of a rotation about z by yaw (then a small tilt about x), times `scale`."""
    cz, sz = math.cos(yaw / 2), math.sin(yaw / 2)
    cx, sx = math.cos(tilt / 2), math.sin(tilt / 2)
    # q = qz * qx
    w, x, y, z = cz * cx, cz * sx, sz * sx, sz * cx
    return [_r(scale * v, 6) for v in (w, x, y, z)]


def box(token: str, xyz, size, yaw: float, vel, name: str, attr: str, score: float | None = None,
        num_pts: int | None = None, tilt: float = 0.0, qscale: float = 1.0) -> dict:
    b = {
        "sample_token": token,
        "translation": [_r(v) for v in xyz],
        "size": [_r(v) for v in size],
        "rotation": quat(yaw, tilt, qscale),
        "velocity": [None if (v is None or math.isnan(v)) else _r(v, 3) for v in vel],
        "detection_name": name,
        "attribute_name": attr,
    }
    if score is not None:
        b["detection_score"] = score
    if num_pts is not None:
        b["num_pts"] = int(num_pts)
    return b


def random_case(seed: int, n_samples: int, n_gt: int, n_fp: int, score_decimals: int | None = None,
                global_frame: bool = False, classes: tuple[str, ...] = tuple(DETECTION_NAMES),
                nan_vel_frac: float = 0.05) -> tuple[dict, dict, dict]:
    """A few samples of random GT and noisy detections (copies with errors of several sizes, class
    and attribute mistakes, heading flips) plus false positives."""
    rng = np.random.RandomState(seed)
    gt, pred, ego = {}, {}, {}
    for s in range(n_samples):
        token = f"r{seed}-s{s:02d}"
        origin = rng.uniform(-500, 500, size=3).round(3) * [1, 1, 0] if global_frame else np.zeros(3)
        origin[2] = 0.0  # the devkit notes the ego pose's z is 0
        ego[token] = origin.tolist()
        g_list, p_list = [], []
        for _ in range(n_gt):
            name = classes[rng.randint(len(classes))]
            rel = np.r_[rng.uniform(-60, 60, 2), rng.normal(0, 1)]
            size = np.array(SIZES[name]) * np.exp(rng.normal(0, 0.1, 3))
            yaw = rng.uniform(-math.pi, math.pi)
            vel = [0.0, 0.0] if name in ("traffic_cone", "barrier") else list(rng.normal(0, 3, 2))
            if rng.rand() < nan_vel_frac:
                vel = [math.nan, math.nan]
            attrs = ATTRS[name]
            attr = attrs[rng.randint(len(attrs))] if attrs and rng.rand() > 0.1 else ""
            num_pts = int(rng.randint(0, 60)) if rng.rand() > 0.1 else 0
            g_list.append(box(token, origin + rel, size, yaw, vel, name, attr, num_pts=num_pts,
                              tilt=rng.normal(0, 0.02)))
            if rng.rand() < 0.8:  # a detection of this object
                sigma = [0.05, 0.3, 0.8, 1.6, 3.5][rng.randint(5)]
                p_rel = rel + np.r_[rng.normal(0, sigma, 2), rng.normal(0, 0.2)]
                p_name = name if rng.rand() > 0.1 else classes[rng.randint(len(classes))]
                p_yaw = yaw + rng.normal(0, 0.3) + (math.pi if rng.rand() < 0.1 else 0.0)
                p_vel = list((np.nan_to_num(vel) + rng.normal(0, 1, 2)))
                p_attrs = ATTRS[p_name]
                p_attr = (attr if (attr in p_attrs and rng.rand() < 0.7) else
                          (p_attrs[rng.randint(len(p_attrs))] if p_attrs else ""))
                score = float(np.clip(1.0 / (1.0 + sigma) + rng.normal(0, 0.15), 0.01, 1.0))
                if score_decimals is not None:
                    score = round(score, score_decimals)
                p_list.append(box(token, origin + p_rel, size * np.exp(rng.normal(0, 0.1, 3)), p_yaw, p_vel,
                                  p_name, p_attr, score=score, qscale=float(rng.choice([1.0, 1.0, 2.0]))))
        for _ in range(n_fp):
            name = classes[rng.randint(len(classes))]
            rel = np.r_[rng.uniform(-60, 60, 2), rng.normal(0, 1)]
            attrs = ATTRS[name]
            score = float(rng.uniform(0.01, 0.5))
            if score_decimals is not None:
                score = round(score, score_decimals)
            p_list.append(box(token, origin + rel, np.array(SIZES[name]), rng.uniform(-3, 3), list(rng.normal(0, 2, 2)),
                              name, attrs[rng.randint(len(attrs))] if attrs else "", score=score))
        order = rng.permutation(len(p_list))
        gt[token] = g_list
        pred[token] = [p_list[i] for i in order]
    return gt, pred, ego


def _ego_frame(*tokens: str) -> dict:
    return {t: [0.0, 0.0, 0.0] for t in tokens}


def edge_cases() -> list[tuple[str, str, dict, dict, dict]]:
    """Hand-built cases, each about one rule of the metric."""
    cases = []
    s = (1.9, 4.5, 1.6)
    a = "vehicle.moving"

    # No GT of most classes, predictions of them anyway (all false positives), one car matched.
    gt = {"e1": [box("e1", (10, 0, 0), s, 0.0, (1, 0), "car", a, num_pts=10)]}
    pred = {"e1": [box("e1", (10.2, 0, 0), s, 0.1, (1, 0), "car", a, score=0.9),
                   box("e1", (5, 5, 0), SIZES["truck"], 0.0, (0, 0), "truck", a, score=0.8),
                   box("e1", (8, -5, 0), SIZES["pedestrian"], 0.0, (0, 0), "pedestrian", "pedestrian.moving", score=0.7)]}
    cases.append(("empty_classes", "GT holds only a car; truck/pedestrian predictions have no GT", gt, pred, _ego_frame("e1")))

    # GT of a class with no predictions of it.
    gt = {"e2": [box("e2", (10, 0, 0), s, 0.0, (1, 0), "car", a, num_pts=10),
                 box("e2", (0, 12, 0), SIZES["bus"], 1.0, (0, 2), "bus", "vehicle.moving", num_pts=30)]}
    pred = {"e2": [box("e2", (10.1, 0.1, 0), s, 0.0, (1, 0), "car", a, score=0.6)]}
    cases.append(("class_without_predictions", "bus GT, no bus predictions", gt, pred, _ego_frame("e2")))

    # No predictions at all (every sample listed with an empty list).
    gt = {"e3a": [box("e3a", (10, 0, 0), s, 0.0, (1, 0), "car", a, num_pts=10)],
          "e3b": [box("e3b", (3, 3, 0), SIZES["barrier"], 0.3, (0, 0), "barrier", "", num_pts=4)]}
    pred = {"e3a": [], "e3b": []}
    cases.append(("no_predictions", "every sample has an empty prediction list", gt, pred, _ego_frame("e3a", "e3b")))

    # Equal scores: ties broken by list position (the devkit processes the later box first) and
    # equal distances (two GT at the same distance from one prediction: the first GT wins).
    gt = {"e4": [box("e4", (10, 0, 0), s, 0.0, (1, 0), "car", "vehicle.parked", num_pts=10),
                 box("e4", (12, 0, 0), s, 0.0, (2, 0), "car", "vehicle.moving", num_pts=10),
                 box("e4", (20, 0, 0), s, 0.0, (0, 0), "car", "vehicle.stopped", num_pts=10)]}
    pred = {"e4": [box("e4", (10.3, 0, 0), s, 0.2, (1, 0), "car", "vehicle.parked", score=0.5),
                   box("e4", (12.4, 0, 0), s, 0.1, (2, 0), "car", "vehicle.moving", score=0.5),
                   box("e4", (19.0, 0.5, 0), s, 0.4, (0, 0), "car", "vehicle.moving", score=0.5),
                   box("e4", (30, 0, 0), s, 0.0, (0, 0), "car", "vehicle.moving", score=0.5),
                   # listed last, so processed first: 1 m from both the first and the second GT
                   box("e4", (11, 0, 0), s, 0.0, (1.5, 0), "car", "vehicle.moving", score=0.5)]}
    cases.append(("equal_scores", "all scores equal; one prediction equidistant to two GT", gt, pred, _ego_frame("e4")))

    # Barrier heading flipped by pi: no orientation error (period pi); a car flipped: error pi.
    b = SIZES["barrier"]
    gt = {"e5": [box("e5", (5, 5, 0), b, 0.3, (0, 0), "barrier", "", num_pts=5),
                 box("e5", (8, 5, 0), b, -2.9, (0, 0), "barrier", "", num_pts=5),
                 box("e5", (15, -5, 0), s, 0.5, (3, 0), "car", a, num_pts=20)]}
    pred = {"e5": [box("e5", (5.1, 5, 0), b, 0.3 + math.pi, (0, 0), "barrier", "", score=0.9),
                   box("e5", (8, 5.2, 0), b, -2.9 + math.pi + 0.1, (0, 0), "barrier", "", score=0.8),
                   box("e5", (15, -5.1, 0), s, 0.5 + math.pi, (3, 0), "car", a, score=0.7)]}
    cases.append(("barrier_yaw_flip", "barrier yaw + pi is no error; car yaw + pi is error pi", gt, pred, _ego_frame("e5")))

    # Boxes around each class range: ego_dist < range is kept, equal or beyond is dropped.
    gt_l, pred_l = [], []
    for name, rng_m in (("car", 50), ("pedestrian", 40), ("traffic_cone", 30), ("barrier", 30), ("bicycle", 40)):
        attrs = ATTRS[name]
        for d in (rng_m - 0.5, rng_m - 1e-3, float(rng_m), rng_m + 0.5):
            xy = (d * 0.6, d * 0.8, 0) if name != "car" else (d, 0, 0)
            gt_l.append(box("e6", xy, SIZES[name], 0.0, (0, 0), name, attrs[0] if attrs else "", num_pts=3))
            pred_l.append(box("e6", (xy[0] + 0.05, xy[1], 0), SIZES[name], 0.05, (0, 0), name,
                              attrs[0] if attrs else "", score=_r(0.3 + d / 200)))
        # a prediction inside the range whose GT is outside it: a false positive
        pred_l.append(box("e6", (rng_m * 0.6 - 0.3, rng_m * 0.8 + 0.3, 0), SIZES[name], 0.0, (0, 0), name,
                          attrs[0] if attrs else "", score=0.2))
    cases.append(("class_ranges", "GT and predictions just inside, at and beyond each class range",
                  {"e6": gt_l}, {"e6": pred_l}, _ego_frame("e6")))

    # Zero-point GT is removed (num_pts 0); -1 (unknown) and positive counts are kept. A
    # prediction with num_pts 0 is dropped too (the devkit filters predictions the same way).
    gt = {"e7": [box("e7", (10, 0, 0), s, 0.0, (1, 0), "car", a, num_pts=0),
                 box("e7", (20, 0, 0), s, 0.0, (1, 0), "car", a, num_pts=-1),
                 box("e7", (30, 0, 0), s, 0.0, (1, 0), "car", a, num_pts=7),
                 box("e7", (0, 10, 0), SIZES["pedestrian"], 0.0, (1, 0), "pedestrian", "pedestrian.moving", num_pts=0)]}
    pred = {"e7": [box("e7", (10, 0.1, 0), s, 0.0, (1, 0), "car", a, score=0.9),
                   box("e7", (20, 0.2, 0), s, 0.0, (1, 0), "car", a, score=0.8),
                   box("e7", (30, 0.3, 0), s, 0.0, (1, 0), "car", a, score=0.7, num_pts=0),
                   box("e7", (0, 10.1, 0), SIZES["pedestrian"], 0.0, (1, 0), "pedestrian", "pedestrian.moving", score=0.6)]}
    cases.append(("zero_point_gt", "num_pts 0 removes a box; -1 keeps it", gt, pred, _ego_frame("e7")))

    # NaN GT velocities: ignored in the running mean; a class whose matches all have NaN
    # velocity gets AVE 1 (cummean of all-NaN is ones). Leading NaN makes the first means 0.
    gt = {"e8": [box("e8", (10, 0, 0), s, 0.0, (math.nan, math.nan), "car", a, num_pts=10),
                 box("e8", (15, 0, 0), s, 0.0, (2, 0), "car", a, num_pts=10),
                 box("e8", (20, 0, 0), s, 0.0, (math.nan, math.nan), "car", a, num_pts=10),
                 box("e8", (0, 8, 0), SIZES["pedestrian"], 0.0, (math.nan, math.nan), "pedestrian", "pedestrian.moving", num_pts=3),
                 box("e8", (0, 12, 0), SIZES["pedestrian"], 0.0, (math.nan, math.nan), "pedestrian", "", num_pts=3)]}
    pred = {"e8": [box("e8", (10.2, 0, 0), s, 0.0, (1, 0), "car", a, score=0.9),
                   box("e8", (15.2, 0, 0), s, 0.0, (1, 1), "car", a, score=0.8),
                   box("e8", (20.2, 0, 0), s, 0.0, (0, 0), "car", "vehicle.parked", score=0.7),
                   box("e8", (0, 8.3, 0), SIZES["pedestrian"], 0.0, (1, 0), "pedestrian", "pedestrian.standing", score=0.6),
                   box("e8", (0, 12.3, 0), SIZES["pedestrian"], 0.0, (1, 0), "pedestrian", "pedestrian.moving", score=0.5)]}
    cases.append(("nan_velocity_gt", "NaN GT velocities and a GT without attribute", gt, pred, _ego_frame("e8")))

    # Exact threshold distances: a match needs distance < threshold (0.5 is not < 0.5).
    gt = {"e9": [box("e9", (10, 0, 0), s, 0.0, (0, 0), "car", a, num_pts=5),
                 box("e9", (20, 0, 0), s, 0.0, (0, 0), "car", a, num_pts=5),
                 box("e9", (30, 0, 0), s, 0.0, (0, 0), "car", a, num_pts=5),
                 box("e9", (40, 0, 0), s, 0.0, (0, 0), "car", a, num_pts=5)]}
    pred = {"e9": [box("e9", (10.5, 0, 0), s, 0.0, (0, 0), "car", a, score=0.9),
                   box("e9", (21, 0, 0), s, 0.0, (0, 0), "car", a, score=0.8),
                   box("e9", (32, 0, 0), s, 0.0, (0, 0), "car", a, score=0.7),
                   box("e9", (44, 0, 0), s, 0.0, (0, 0), "car", a, score=0.6)]}
    cases.append(("threshold_boundaries", "center distances exactly 0.5, 1, 2 and 4 m", gt, pred, _ego_frame("e9")))

    # Several samples with equal scores: the order of samples in the results file decides ties,
    # and the prediction file lists samples in another order than the GT file.
    gt = {t: [box(t, (10 + i, 0, 0), s, 0.0, (0, 0), "car", a, num_pts=5)] for i, t in enumerate(("m0", "m1", "m2", "m3"))}
    pred = {}
    for i, t in enumerate(("m2", "m0", "m3", "m1")):
        k = int(t[1])
        pred[t] = [box(t, (10 + k + (0.3 if k % 2 else 3.0), 0, 0), s, 0.0, (0, 0), "car", a, score=0.5),
                   box(t, (10 + k + 0.2, 0.1, 0), s, 0.0, (0, 0), "car", a, score=0.5)]
    cases.append(("tie_order_across_samples", "equal scores across samples listed in a different order",
                  gt, pred, _ego_frame("m0", "m1", "m2", "m3")))

    # Very low recall: the single match lies below min_recall for a class with many GT, so
    # its TP errors are 1 by rule; and GT without detection_score.
    gt = {"e11": [box("e11", (x, 5, 0), SIZES["pedestrian"], 0.0, (0.5, 0), "pedestrian", "pedestrian.moving", num_pts=2)
                  for x in range(1, 21)]}
    pred = {"e11": [box("e11", (1.1, 5, 0), SIZES["pedestrian"], 0.2, (0.5, 0), "pedestrian", "pedestrian.moving", score=0.9),
                    box("e11", (2.1, 5.1, 0), SIZES["pedestrian"], 0.2, (0.5, 0), "pedestrian", "pedestrian.standing", score=0.4)]}
    cases.append(("low_recall", "recall stays at or below min_recall", gt, pred, _ego_frame("e11")))
    return cases


def perturbed_predictions(gt_results: dict) -> dict:
    """Deterministic detections made from ground truth (no random numbers, so a test can rebuild
    them exactly): boxes shifted by up to 1.03 m, resized by up to 4 %, every 9th heading
    flipped by pi, every 6th box missed, every 8th attribute wrong where the class has two or
    more, every 4th box with a false positive 3 m away; scores with ties."""
    out = {}
    for token, boxes in gt_results.items():
        preds = []
        for i, b in enumerate(boxes):
            x, y, z = b["translation"]
            name = b["detection_name"]
            if i % 6 != 5:
                w, qx, qy, qz = b["rotation"]
                rot = [-qz, qy, -qx, w] if i % 9 == 0 else [w, qx, qy, qz]  # q * (0, 0, 0, 1): yaw + pi
                attrs = ATTRS[name]
                attr = b["attribute_name"]
                if i % 8 == 3 and len(attrs) > 1:
                    attr = attrs[(attrs.index(attr) + 1) % len(attrs)] if attr in attrs else attrs[0]
                preds.append({
                    "sample_token": token,
                    "translation": [x + 0.3 * ((i % 7) - 3), y + 0.25 * ((i % 5) - 2), z],
                    "size": [v * (1.0 + 0.02 * ((i % 4) - 1)) for v in b["size"]],
                    "rotation": rot,
                    "velocity": [0.5 * (i % 3), -0.2 * (i % 2)],
                    "detection_name": name,
                    "detection_score": round(0.05 + 0.9 * ((i * 37) % 100) / 100, 1),
                    "attribute_name": attr,
                })
            if i % 4 == 0:
                preds.append({
                    "sample_token": token, "translation": [x + 3.0, y, z], "size": list(b["size"]),
                    "rotation": list(b["rotation"]), "velocity": [0.0, 0.0], "detection_name": name,
                    "detection_score": round(0.02 * (i % 10), 2), "attribute_name": b["attribute_name"],
                })
        out[token] = preds
    return out


def real_sample_metrics(dataroot: Path, tmp: Path) -> dict:
    """The devkit's full pipeline on the real nuScenes sample: `load_gt` from the database,
    `perturbed_predictions` of it as the results file, `add_center_dist` and `filter_eval_boxes`
    with the real `NuScenes` object (bike racks included), then `DetectionEval.evaluate`."""
    from nuscenes import NuScenes
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_gt, load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.detection.evaluate import DetectionEval

    cfg = config_factory("detection_cvpr_2019")
    nusc = NuScenes(version="v1.0-mini", dataroot=str(dataroot), verbose=False)
    gt = load_gt(nusc, "mini_train", DetectionBox)
    gt_results = {t: [b.serialize() for b in gt[t]] for t in gt.sample_tokens}
    path = tmp / "real_pred.json"
    path.write_text(json.dumps({"meta": {}, "results": perturbed_predictions(gt_results)}))
    pred, _ = load_prediction(str(path), cfg.max_boxes_per_sample, DetectionBox)
    gt = filter_eval_boxes(nusc, add_center_dist(nusc, gt), cfg.class_range)
    pred = filter_eval_boxes(nusc, add_center_dist(nusc, pred), cfg.class_range)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gt, pred, False
    return _summary(ev.evaluate()[0])


def _summary(metrics) -> dict:
    ser = metrics.serialize()
    return {
        "label_aps": {c: {str(th): ap for th, ap in d.items()} for c, d in ser["label_aps"].items()},
        "label_tp_errors": {c: dict(d) for c, d in ser["label_tp_errors"].items()},
        "mean_dist_aps": dict(ser["mean_dist_aps"]),
        "mean_ap": ser["mean_ap"],
        "tp_errors": dict(ser["tp_errors"]),
        "nd_score": ser["nd_score"],
    }


def devkit_metrics(gt_res: dict, pred_res: dict, ego: dict, tmp: Path) -> dict:
    """The devkit's metrics for one case (files written to `tmp` and read back by the devkit)."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.detection.evaluate import DetectionEval

    cfg = config_factory("detection_cvpr_2019")
    db = _NoDatabase(ego)
    boxes = {}
    for kind, res in (("gt", gt_res), ("pred", pred_res)):
        # The devkit reads NaN velocities from JSON NaN literals, not null.
        content = {t: [dict(b, velocity=[math.nan if v is None else v for v in b["velocity"]]) for b in bs]
                   for t, bs in res.items()}
        path = tmp / f"{kind}.json"
        path.write_text(json.dumps({"meta": {}, "results": content}))
        eb, _ = load_prediction(str(path), cfg.max_boxes_per_sample, DetectionBox)
        eb = add_center_dist(db, eb)
        if any(len(v) for v in eb.boxes.values()):  # filter_eval_boxes needs at least one box
            eb = filter_eval_boxes(db, eb, cfg.class_range)
        boxes[kind] = eb
    ev = DetectionEval.__new__(DetectionEval)  # the evaluation step only, without the database
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, boxes["gt"], boxes["pred"], False
    return _summary(ev.evaluate()[0])


def _nan_to_null(obj):
    if isinstance(obj, dict):
        return {k: _nan_to_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_null(v) for v in obj]
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj


def with_ego_translation(res: dict, ego: dict) -> dict:
    """Results whose boxes carry the ego translation the devkit's `add_center_dist` computes."""
    out = {}
    for t, bs in res.items():
        e = ego[t]
        out[t] = [dict(b, ego_translation=[b["translation"][i] - e[i] for i in range(3)]) for b in bs]
    return out


def build_cases() -> list[dict]:
    cases = []
    for name, desc, gt, pred, ego in edge_cases():
        cases.append({"name": name, "description": desc, "gt": gt, "pred": pred, "ego": ego})
    for seed, n_s, n_gt, n_fp, dec, glob in (
        (1, 3, 25, 10, None, False),
        (2, 4, 40, 30, 2, False),      # scores rounded to 2 decimals: many ties
        (3, 5, 30, 20, None, True),    # world-frame translations, ego poses away from the origin
        (4, 6, 40, 40, 1, False),      # scores rounded to 1 decimal
        (5, 8, 35, 25, None, False),
    ):
        gt, pred, ego = random_case(seed, n_s, n_gt, n_fp, dec, glob)
        cases.append({"name": f"random_{seed}", "description": f"{n_s} samples x {n_gt} GT, {n_fp} extra FPs, "
                      f"scores {'rounded to %d decimals' % dec if dec else 'continuous'}, "
                      f"{'world' if glob else 'ego'} frame", "gt": gt, "pred": pred, "ego": ego})
    # Only cones and barriers (the classes with NaN TP rules), many ties.
    gt, pred, ego = random_case(6, 3, 30, 10, 1, False, classes=("traffic_cone", "barrier"))
    cases.append({"name": "random_cones_barriers", "description": "only traffic cones and barriers",
                  "gt": gt, "pred": pred, "ego": ego})
    return cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    out_cases = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in build_cases():
            expected = devkit_metrics(case["gt"], case["pred"], case["ego"], Path(tmp))
            world = any(any(v) for v in case["ego"].values())
            gt = with_ego_translation(case["gt"], case["ego"]) if world else case["gt"]
            pred = with_ego_translation(case["pred"], case["ego"]) if world else case["pred"]
            out_cases.append({
                "name": case["name"],
                "description": case["description"],
                "gt": {"meta": {}, "results": gt},
                "pred": {"meta": {"use_lidar": True}, "results": pred},
                "expected": _nan_to_null(expected),
            })
        if (NUSCENES_SAMPLE / "v1.0-mini").is_dir():
            # Inputs are not stored (the sample's licence keeps its data out of the repository):
            # the test rebuilds GT from the tables and the predictions with perturbed_predictions.
            out_cases.append({
                "name": "real_nuscenes_sample",
                "description": "shared/nuscenes-sample through the devkit's load_gt / add_center_dist / "
                               "filter_eval_boxes with the real database; predictions from perturbed_predictions",
                "expected": _nan_to_null(real_sample_metrics(NUSCENES_SAMPLE, Path(tmp))),
            })
        else:
            print(f"{NUSCENES_SAMPLE} not found: real-sample case skipped")
    from importlib.metadata import version

    doc = {
        "generator": "tools/devkit_golden.py",
        "devkit": {"package": "nuscenes-devkit", "version": version("nuscenes-devkit"),
                   "numpy": np.__version__, "python": sys.version.split()[0]},
        "config": "detection_cvpr_2019",
        "cases": out_cases,
    }
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False)
    tmp_out = args.out.with_suffix(".json.tmp")
    tmp_out.write_text(text)
    os.replace(tmp_out, args.out)
    print(f"wrote {args.out} ({len(text) / 1e6:.2f} MB, {len(out_cases)} cases)")


if __name__ == "__main__":
    main()
