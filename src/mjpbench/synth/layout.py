"""Road layouts of the synthetic world and the two things read off them: map layers and ground paint.

A layout is a few roads (straight or circular-arc centre lines) around the ego vehicle, plus the
junctions where two straight roads meet, car parks and an optional construction zone. Every query
is analytic and vectorised over (N, 2) points in the ego frame (x forward, y left, ground z = 0), so
the same functions produce the stored BEV raster (cell centres) and the camera/LiDAR ground texture
(ray hit points), and the two can never disagree.

Traffic is right-hand: on a road, traffic moving towards +s uses the lanes at d < 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjpbench.data.classes import MAP_LAYERS

# Ground materials: index into the colour / reflectivity tables of `mjpbench.synth.appearance`.
TERRAIN, ASPHALT, SIDEWALK, CARPARK, PAINT_WHITE, PAINT_YELLOW = range(6)
PAINT_MATERIALS = (PAINT_WHITE, PAINT_YELLOW)

# Raster half-thickness of divider lines: a 0.2 m raster must show a thin line at least one cell wide.
DIVIDER_RASTER_HALF_WIDTH = 0.15
LANE_PAINT_HALF_WIDTH = 0.09
PARKING_LANE_WIDTH = 2.4
CROSSWALK_LENGTH = 4.0
STOP_LINE_DEPTH = 0.45


@dataclass(frozen=True)
class Road:
    """One road: centre line (straight, or a circular arc when `radius` is finite) and cross-section.

    Road coordinates: s runs along the centre line from the reference point `start`, d is the signed
    lateral offset (positive to the left of the +s direction).
    """

    start: tuple[float, float]
    heading: float  # direction of +s at s = 0 (radians, ego frame)
    lanes_per_direction: int
    lane_width: float
    sidewalk_width: float
    parking_lane: bool = False
    radius: float = np.inf  # signed: > 0 curves left, < 0 curves right
    s_range: tuple[float, float] = (-np.inf, np.inf)

    @property
    def travel_half_width(self) -> float:
        return self.lanes_per_direction * self.lane_width

    @property
    def half_width(self) -> float:
        """Curb-to-centre distance: travel lanes plus the parking lane if there is one."""
        return self.travel_half_width + (PARKING_LANE_WIDTH if self.parking_lane else 0.0)

    @property
    def is_arc(self) -> bool:
        return bool(np.isfinite(self.radius))

    def _arc_centre(self) -> np.ndarray:
        normal = np.array([-np.sin(self.heading), np.cos(self.heading)])
        return np.asarray(self.start) + self.radius * normal

    def coords(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) road coordinates of (N, 2) ego-frame points."""
        p = np.asarray(xy, dtype=np.float64)
        return self.coords_xy(np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]))

    def coords_xy(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`coords` for separate x and y arrays (contiguous components are much faster)."""
        if not self.is_arc:
            c, s = float(np.cos(self.heading)), float(np.sin(self.heading))
            rx, ry = x - self.start[0], y - self.start[1]
            return rx * c + ry * s, ry * c - rx * s
        cx, cy = (float(v) for v in self._arc_centre())
        rx, ry = x - cx, y - cy
        rho = np.hypot(rx, ry)
        a0 = float(np.arctan2(self.start[1] - cy, self.start[0] - cx))
        delta = np.mod(np.arctan2(ry, rx) - (a0 - np.pi), 2 * np.pi) - np.pi
        return self.radius * delta, np.sign(self.radius) * (abs(self.radius) - rho)

    def pose(self, s: float, d: float) -> tuple[np.ndarray, float]:
        """Ego-frame point at road coordinates (s, d) and the road's heading (+s direction) there."""
        if not self.is_arc:
            heading = self.heading
            base = np.asarray(self.start) + s * np.array([np.cos(heading), np.sin(heading)])
        else:
            centre = self._arc_centre()
            a0 = np.arctan2(self.start[1] - centre[1], self.start[0] - centre[0])
            angle = a0 + s / self.radius
            base = centre + abs(self.radius) * np.array([np.cos(angle), np.sin(angle)])
            heading = self.heading + s / self.radius
        normal = np.array([-np.sin(heading), np.cos(heading)])
        return base + d * normal, float(heading)

    def in_range(self, s: np.ndarray) -> np.ndarray:
        return (s >= self.s_range[0]) & (s <= self.s_range[1])


@dataclass(frozen=True)
class Junction:
    """Where straight roads `a` and `b` (indices into Layout.roads) cross; s_a / s_b locate it."""

    a: int
    b: int
    s_a: float
    s_b: float


@dataclass(frozen=True)
class Rect:
    """An oriented rectangle on the ground (car parks, construction zones)."""

    center: tuple[float, float]
    yaw: float
    length: float  # along yaw
    width: float

    def local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(along, across) coordinates of points in the rectangle's frame."""
        c, s = float(np.cos(self.yaw)), float(np.sin(self.yaw))
        rx, ry = x - self.center[0], y - self.center[1]
        return rx * c + ry * s, ry * c - rx * s

    def contains_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        along, across = self.local(x, y)
        return (np.abs(along) <= self.length / 2) & (np.abs(across) <= self.width / 2)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        p = np.asarray(xy, dtype=np.float64)
        return self.contains_xy(p[:, 0], p[:, 1])


@dataclass(frozen=True)
class Layout:
    """The road network of one sample. `kind` is "straight", "curve", "intersection" or "t_junction"."""

    kind: str
    roads: tuple[Road, ...]
    junctions: tuple[Junction, ...] = ()
    carparks: tuple[Rect, ...] = ()
    ego_lane_offset: float = 0.0  # d of the ego vehicle on roads[0] (it sits at s = 0)

    # ----- per-point queries -------------------------------------------------------------------

    @staticmethod
    def _split(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(xy, dtype=np.float64)
        return np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])

    def _road_coords(self, x: np.ndarray, y: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        out = []
        for road in self.roads:
            s, d = road.coords_xy(x, y)
            out.append((s, d, road.in_range(s)))
        return out

    def _junction_mask(self, coords: list, n: int) -> np.ndarray:
        inside = np.zeros(n, dtype=bool)
        for j in self.junctions:
            ra, rb = self.roads[j.a], self.roads[j.b]
            inside |= (np.abs(coords[j.a][1]) < ra.half_width) & (np.abs(coords[j.b][1]) < rb.half_width)
        return inside

    def _crossings(self, coords: list, n: int) -> tuple[np.ndarray, np.ndarray, list]:
        """Masks of zebra crossings and stop lines, and per crossing (road index, s0, s1, side)."""
        crossing = np.zeros(n, dtype=bool)
        stop = np.zeros(n, dtype=bool)
        bands = []
        for j in self.junctions:
            for here, other, s_j in ((j.a, j.b, j.s_a), (j.b, j.a, j.s_b)):
                road, other_road = self.roads[here], self.roads[other]
                s, d, ok = coords[here]
                gap = other_road.half_width + 1.0
                for side in (1.0, -1.0):
                    s0 = s_j + side * gap
                    s1 = s_j + side * (gap + CROSSWALK_LENGTH)
                    lo, hi = min(s0, s1), max(s0, s1)
                    if not (road.s_range[0] <= (lo + hi) / 2 <= road.s_range[1]):
                        continue
                    on_road = ok & (np.abs(d) < road.half_width)
                    crossing |= on_road & (s >= lo) & (s <= hi)
                    bands.append((here, lo, hi, side))
                    # Traffic approaching the junction from this arm drives on the d > 0 half when
                    # the arm lies at +s (it moves towards -s), on the d < 0 half otherwise.
                    t0 = s_j + side * (gap + CROSSWALK_LENGTH + 0.5)
                    t1 = t0 + side * STOP_LINE_DEPTH
                    lane_half = (d * side > 0) & (np.abs(d) < road.travel_half_width)
                    stop |= ok & lane_half & (s >= min(t0, t1)) & (s <= max(t0, t1))
        return crossing, stop, bands

    def layers(self, xy: np.ndarray) -> np.ndarray:
        """(len(MAP_LAYERS), N) bool map layers at (N, 2) ego-frame ground points."""
        return self.layers_xy(*self._split(xy))

    def layers_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """`layers` for separate contiguous x and y arrays."""
        return self._layers(x, y, self._road_coords(x, y))

    def _layers(self, x: np.ndarray, y: np.ndarray, coords: list) -> np.ndarray:
        n = len(x)
        drivable = np.zeros(n, dtype=bool)
        walk_band = np.zeros(n, dtype=bool)
        divider = np.zeros(n, dtype=bool)
        for road, (s, d, ok) in zip(self.roads, coords):
            ad = np.abs(d)
            drivable |= ok & (ad < road.half_width)
            walk_band |= ok & (ad >= road.half_width) & (ad < road.half_width + road.sidewalk_width)
            lines = np.arange(road.lanes_per_direction) * road.lane_width  # 0 = road divider
            near_line = (np.abs(ad[:, None] - lines[None, :]) < DIVIDER_RASTER_HALF_WIDTH).any(axis=1)
            divider |= ok & near_line
        carpark = np.zeros(n, dtype=bool)
        for rect in self.carparks:
            carpark |= rect.contains_xy(x, y)
        drivable |= carpark
        junction = self._junction_mask(coords, n)
        crossing, stop, _ = self._crossings(coords, n)
        divider &= ~junction & ~crossing & ~carpark
        walkway = walk_band & ~drivable
        by_name = {
            "drivable_area": drivable,
            "ped_crossing": crossing,
            "walkway": walkway,
            "stop_line": stop,
            "carpark_area": carpark,
            "divider": divider,
        }
        return np.stack([by_name[name] for name in MAP_LAYERS])

    def ground_material(self, xy: np.ndarray) -> np.ndarray:
        """(N,) ground material id (TERRAIN, ASPHALT, ... PAINT_YELLOW) with painted markings."""
        x, y = self._split(xy)
        n = len(x)
        coords = self._road_coords(x, y)
        layers = self._layers(x, y, coords)
        get = dict(zip(MAP_LAYERS, layers))
        material = np.full(n, TERRAIN, dtype=np.int8)
        material[get["walkway"]] = SIDEWALK
        material[get["drivable_area"]] = ASPHALT
        material[get["carpark_area"]] = CARPARK
        junction = self._junction_mask(coords, n)
        crossing, stop, bands = self._crossings(coords, n)
        white = np.zeros(n, dtype=bool)
        yellow = np.zeros(n, dtype=bool)
        for road, (s, d, ok) in zip(self.roads, coords):
            ad = np.abs(d)
            markable = ok & ~junction & ~crossing & ~get["carpark_area"] & (ad < road.half_width)
            # Double yellow centre line.
            yellow |= markable & (np.abs(ad - 0.15) < 0.06)
            # Dashed white lane dividers: 3 m paint, 6 m gap.
            dash = np.mod(s, 9.0) < 3.0
            for k in range(1, road.lanes_per_direction):
                white |= markable & dash & (np.abs(ad - k * road.lane_width) < LANE_PAINT_HALF_WIDTH)
            # Solid edge line between the travel lanes and the parking lane / curb.
            edge = road.travel_half_width if road.parking_lane else road.half_width - 0.3
            white |= markable & (np.abs(ad - edge) < LANE_PAINT_HALF_WIDTH)
        # Zebra stripes run along the road: 0.5 m paint, 0.5 m gap across it.
        for road_index, lo, hi, _side in bands:
            s, d, ok = coords[road_index]
            band = ok & (s >= lo) & (s <= hi) & (np.abs(d) < self.roads[road_index].half_width - 0.3)
            white |= band & (np.mod(d, 1.0) < 0.5)
        white |= stop
        # Parking bay lines in car parks, every 2.6 m across the rectangle.
        for rect in self.carparks:
            along, _ = rect.local(x, y)
            white |= rect.contains_xy(x, y) & (np.abs(np.mod(along, 2.6) - 1.3) < 0.06)
        material[white & (material != TERRAIN)] = PAINT_WHITE
        material[yellow & (material != TERRAIN)] = PAINT_YELLOW
        return material


LAYOUT_KINDS: tuple[str, ...] = ("straight", "curve", "intersection", "t_junction")
LAYOUT_WEIGHTS: tuple[float, ...] = (0.3, 0.2, 0.35, 0.15)


def _random_cross_section(rng: np.random.Generator) -> dict:
    return dict(
        lanes_per_direction=int(rng.choice([1, 2], p=[0.55, 0.45])),
        lane_width=float(rng.uniform(3.2, 3.7)),
        sidewalk_width=float(rng.uniform(2.0, 4.5)),
        parking_lane=bool(rng.random() < 0.45),
    )


def random_layout(rng: np.random.Generator) -> Layout:
    """A layout of a random kind with the ego vehicle (origin, heading +x) in a right-hand lane of
    roads[0] at s = 0."""
    kind = str(rng.choice(LAYOUT_KINDS, p=LAYOUT_WEIGHTS))
    section = _random_cross_section(rng)
    lane = int(rng.integers(section["lanes_per_direction"]))
    ego_d = -(lane + 0.5) * section["lane_width"]
    # The ego drives roughly along its lane: a small heading error, as a real vehicle has.
    heading = float(rng.normal(0.0, 0.03))
    normal = np.array([-np.sin(heading), np.cos(heading)])
    start = tuple(float(v) for v in (-ego_d * normal))
    roads: list[Road] = []
    junctions: list[Junction] = []
    if kind == "curve":
        radius = float(rng.uniform(45.0, 220.0)) * float(rng.choice([-1.0, 1.0]))
        # Limit the arc to less than half a circle so (s, d) stays single-valued around the ego.
        reach = 0.9 * np.pi * abs(radius)
        roads.append(Road(start, heading, radius=radius, s_range=(-reach, reach), **section))
    else:
        main = Road(start, heading, **section)
        roads.append(main)
        if kind in ("intersection", "t_junction"):
            s_j = float(rng.uniform(-20.0, 40.0))
            centre, _ = main.pose(s_j, 0.0)
            cross_heading = heading + np.pi / 2 + float(rng.normal(0.0, 0.12))
            cross_section = _random_cross_section(rng)
            s_range = (-np.inf, np.inf)
            if kind == "t_junction":
                # The branch leaves to one side only, starting at the main road's centre line.
                s_range = (0.0, np.inf) if rng.random() < 0.5 else (-np.inf, 0.0)
            roads.append(Road((float(centre[0]), float(centre[1])), cross_heading, s_range=s_range, **cross_section))
            junctions.append(Junction(0, 1, s_j, 0.0))
    carparks: list[Rect] = []
    if rng.random() < 0.3:
        road = roads[0]
        side = float(rng.choice([-1.0, 1.0]))
        length, width = float(rng.uniform(20.0, 40.0)), float(rng.uniform(14.0, 22.0))
        s_c = float(rng.uniform(-40.0, 40.0))
        d_c = side * (road.half_width + road.sidewalk_width + 0.5 + width / 2)
        centre, yaw = road.pose(s_c, d_c)
        rect = Rect((float(centre[0]), float(centre[1])), yaw, length, width)
        # Keep car parks off other roads (a junction arm may run through that spot).
        probe = np.array([centre])
        ok = all(abs(r.coords(probe)[1][0]) > r.half_width + r.sidewalk_width + max(length, width) / 2 for r in roads[1:])
        if ok:
            carparks.append(rect)
    return Layout(kind, tuple(roads), tuple(junctions), tuple(carparks), ego_lane_offset=ego_d)
