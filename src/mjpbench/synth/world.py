"""The procedural world of one sample: a road layout, annotated objects and unannotated clutter.

Everything is built in the ego frame (x forward, y left, ground z = 0, the ego vehicle at the
origin heading +x) from one seeded generator, so a (seed, index) pair always yields the same
world. The world is a list of upright boxes ("parts") with a colour, a LiDAR reflectivity and a
texture; an annotated object is one annotation box holding one or more parts (a car is an
undercarriage, a bonnet, a body, a glass cabin and two light bars), so LiDAR points on the parts
fall inside the annotation. Every vehicle has a front unlike its back (lights, bonnet, cab,
windscreen, drawbar or boom), as real ones do: orientation is observable, not a coin toss.

Clutter is what input pruning should learn to drop: building facades, trees and hedges, street
lights, traffic-light and sign poles, far static masses beyond the LiDAR range, and the sky.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjpbench.data.classes import DETECTION_CLASSES
from mjpbench.errors import InputError
from mjpbench.synth import appearance as look
from mjpbench.synth.layout import Layout, Road, random_layout
from mjpbench.synth.raycast import BoxSet

# nuScenes mean box sizes (w, l, h) per detection class (train-split statistics, as in the
# mmdetection3d / CenterPoint anchor priors).
SIZE_PRIORS: dict[str, tuple[float, float, float]] = {
    "car": (1.95, 4.62, 1.73),
    "truck": (2.51, 6.93, 2.84),
    "construction_vehicle": (2.85, 6.37, 3.19),
    "bus": (2.94, 10.5, 3.47),
    "trailer": (2.90, 12.29, 3.87),
    "barrier": (2.53, 0.50, 0.98),
    "motorcycle": (0.77, 2.11, 1.47),
    "bicycle": (0.60, 1.70, 1.28),
    "pedestrian": (0.67, 0.73, 1.77),
    "traffic_cone": (0.41, 0.41, 1.07),
}

# Mean number of free-standing objects per sample (Poisson), roughly nuScenes' class frequencies
# (cars most, then pedestrians, barriers, cones, trucks); a construction zone adds barriers,
# cones, workers and sometimes a construction vehicle on top.
CLASS_MEANS: dict[str, float] = {
    "car": 26.0,
    "pedestrian": 15.0,
    "barrier": 3.0,
    "traffic_cone": 3.0,
    "truck": 3.5,
    "trailer": 0.8,
    "bus": 0.8,
    "construction_vehicle": 0.4,
    "motorcycle": 1.0,
    "bicycle": 1.5,
}

ATTRIBUTE_WEIGHTS: dict[str, dict[str, float]] = {
    "car": {"vehicle.moving": 0.4, "vehicle.parked": 0.45, "vehicle.stopped": 0.15},
    "truck": {"vehicle.moving": 0.3, "vehicle.parked": 0.5, "vehicle.stopped": 0.2},
    "bus": {"vehicle.moving": 0.5, "vehicle.parked": 0.2, "vehicle.stopped": 0.3},
    "trailer": {"vehicle.moving": 0.2, "vehicle.parked": 0.7, "vehicle.stopped": 0.1},
    "construction_vehicle": {"vehicle.moving": 0.1, "vehicle.parked": 0.8, "vehicle.stopped": 0.1},
    "pedestrian": {"pedestrian.moving": 0.6, "pedestrian.standing": 0.35, "pedestrian.sitting_lying_down": 0.05},
    "motorcycle": {"cycle.with_rider": 0.5, "cycle.without_rider": 0.5},
    "bicycle": {"cycle.with_rider": 0.4, "cycle.without_rider": 0.6},
}

SPEED_RANGE: dict[str, tuple[float, float]] = {
    "car": (3.0, 13.0),
    "truck": (3.0, 10.0),
    "bus": (3.0, 10.0),
    "trailer": (3.0, 9.0),
    "construction_vehicle": (1.0, 4.0),
    "pedestrian": (0.7, 1.7),
    "motorcycle": (4.0, 12.0),
    "bicycle": (2.0, 6.0),
}

# Vehicle bodies stop this far short of both ends of their box; the light bars fill the slabs.
LIGHT_DEPTH = 0.04
# Share of pedestrians (construction workers aside) carrying a backpack.
BACKPACK_SHARE = 0.4

# Objects are placed within this square around the ego (the map raster covers +-51.2 m).
OBJECT_EXTENT = 62.0
CLUTTER_EXTENT = 110.0
FAR_RANGE = (85.0, 260.0)

# The ego vehicle (Renault Zoe of the nuScenes rig) as two occluders in the ego frame: the roof
# under the LiDAR and the lower body. The LiDAR gets returns from both (`mjpbench.synth.near_sensor`);
# cameras do not see them (they sit on the roof). The roof top is where the real sample's roof
# returns lie (ego z 1.50, 0.34 m below the sensor), and its footprint (ego x 0.35..1.45, 1.4 m
# wide) is fitted so each low ring's share of points within 1 m matches the real sample's (rings
# 0-7: 82, 71, 60, 52, 47, 26, 12, 4 %; synthetic about 85, 75, 67, 60, 42, 23, 12, 4 %).
EGO_ROOF = ((0.90, 0.0, 1.22), (0.55, 0.70, 0.28))  # centre, half extents
EGO_BODY = ((1.15, 0.0, 0.55), (2.05, 0.87, 0.35))
# No annotated object centre within this distance of the ego (the real sample: nearest 11 m).
EGO_CLEARANCE = 10.5


@dataclass
class Annotation:
    """One annotated object in the ego frame: gravity centre, size (w, l, h), yaw, velocity."""

    name: str
    center: np.ndarray
    size: np.ndarray
    yaw: float
    velocity: np.ndarray
    attribute: str


@dataclass
class World:
    """Boxes to render with their looks; `part_object[k]` is the annotation a part belongs to
    (-1 for clutter), `is_ego[k]` marks the ego vehicle's own body (invisible to cameras)."""

    layout: Layout
    parts: BoxSet
    part_color: np.ndarray  # (K, 3) in 0..1
    part_reflectivity: np.ndarray  # (K,)
    part_texture: np.ndarray  # (K,) appearance.PLAIN / FACADE / FOLIAGE
    part_object: np.ndarray  # (K,)
    is_ego: np.ndarray  # (K,) bool
    annotations: list[Annotation]
    sun: np.ndarray  # (3,) unit vector towards the sun


class _Builder:
    """Accumulates parts and annotations and keeps a coarse occupancy list for overlap checks."""

    def __init__(self, rng: np.random.Generator, layout: Layout) -> None:
        self.rng = rng
        self.layout = layout
        self.centers: list[tuple[float, float, float]] = []
        self.halves: list[tuple[float, float, float]] = []
        self.yaws: list[float] = []
        self.colors: list[tuple[float, float, float]] = []
        self.refl: list[float] = []
        self.texture: list[int] = []
        self.owner: list[int] = []
        self.ego: list[bool] = []
        self.annotations: list[Annotation] = []
        # Occupied discs (x, y, radius) on the ground: objects, trunks, poles, the ego vehicle.
        self.discs: list[tuple[float, float, float]] = [(1.0, 0.0, EGO_CLEARANCE)]
        self.building_rects: list[tuple[float, float, float, float, float]] = []
        # Set while placing construction-zone workers: they wear high-visibility vests.
        self.worker = False

    # ---- low level --------------------------------------------------------------------------

    def part(
        self,
        center: np.ndarray,
        half: tuple[float, float, float],
        yaw: float,
        color,
        refl: float,
        texture: int = look.PLAIN,
        owner: int = -1,
        ego: bool = False,
    ) -> None:
        jitter = self.rng.normal(0.0, 0.03, 3)
        self.centers.append(tuple(float(v) for v in center))
        self.halves.append(tuple(float(v) for v in half))
        self.yaws.append(float(yaw))
        self.colors.append(tuple(np.clip(np.asarray(color, dtype=float) + jitter, 0.0, 1.0)))
        self.refl.append(float(refl))
        self.texture.append(texture)
        self.owner.append(owner)
        self.ego.append(ego)

    def local_part(
        self, origin: np.ndarray, yaw: float, offset: tuple[float, float, float], half, color, refl, owner=-1, texture=look.PLAIN
    ) -> None:
        """A part placed at `offset` (x along the object's length, y across, z up) from a ground point."""
        c, s = np.cos(yaw), np.sin(yaw)
        center = np.array([origin[0] + c * offset[0] - s * offset[1], origin[1] + s * offset[0] + c * offset[1], offset[2]])
        self.part(center, half, yaw, color, refl, texture, owner)

    def _overlaps(self, xy: np.ndarray, radius: float) -> bool:
        discs = np.asarray(self.discs)
        return bool(np.any((discs[:, 0] - xy[0]) ** 2 + (discs[:, 1] - xy[1]) ** 2 < (discs[:, 2] + radius) ** 2))

    def free(self, xy: np.ndarray, radius: float) -> bool:
        """Whether an object may stand at `xy`: inside the object area and clear of others."""
        return not np.any(np.abs(xy) > OBJECT_EXTENT) and not self._overlaps(xy, radius)

    def clear(self, xy: np.ndarray, radius: float) -> bool:
        """Whether clutter may stand at `xy`: free of objects, or outside the object area."""
        return bool(np.any(np.abs(xy) > OBJECT_EXTENT + radius)) or not self._overlaps(xy, radius)

    def occupy(self, xy: np.ndarray, radius: float) -> None:
        self.discs.append((float(xy[0]), float(xy[1]), float(radius)))

    # ---- annotated objects ------------------------------------------------------------------

    def size_of(self, name: str) -> np.ndarray:
        w, l, h = SIZE_PRIORS[name]
        return np.array([w, l, h]) * np.clip(self.rng.normal(1.0, 0.06, 3), 0.8, 1.2)

    def add_object(self, name: str, xy: np.ndarray, yaw: float, size: np.ndarray, attribute: str, speed: float) -> bool:
        """Place the object if its footprint is free; build its parts. Returns whether placed."""
        w, l, h = size
        # Discs approximate the footprint: several along the length for long vehicles.
        n_discs = max(1, int(np.ceil(l / max(w, 0.5))))
        offsets = (np.arange(n_discs) + 0.5) / n_discs * l - l / 2
        axis = np.array([np.cos(yaw), np.sin(yaw)])
        radius = 0.5 * np.hypot(w, l / n_discs) * 0.95
        discs = [xy + o * axis for o in offsets]
        if not all(self.free(p, radius) for p in discs):
            return False
        for p in discs:
            self.occupy(p, radius)
        index = len(self.annotations)
        velocity = speed * axis
        self.annotations.append(
            Annotation(name, np.array([xy[0], xy[1], h / 2]), np.array(size), float(yaw), velocity, attribute)
        )
        self._object_parts(name, index, np.asarray(xy), float(yaw), size, attribute)
        return True

    @staticmethod
    def _lights(part, l: float, w: float, h: float, z: float, headlights: bool) -> None:
        """Light bars filling the LIGHT_DEPTH slab at each end: retro-reflective red at the back,
        white at the front (a trailer has none at its front, where the drawbar is)."""
        half = (LIGHT_DEPTH / 2, 0.40 * w, 0.05 * h)
        part((-l / 2 + LIGHT_DEPTH / 2, 0.0, z), half, look.TAIL_LIGHT, 70.0)
        if headlights:
            part((l / 2 - LIGHT_DEPTH / 2, 0.0, z), half, look.HEAD_LIGHT, 90.0)

    @staticmethod
    def _construction_vehicle_parts(part, l: float, w: float, h: float) -> None:
        """An excavator, shaped unlike a truck: tracks, a yellow upper body over the rear two
        thirds, a cab to one side, a narrow boom rising at the front and a bucket on the ground."""
        part((-0.10 * l, 0.0, 0.125 * h), (0.35 * l, 0.48 * w, 0.125 * h), look.TYRE, 6.0)
        part((-0.15 * l, 0.0, 0.425 * h), (0.30 * l, 0.45 * w, 0.175 * h), look.MACHINE_YELLOW, 30.0)
        part((0.0, 0.2 * w, 0.80 * h), (0.12 * l, 0.22 * w, 0.20 * h), look.GLASS, 6.0)
        part((0.30 * l, 0.0, 0.70 * h), (0.12 * l, 0.12 * w, 0.25 * h), look.MACHINE_YELLOW, 30.0)
        part((0.47 * l, 0.0, 0.15 * h), (0.03 * l, 0.40 * w, 0.15 * h), look.METAL, 25.0)

    def _object_parts(self, name: str, owner: int, xy: np.ndarray, yaw: float, size: np.ndarray, attribute: str) -> None:
        rng = self.rng
        w, l, h = (float(v) for v in size)
        part = lambda off, half, color, refl, tex=look.PLAIN: self.local_part(xy, yaw, off, half, color, refl, owner, tex)  # noqa: E731
        if name == "construction_vehicle":
            self._construction_vehicle_parts(part, l, w, h)
        elif name in ("car", "truck", "bus", "trailer"):
            paint = look.CAR_PAINT[rng.integers(len(look.CAR_PAINT))]
            refl = float(rng.uniform(10, 28))
            under = 0.18 * h if name == "car" else 0.22 * h
            # Every body stops LIGHT_DEPTH short of both ends of its box; the ends carry the lights
            # (white at the front, red at the back), so camera and LiDAR intensity tell front from
            # back, as on real vehicles.
            half_body = l / 2 - LIGHT_DEPTH
            part((0.0, 0.0, under / 2), (0.42 * l, 0.46 * w, under / 2), look.TYRE, 4.0)
            if name == "car":
                # A low bonnet in front of a higher body, the cabin behind the middle.
                hood_top, body_top, hood_start = 0.48 * h, 0.60 * h, 0.22 * l
                front = (half_body - hood_start) / 2
                part((hood_start + front, 0.0, (under + hood_top) / 2), (front, w / 2, (hood_top - under) / 2), paint, refl)
                back = (hood_start + half_body) / 2
                part((hood_start - back, 0.0, (under + body_top) / 2), (back, w / 2, (body_top - under) / 2), paint, refl)
                part((-0.12 * l, 0.0, (body_top + h) / 2), (0.25 * l, 0.46 * w, (h - body_top) / 2), look.GLASS, 6.0)
                lights_z = 0.40 * h
            elif name == "bus":
                part((0.0, 0.0, (under + h) / 2), (half_body, w / 2, (h - under) / 2), paint, refl, look.FACADE)
                # The windscreen covers the front's upper half.
                part((l / 2 - LIGHT_DEPTH / 2, 0.0, 0.70 * h), (LIGHT_DEPTH / 2, 0.46 * w, 0.25 * h), look.GLASS, 6.0)
                lights_z = 0.32 * h
            elif name == "trailer":
                part((-0.05 * l, 0.0, (0.3 * h + h) / 2), (half_body - 0.05 * l, w / 2, 0.35 * h), (0.78, 0.78, 0.74), refl)
                # The drawbar reaches forward from under the box's front.
                part((0.44 * l, 0.0, 0.2 * h), (0.06 * l, 0.08 * w, 0.04 * h), look.METAL, 25.0)
                lights_z = 0.33 * h
            else:  # truck: the cab in front, the cargo box behind it
                cab_len = 0.25 * l
                part((half_body - cab_len / 2, 0.0, (under + 0.85 * h) / 2), (cab_len / 2, w / 2, (0.85 * h - under) / 2), paint, refl)
                cargo = (half_body * 2 - cab_len) / 2
                part((-half_body + cargo, 0.0, (under + h) / 2), (cargo, w / 2, (h - under) / 2), (0.80, 0.80, 0.78), refl)
                lights_z = 0.35 * h
            self._lights(part, l, w, h, lights_z, headlights=name != "trailer")
        elif name == "pedestrian":
            clothes = look.CLOTHES[rng.integers(len(look.CLOTHES))]
            worker = self.worker
            top = look.HIGH_VIS if worker else look.CLOTHES[rng.integers(len(look.CLOTHES))]
            part((0.0, 0.0, 0.24 * h), (0.3 * l, 0.33 * w, 0.24 * h), clothes, 10.0)
            part((0.0, 0.0, 0.67 * h), (0.35 * l, 0.5 * w, 0.19 * h), top, 60.0 if worker else 14.0)
            part((0.0, 0.0, 0.93 * h), (0.2 * l, 0.2 * w, 0.07 * h), look.SKIN, 12.0)
            if not worker and rng.random() < BACKPACK_SHARE:  # on the back: a cue to the facing
                part((-0.42 * l, 0.0, 0.67 * h), (0.07 * l, 0.35 * w, 0.12 * h), look.BACKPACK, 8.0)
        elif name in ("bicycle", "motorcycle"):
            frame = (0.15, 0.15, 0.15) if name == "bicycle" else tuple(look.CAR_PAINT[rng.integers(len(look.CAR_PAINT))])
            rider = attribute == "cycle.with_rider"
            frame_top = 0.62 * h if rider else h
            part((0.0, 0.0, frame_top / 2), (l / 2, 0.3 * w, frame_top / 2), frame, 18.0)
            if rider:
                clothes = look.CLOTHES[rng.integers(len(look.CLOTHES))]
                part((-0.1 * l, 0.0, (frame_top + h) / 2 - 0.05 * h), (0.18 * l, 0.5 * w, (h - frame_top) / 2 + 0.05 * h), clothes, 12.0)
        elif name == "barrier":
            color = (0.85, 0.84, 0.80) if rng.random() < 0.6 else (0.85, 0.25, 0.10)
            part((0.0, 0.0, h / 2), (l / 2, w / 2, h / 2), color, float(rng.uniform(60, 110)))
        elif name == "traffic_cone":
            part((0.0, 0.0, 0.04 * h), (l / 2, w / 2, 0.04 * h), (0.1, 0.1, 0.1), 8.0)
            part((0.0, 0.0, 0.54 * h), (0.25 * l, 0.25 * w, 0.46 * h), (0.95, 0.40, 0.05), float(rng.uniform(100, 150)))


def _lane(road: Road, direction: int, lane: int) -> tuple[float, float]:
    """(d, heading offset) of the centre of `lane` (0 = innermost) for traffic towards +s (+1) or -s (-1)."""
    d = -direction * (lane + 0.5) * road.lane_width
    return d, 0.0 if direction > 0 else np.pi


def _random_s(rng: np.random.Generator, road: Road, lo: float = -70.0, hi: float = 70.0) -> float:
    lo, hi = max(lo, road.s_range[0]), min(hi, road.s_range[1])
    return float(rng.uniform(lo, hi))


def _pick_attribute(rng: np.random.Generator, name: str) -> str:
    weights = ATTRIBUTE_WEIGHTS.get(name)
    if not weights:
        return ""
    keys = list(weights)
    p = np.array([weights[k] for k in keys])
    return str(keys[rng.choice(len(keys), p=p / p.sum())])


def _place_free_object(b: _Builder, name: str, attempts: int = 25) -> None:
    """Try to place one object of class `name` with a random attribute where the class belongs."""
    rng, layout = b.rng, b.layout
    attribute = _pick_attribute(rng, name)
    size = b.size_of(name)
    w, l, _ = size
    for _ in range(attempts):
        road = layout.roads[rng.integers(len(layout.roads))]
        speed = 0.0
        yaw_noise = float(rng.normal(0.0, 0.03))
        if name in ("car", "truck", "bus", "trailer", "construction_vehicle"):
            direction = int(rng.choice([-1, 1]))
            if attribute == "vehicle.parked":
                if layout.carparks and rng.random() < 0.4:
                    rect = layout.carparks[rng.integers(len(layout.carparks))]
                    c, s = np.cos(rect.yaw), np.sin(rect.yaw)
                    along = (np.floor(rng.uniform(-0.5, 0.5) * rect.length / 2.6) + 0.5) * 2.6
                    across = float(rng.choice([-1.0, 1.0])) * (rect.width / 2 - l / 2 - 0.5)
                    xy = np.array(rect.center) + along * np.array([c, s]) + across * np.array([-s, c])
                    yaw = rect.yaw + np.pi / 2 + (np.pi if across > 0 else 0.0)
                    if b.add_object(name, xy, yaw + yaw_noise, size, attribute, 0.0):
                        return
                    continue
                side_d = road.travel_half_width + 1.2 if road.parking_lane else road.half_width - w / 2 - 0.25
                d = -direction * side_d
                heading_offset = 0.0 if direction > 0 else np.pi
            else:
                lane = int(rng.integers(road.lanes_per_direction))
                d, heading_offset = _lane(road, direction, lane)
                if attribute == "vehicle.moving":
                    speed = float(rng.uniform(*SPEED_RANGE[name]))
            s = _random_s(rng, road)
            if attribute == "vehicle.stopped" and layout.junctions and rng.random() < 0.6:
                s = _queue_position(rng, layout, road, direction, l)
                if s is None:
                    continue
            xy, heading = road.pose(s, d + float(rng.normal(0.0, 0.15)))
            yaw = heading + heading_offset + yaw_noise
        elif name == "pedestrian":
            if attribute == "pedestrian.moving" and layout.junctions and rng.random() < 0.25:
                xy, yaw = _on_crossing(rng, layout)
            else:
                side = float(rng.choice([-1.0, 1.0]))
                d = side * (road.half_width + float(rng.uniform(0.5, max(road.sidewalk_width - 0.5, 0.6))))
                xy, heading = road.pose(_random_s(rng, road), d)
                yaw = heading + float(rng.choice([0.0, np.pi])) + float(rng.normal(0.0, 0.2))
                if attribute != "pedestrian.moving":
                    yaw = float(rng.uniform(-np.pi, np.pi))
            if attribute == "pedestrian.moving":
                speed = float(rng.uniform(*SPEED_RANGE[name]))
        elif name in ("bicycle", "motorcycle"):
            direction = int(rng.choice([-1, 1]))
            if attribute == "cycle.with_rider":
                d = -direction * (road.travel_half_width - 0.9)
                xy, heading = road.pose(_random_s(rng, road), d)
                yaw = heading + (0.0 if direction > 0 else np.pi) + yaw_noise
                speed = float(rng.uniform(*SPEED_RANGE[name]))
            else:
                d = -direction * (road.half_width + 0.6)
                xy, heading = road.pose(_random_s(rng, road), d)
                yaw = heading + np.pi / 2 + float(rng.normal(0.0, 0.2))
        elif name == "barrier":
            side = float(rng.choice([-1.0, 1.0]))
            xy, heading = road.pose(_random_s(rng, road), side * (road.half_width + 0.3))
            yaw = heading + np.pi / 2 + yaw_noise  # the long side (w) runs along the road edge
        else:  # traffic_cone
            side = float(rng.choice([-1.0, 1.0]))
            xy, heading = road.pose(_random_s(rng, road), side * (road.half_width - float(rng.uniform(0.3, 1.5))))
            yaw = float(rng.uniform(-np.pi, np.pi))
        if b.add_object(name, xy, yaw, size, attribute, speed):
            return


def _queue_position(rng: np.random.Generator, layout: Layout, road: Road, direction: int, length: float) -> float | None:
    """s of a vehicle waiting behind the stop line of the junction arm it approaches."""
    road_index = layout.roads.index(road)
    for j in layout.junctions:
        if road_index not in (j.a, j.b):
            continue
        s_j = j.s_a if road_index == j.a else j.s_b
        other = layout.roads[j.b if road_index == j.a else j.a]
        gap = other.half_width + 1.0 + 4.0 + 1.5
        # Traffic towards +s waits on the -s arm and vice versa.
        s = s_j - direction * (gap + length / 2 + float(rng.integers(0, 3)) * (length + 2.0))
        if road.s_range[0] <= s <= road.s_range[1]:
            return s
    return None


def _on_crossing(rng: np.random.Generator, layout: Layout) -> tuple[np.ndarray, float]:
    j = layout.junctions[rng.integers(len(layout.junctions))]
    here = j.a if rng.random() < 0.5 else j.b
    road, other = layout.roads[here], layout.roads[j.b if here == j.a else j.a]
    s_j = j.s_a if here == j.a else j.s_b
    side = float(rng.choice([-1.0, 1.0]))
    if not road.s_range[0] <= s_j + side * 5.0 <= road.s_range[1]:
        side = -side
    s = s_j + side * (other.half_width + 1.0 + float(rng.uniform(0.8, 3.2)))
    xy, heading = road.pose(s, float(rng.uniform(-road.half_width, road.half_width)))
    return xy, heading + float(rng.choice([-1.0, 1.0])) * np.pi / 2 + float(rng.normal(0.0, 0.1))


def _construction_zone(b: _Builder) -> None:
    """A closed outer lane: a row of barriers, a cone taper at both ends, workers and maybe a
    construction vehicle inside."""
    rng, layout = b.rng, b.layout
    road = layout.roads[rng.integers(len(layout.roads))]
    direction = int(rng.choice([-1, 1]))
    s0 = _random_s(rng, road, -40.0, 25.0)
    length = float(rng.uniform(15.0, 35.0))
    inner = road.travel_half_width - road.lane_width  # inner edge of the closed outer lane
    lane_mid = (inner + road.half_width) / 2
    spacing = float(rng.uniform(2.6, 3.2))
    for s in np.arange(s0, s0 + length, spacing):
        xy, heading = road.pose(float(s), -direction * (inner + 0.35))
        size = b.size_of("barrier")
        b.add_object("barrier", xy, heading + np.pi / 2 + float(rng.normal(0, 0.03)), size, "", 0.0)
    for end, sign in ((s0, -1.0), (s0 + length, 1.0)):
        for k in range(int(rng.integers(3, 6))):
            frac = k / 4.0
            xy, _ = road.pose(end + sign * (1.5 + 2.0 * k), -direction * (inner + 0.3 + frac * (road.half_width - inner - 0.6)))
            b.add_object("traffic_cone", xy, float(rng.uniform(-np.pi, np.pi)), b.size_of("traffic_cone"), "", 0.0)
    b.worker = True
    for _ in range(int(rng.integers(1, 5))):
        xy, _ = road.pose(float(rng.uniform(s0 + 1, s0 + length - 1)), -direction * (lane_mid + float(rng.normal(0, 0.5))))
        b.add_object("pedestrian", xy, float(rng.uniform(-np.pi, np.pi)), b.size_of("pedestrian"), "pedestrian.standing", 0.0)
    b.worker = False
    if rng.random() < 0.5:
        size = b.size_of("construction_vehicle")
        xy, heading = road.pose(s0 + length / 2, -direction * lane_mid)
        yaw = heading + (0.0 if direction > 0 else np.pi)
        b.add_object("construction_vehicle", xy, yaw, size, "vehicle.parked", 0.0)


def _buildings(b: _Builder) -> None:
    """Facades along both sides of every road, set back behind the walkway, off any road."""
    rng, layout = b.rng, b.layout
    candidates = []
    for road in layout.roads:
        for side in (-1.0, 1.0):
            s = max(-CLUTTER_EXTENT, road.s_range[0]) + float(rng.uniform(0, 10))
            s_end = min(CLUTTER_EXTENT, road.s_range[1])
            open_side = rng.random() < 0.15  # a park or open lot: no buildings on this side
            while s < s_end and not open_side:
                length = float(rng.uniform(8.0, 28.0))
                depth = float(rng.uniform(8.0, 25.0))
                height = float(rng.choice([rng.uniform(4.0, 12.0), rng.uniform(12.0, 35.0)], p=[0.6, 0.4]))
                setback = float(rng.uniform(0.3, 5.0))
                d = side * (road.half_width + road.sidewalk_width + setback + depth / 2)
                xy, heading = road.pose(s + length / 2, d)
                if np.hypot(*xy) < CLUTTER_EXTENT:
                    candidates.append((xy, heading, length, depth, height))
                s += length + (float(rng.uniform(15, 30)) if rng.random() < 0.12 else float(rng.uniform(0.5, 6.0)))
    if not candidates:
        return
    probes = []
    for xy, heading, length, depth, _ in candidates:
        c, s = np.cos(heading), np.sin(heading)
        for a, w in ((0, 0), (1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1)):
            probes.append(xy + a * length / 2 * np.array([c, s]) + w * depth / 2 * np.array([-s, c]))
    layers = b.layout.layers(np.array(probes)).any(axis=0).reshape(len(candidates), -1)
    for (xy, heading, length, depth, height), on_map in zip(candidates, layers):
        if on_map.any():
            continue
        color = look.BUILDING[rng.integers(len(look.BUILDING))]
        b.part(np.array([xy[0], xy[1], height / 2]), (length / 2, depth / 2, height / 2), heading, color, float(rng.uniform(12, 35)), look.FACADE)
        b.building_rects.append((float(xy[0]), float(xy[1]), heading, length, depth))


def _in_building(b: _Builder, xy: np.ndarray, margin: float) -> bool:
    for x, y, yaw, length, depth in b.building_rects:
        rel = xy - np.array([x, y])
        c, s = np.cos(yaw), np.sin(yaw)
        if abs(rel[0] * c + rel[1] * s) < length / 2 + margin and abs(-rel[0] * s + rel[1] * c) < depth / 2 + margin:
            return True
    return False


def _tree(b: _Builder, xy: np.ndarray, canopy_half: float) -> None:
    rng = b.rng
    # The canopy starts above the tallest pedestrian box (1.77 m x 1.2), so no clutter falls
    # inside an annotation standing under a tree.
    trunk_h = float(rng.uniform(2.7, 3.8))
    canopy_h = float(rng.uniform(2.5, 5.0))
    b.part(np.array([xy[0], xy[1], trunk_h / 2]), (0.15, 0.15, trunk_h / 2), float(rng.uniform(0, np.pi)), look.BARK, 10.0)
    green = look.FOLIAGE_GREEN[rng.integers(len(look.FOLIAGE_GREEN))]
    b.part(
        np.array([xy[0], xy[1], trunk_h - 0.3 + canopy_h / 2]),
        (canopy_half, canopy_half * float(rng.uniform(0.8, 1.0)), canopy_h / 2),
        float(rng.uniform(0, np.pi)),
        green,
        float(rng.uniform(6, 14)),
        look.FOLIAGE,
    )
    b.occupy(xy, 0.3)


def _vegetation_and_poles(b: _Builder) -> None:
    rng, layout = b.rng, b.layout
    for road in layout.roads:
        for side in (-1.0, 1.0):
            s_lo, s_hi = max(-90.0, road.s_range[0]), min(90.0, road.s_range[1])
            if rng.random() < 0.6:  # tree-lined walkway
                for s in np.arange(s_lo + float(rng.uniform(0, 8)), s_hi, float(rng.uniform(7.0, 14.0))):
                    xy, _ = road.pose(float(s), side * (road.half_width + road.sidewalk_width - 0.5))
                    on_map = layout.layers(xy[None])[[0, 1, 3, 4], 0].any()  # not on a road or crossing
                    if not on_map and b.clear(xy, 0.4):
                        _tree(b, xy, float(np.clip(rng.uniform(1.2, 2.5), 0.6, max(road.sidewalk_width - 0.5, 0.6))))
            if rng.random() < 0.75:  # street lights at the curb, arm over the road
                height = float(rng.uniform(7.0, 9.0))
                for s in np.arange(s_lo + float(rng.uniform(0, 20)), s_hi, float(rng.uniform(25.0, 35.0))):
                    xy, heading = road.pose(float(s), side * (road.half_width + 0.4))
                    if layout.layers(xy[None])[[0, 1], 0].any() or not b.clear(xy, 0.3):
                        continue
                    b.part(np.array([xy[0], xy[1], height / 2]), (0.1, 0.1, height / 2), heading, look.METAL, 25.0)
                    arm, _ = road.pose(float(s), side * (road.half_width + 0.4 - 1.0))
                    b.part(np.array([arm[0], arm[1], height - 0.1]), (0.1, 1.0, 0.08), heading, look.METAL, 25.0)
                    b.occupy(xy, 0.2)
            for _ in range(int(rng.poisson(1.5))):  # sign posts with retro-reflective plates
                xy, heading = road.pose(_random_s(rng, road, s_lo, s_hi), side * (road.half_width + 0.3))
                if layout.layers(xy[None])[[0, 1], 0].any() or not b.clear(xy, 0.3):
                    continue
                b.part(np.array([xy[0], xy[1], 1.2]), (0.04, 0.04, 1.2), heading, look.METAL, 25.0)
                b.part(np.array([xy[0], xy[1], 2.6]), (0.03, 0.35, 0.35), heading, (0.85, 0.85, 0.9), 200.0)
                b.occupy(xy, 0.2)
    for j in layout.junctions:  # traffic lights at the four corners
        ra, rb = layout.roads[j.a], layout.roads[j.b]
        for sa in (-1.0, 1.0):
            for sb in (-1.0, 1.0):
                centre, heading = ra.pose(j.s_a + sa * (rb.half_width + 0.6), sb * (ra.half_width + 0.6))
                if layout.layers(centre[None])[[0, 1], 0].any() or not b.clear(centre, 0.3):
                    continue
                b.part(np.array([centre[0], centre[1], 2.5]), (0.12, 0.12, 2.5), heading, look.METAL, 25.0)
                b.part(np.array([centre[0], centre[1], 5.4]), (0.18, 0.18, 0.5), heading, (0.1, 0.1, 0.1), 30.0)
                b.occupy(centre, 0.3)
    # Trees and bushes scattered over open ground (terrain, not road, walkway or building).
    for _ in range(int(rng.integers(10, 30))):
        xy = rng.uniform(-80.0, 80.0, 2)
        if layout.layers(xy[None])[:, 0].any() or _in_building(b, xy, 2.0):
            continue
        if not b.clear(xy, 2.5):
            continue
        if rng.random() < 0.6:
            _tree(b, xy, float(rng.uniform(1.5, 2.2)))  # canopy within the 2.5 m clearance
        else:
            size = rng.uniform(0.8, 3.0, 2)
            h = float(rng.uniform(0.6, 1.6))
            green = look.FOLIAGE_GREEN[rng.integers(len(look.FOLIAGE_GREEN))]
            b.part(np.array([xy[0], xy[1], h / 2]), (size[0], size[1], h / 2), float(rng.uniform(0, np.pi)), green, 9.0, look.FOLIAGE)
            b.occupy(xy, float(size.max()))


def _far_masses(b: _Builder) -> None:
    """Distant blocks and hills beyond the LiDAR's range: cameras see them, the LiDAR never does."""
    rng = b.rng
    for _ in range(int(rng.integers(12, 25))):
        distance = float(rng.uniform(*FAR_RANGE))
        azimuth = float(rng.uniform(-np.pi, np.pi))
        xy = distance * np.array([np.cos(azimuth), np.sin(azimuth)])
        height = float(rng.uniform(8.0, 60.0))
        half = (float(rng.uniform(10, 40)), float(rng.uniform(10, 40)), height / 2)
        color = look.FAR_HAZE[rng.integers(len(look.FAR_HAZE))]
        b.part(np.array([xy[0], xy[1], height / 2]), half, float(rng.uniform(0, np.pi)), color, 20.0, look.FACADE)


def build_world(seed: int, index: int) -> World:
    """The world of sample `index` of the synthetic set `seed` (pure function of the two)."""
    for field_name, value in (("seed", seed), ("index", index)):
        if int(value) != value or value < 0:
            raise InputError(f"{field_name}: must be a non-negative integer, got {value!r}")
    rng = np.random.default_rng([int(seed), int(index), 0x5EED])
    layout = random_layout(rng)
    b = _Builder(rng, layout)
    # The ego vehicle first, so every later part index is stable.
    b.part(np.array(EGO_BODY[0]), EGO_BODY[1], 0.0, (0.5, 0.5, 0.5), 0.0, ego=True)
    b.part(np.array(EGO_ROOF[0]), EGO_ROOF[1], 0.0, (0.5, 0.5, 0.5), 0.0, ego=True)
    if rng.random() < 0.45:
        _construction_zone(b)
    names = [name for name in DETECTION_CLASSES for _ in range(int(rng.poisson(CLASS_MEANS[name])))]
    for i in rng.permutation(len(names)):
        _place_free_object(b, names[i])
    _buildings(b)
    _vegetation_and_poles(b)
    _far_masses(b)
    azimuth, elevation = float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.5, 1.2))
    sun = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    parts = BoxSet(center=np.array(b.centers), half=np.array(b.halves), yaw=np.array(b.yaws))
    return World(
        layout=layout,
        parts=parts,
        part_color=np.array(b.colors),
        part_reflectivity=np.array(b.refl),
        part_texture=np.array(b.texture, dtype=np.int8),
        part_object=np.array(b.owner, dtype=np.int64),
        is_ego=np.array(b.ego, dtype=bool),
        annotations=b.annotations,
        sun=sun,
    )
