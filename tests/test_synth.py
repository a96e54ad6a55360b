"""The synthetic world: determinism, sample structure, geometry shared by cameras/LiDAR/boxes,
map layers, LiDAR properties and the plausibility of object placement."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mjpbench.data.classes import CAMERAS, CLASS_ATTRIBUTES, DETECTION_CLASSES, MAP_LAYERS
from mjpbench.data.geometry import apply_transform, invert_transform, points_in_boxes, project_to_image, transform_from_pose
from mjpbench.presets import PAPER, SMALL
from mjpbench.synth import build_world, generate_sample
from mjpbench.synth import layout as lay
from mjpbench.synth.generate import camera_geometry, lidar_to_ego
from mjpbench.synth.raycast import GROUND, NO_HIT, BoxSet, cast
from mjpbench.synth.rig import CAMERA_RIG, LIDAR_TOP
from mjpbench.synth.near_sensor import (
    BODY_INTENSITY_QUANTILES,
    EGO_NO_RETURN_BY_RING,
    NO_RETURN_CODE_SHARE,
    NO_RETURN_CODES,
    SWEEP_PERIOD_S,
    compensation_offsets,
    ego_no_return_probability,
    placeholder_intensity,
    sample_quantile_table,
)
from mjpbench.synth.sensors import PLACEHOLDER, camera_hits, scan_lidar

REAL = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"
SEED = 7


@pytest.fixture(scope="module")
def sample():
    return generate_sample(SMALL, SEED, 0)


@pytest.fixture(scope="module")
def world():
    return build_world(SEED, 0)


def _layer(sample, name: str) -> np.ndarray:
    return sample.bev_map.layers[MAP_LAYERS.index(name)]


# ----- determinism and structure --------------------------------------------------------------


def test_same_arguments_give_identical_arrays(sample):
    again = generate_sample(SMALL, SEED, 0)
    assert np.array_equal(sample.points, again.points)
    for a, b in zip(sample.cameras, again.cameras):
        assert np.array_equal(a.image, b.image)
    assert np.array_equal(sample.boxes.center, again.boxes.center)
    assert np.array_equal(sample.boxes.num_pts, again.boxes.num_pts)
    assert sample.boxes.names == again.boxes.names
    assert np.array_equal(sample.bev_map.layers, again.bev_map.layers)


def test_different_index_or_seed_gives_a_different_sample(sample):
    other_index = generate_sample(SMALL, SEED, 1)
    other_seed = generate_sample(SMALL, SEED + 1, 0)
    for other in (other_index, other_seed):
        assert other.token != sample.token
        assert other.points.shape != sample.points.shape or not np.array_equal(other.points, sample.points)
        assert not np.array_equal(other.cameras[0].image, sample.cameras[0].image)


def test_negative_seed_or_index_is_an_input_error():
    from mjpbench.errors import InputError

    with pytest.raises(InputError, match="seed"):
        generate_sample(SMALL, -1, 0)
    with pytest.raises(InputError, match="index"):
        build_world(0, -3)


def test_sample_fields_shapes_and_dtypes(sample):
    assert sample.token == f"synth-{SEED}-0"
    assert sample.source == "synthetic"
    assert sample.scene and sample.timestamp > 0 and sample.lidar_token
    assert tuple(c.name for c in sample.cameras) == CAMERAS
    for cam in sample.cameras:
        assert cam.image.shape == (144, 256, 3) and cam.image.dtype == np.uint8
        k = np.array(CAMERA_RIG[cam.name].intrinsic) * np.array([[0.16], [0.16], [1.0]])
        np.testing.assert_allclose(cam.intrinsic, k)
        # lidar -> camera is the rig chain, all sensors sharing one ego pose.
        np.testing.assert_allclose(cam.lidar_to_camera, invert_transform(cam.camera_to_ego) @ sample.lidar_to_ego, atol=1e-12)
        np.testing.assert_array_equal(cam.ego_to_global, sample.ego_to_global)
        assert cam.image.std() > 10  # a picture, not a flat fill
    assert sample.points.dtype == np.float32 and sample.points.shape[1] == 5
    assert len(sample.points) > 10_000
    b = sample.boxes
    assert len(b) > 20
    assert b.center.shape == (len(b), 3) and b.size.shape == (len(b), 3) and b.velocity.shape == (len(b), 2)
    assert set(b.names) <= set(DETECTION_CLASSES)
    assert len(set(b.tokens)) == len(b)
    m = sample.bev_map
    assert m.layers.shape == (len(MAP_LAYERS), 512, 512) and m.layers.dtype == bool
    assert (m.x_min, m.y_min, m.resolution) == (-51.2, -51.2, 0.2)


def test_paper_preset_renders_the_native_nuscenes_camera():
    k, size = camera_geometry("CAM_FRONT", PAPER.sensors.render_scale)
    assert size == (1600, 900)
    np.testing.assert_array_equal(k, np.array(CAMERA_RIG["CAM_FRONT"].intrinsic))
    assert camera_geometry("CAM_BACK", SMALL.sensors.render_scale)[1] == (256, 144)


@pytest.mark.skipif(not REAL.is_dir(), reason="shared/nuscenes-sample not present beside the repository")
def test_rig_constants_are_the_real_calibrated_sensors():
    tables = REAL / "v1.0-mini"
    channels = {s["token"]: s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    calib = {channels[c["sensor_token"]]: c for c in json.loads((tables / "calibrated_sensor.json").read_text())}
    for name, rig in list(CAMERA_RIG.items()) + [("LIDAR_TOP", LIDAR_TOP)]:
        assert list(rig.translation) == calib[name]["translation"]
        assert list(rig.rotation) == calib[name]["rotation"]
        if name != "LIDAR_TOP":
            assert [list(row) for row in rig.intrinsic] == calib[name]["camera_intrinsic"]


# ----- geometry shared by boxes, cameras and LiDAR --------------------------------------------


def test_boxes_in_front_of_cam_front_project_inside_the_image_onto_their_object(sample, world):
    cam = sample.camera("CAM_FRONT")
    width, height = cam.size
    uv, depth = project_to_image(cam.lidar_to_image, sample.boxes.center)
    cam_xyz = apply_transform(cam.lidar_to_camera, sample.boxes.center)
    # In front and inside the horizontal and vertical field of view, decided in the camera frame.
    half_fov_x = (width / 2) / cam.intrinsic[0, 0]
    half_fov_y = (height / 2) / cam.intrinsic[1, 1]
    ahead = (cam_xyz[:, 2] > 3) & (np.abs(cam_xyz[:, 0] / cam_xyz[:, 2]) < 0.9 * half_fov_x)
    ahead &= np.abs(cam_xyz[:, 1] / cam_xyz[:, 2]) < 0.9 * half_fov_y
    assert ahead.sum() >= 3
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    assert inside[ahead].all()
    # The pixel at a box centre shows that object, or something in front of it.
    hits = camera_hits(world, cam.camera_to_ego, cam.intrinsic, cam.size)
    own = 0
    for m in np.flatnonzero(ahead):
        col, row = int(round(uv[m, 0])), int(round(uv[m, 1]))
        part = hits.kind[row, col]
        if part >= 0 and world.part_object[part] == m:
            own += 1
            continue
        distance = np.linalg.norm(cam_xyz[m])
        assert hits.t[row, col] < distance, f"box {m} ({sample.boxes.names[m]}) is not where the image shows it"
    assert own >= 2


def test_num_pts_is_a_recount_of_points_in_boxes(sample):
    b = sample.boxes
    recount = points_in_boxes(sample.points, b.center, b.size, b.yaw).sum(axis=1)
    np.testing.assert_array_equal(b.num_pts, recount)
    assert (b.num_pts > 0).sum() >= 10
    assert 0 < recount.sum() < len(sample.points)


SPEED = 10.0  # m/s, the synthetic ego's route speed


@pytest.fixture(scope="module")
def scan(world):
    return scan_lidar(world, lidar_to_ego(), SMALL.sensors, np.random.default_rng(0), ego_speed=SPEED)


def _compensation(points: np.ndarray) -> np.ndarray:
    """The motion-compensation shift of each point of a full sweep (from its firing column)."""
    column = np.arange(len(points)) // SMALL.sensors.lidar_rings
    return compensation_offsets(lidar_to_ego(), column, SMALL.sensors.lidar_azimuth_steps, SPEED)


def _kinds(world, scan):
    """Masks (ground, scene part, ego body return, placeholder) of a scan's points."""
    part = scan.hit_part >= 0
    body = part & world.is_ego[np.maximum(scan.hit_part, 0)]
    return scan.hit_part == -1, part & ~body, body, scan.hit_part == PLACEHOLDER


def test_one_point_per_firing_in_firing_order(scan):
    s = SMALL.sensors
    assert scan.points.shape == (s.lidar_rings * s.lidar_azimuth_steps, 5)
    np.testing.assert_array_equal(scan.points[:, 4], np.tile(np.arange(s.lidar_rings), s.lidar_azimuth_steps))
    assert len(scan.hit_part) == len(scan.ground_material) == len(scan.points)
    assert np.all(np.isfinite(scan.points))


def test_every_point_lies_on_the_ground_on_the_part_it_hit_or_at_the_sensor(world, scan):
    points = scan.points
    ground, scene, body, placeholder = _kinds(world, scan)
    assert np.all(ground | scene | body | placeholder)
    ego = apply_transform(lidar_to_ego(), points)
    assert np.all(np.abs(ego[ground, 2]) < 0.15)  # range noise 2 cm, shallow rays stretch it
    k = scan.hit_part[scene]
    local = world.parts.to_local(k, ego[scene])
    assert np.all(np.abs(local) <= world.parts.half[k] + 0.12)
    # Ego-body returns lie on the ego part they hit once the compensation shift is undone; the
    # lowest rings are mostly such returns, as on the real sensor.
    shift = _compensation(points)
    fired = apply_transform(lidar_to_ego(), points[body, :3] - shift[body])
    kb = scan.hit_part[body]
    assert np.all(np.abs(world.parts.to_local(kb, fired)) <= world.parts.half[kb] + 0.1)
    assert body.sum() > 3000 and np.mean(body[points[:, 4] == 0]) > 0.7
    # The roof returns lie where the real sample's do: median 0.347 m below the sensor.
    roof = body & (np.linalg.norm(points[:, :3], axis=1) < 1.0)
    assert np.median(points[roof, 2]) == pytest.approx(-0.347, abs=0.01)
    # Placeholders sit exactly at the sensor's compensation shift: on a line behind the sensor
    # (ego -x), 0.5 m long at 10 m/s in a 50 ms sweep, with no range noise.
    np.testing.assert_allclose(points[placeholder, :3], shift[placeholder], atol=1e-6)
    assert np.all(np.linalg.norm(points[placeholder, :3], axis=1) <= SPEED * SWEEP_PERIOD_S + 1e-6)
    assert np.all(ego[placeholder, 0] <= LIDAR_TOP.translation[0] + 1e-6)
    assert placeholder.sum() > 1000
    assert np.all(np.linalg.norm(points[:, :3], axis=1) <= SMALL.sensors.lidar_max_range + 0.2)


def test_compensation_shift_runs_along_the_driving_direction_on_the_real_rig():
    l2e = lidar_to_ego()
    shift = compensation_offsets(l2e, np.array([0, 542, 1083]), 1084, SPEED)
    np.testing.assert_allclose(np.linalg.norm(shift, axis=1), [0.5, 0.25, 0.5 / 1084], rtol=1e-12)
    # In the ego frame the shift points straight backwards (the ego drives along +x).
    np.testing.assert_allclose(shift @ l2e[:3, :3].T, [[-0.5, 0, 0], [-0.25, 0, 0], [-0.5 / 1084, 0, 0]], atol=1e-12)
    # The nuScenes LiDAR is yawed by -90 degrees: backwards is its -y axis.
    assert shift[0, 1] < -0.499
    assert np.all(compensation_offsets(l2e, np.arange(3), 3, 0.0) == 0.0)


def test_quantile_tables_interpolate_exactly():
    table = (0.0, 10.0, 30.0)
    np.testing.assert_allclose(sample_quantile_table(table, np.array([0.0, 0.25, 0.5, 0.75, 1.0])), [0, 5, 10, 20, 30])
    # The fitted tables draw back their own quantiles.
    u = np.linspace(0.0, 1.0, len(BODY_INTENSITY_QUANTILES))
    np.testing.assert_allclose(sample_quantile_table(BODY_INTENSITY_QUANTILES, u), BODY_INTENSITY_QUANTILES)
    np.testing.assert_array_equal(ego_no_return_probability(np.array([0, 1, 2, 3, 31])), [0.165, 0.129, 0.037, 0.0, 0.0])


def test_blocked_rays_return_from_the_body_in_the_fitted_proportions(world, scan):
    _, _, body, placeholder = _kinds(world, scan)
    ring = scan.points[:, 4].astype(int)
    for r, expected in enumerate(EGO_NO_RETURN_BY_RING):
        # Nearly every ray of rings 0-2 is blocked by the ego here, so their placeholders are
        # mostly blocked rays without an echo (binomial sd about 0.012).
        share = placeholder[ring == r].sum() / (placeholder[ring == r].sum() + body[ring == r].sum())
        assert share == pytest.approx(expected, abs=0.04), r
    # Higher rings blocked by the body always return (their few placeholders are scene dropouts).
    four = ring == 4
    assert placeholder[four].sum() < 0.04 * body[four].sum()


def test_near_sensor_intensities_follow_the_real_sensor(world, scan):
    _, _, body, placeholder = _kinds(world, scan)
    intensity, ring = scan.points[:, 3], scan.points[:, 4].astype(int)
    assert np.array_equal(intensity, np.round(intensity))
    # Body returns: the real sample's median 25, 10 %-90 % of 7-64, never above 100.
    assert 22 <= np.median(intensity[body]) <= 28
    assert 5 <= np.quantile(intensity[body], 0.1) <= 9 and 55 <= np.quantile(intensity[body], 0.9) <= 72
    assert intensity[body].min() >= 1 and intensity[body].max() <= 100
    # In the rings that see the sky, the most common placeholder intensity is the ring's code.
    for r in range(24, 32):
        values, counts = np.unique(intensity[placeholder & (ring == r)], return_counts=True)
        assert values[np.argmax(counts)] == NO_RETURN_CODES[r], r
    codes = np.array(NO_RETURN_CODES)[ring[placeholder]]
    others = intensity[placeholder][intensity[placeholder] != codes]
    assert len(others) > 50 and others.max() <= 255 and np.median(others) > 30


def test_placeholder_intensity_codes_and_weak_echoes():
    rng = np.random.default_rng(0)
    ring = np.full(20_000, 31)
    no_echo = placeholder_intensity(rng, ring, np.zeros(len(ring), dtype=bool))
    weak = placeholder_intensity(rng, ring, np.ones(len(ring), dtype=bool))
    # Rays without any echo carry the ring's code 95 % of the time (binomial sd 0.0015).
    assert np.mean(no_echo == NO_RETURN_CODES[31]) == pytest.approx(NO_RETURN_CODE_SHARE + 0.05 * np.mean(weak == 17), abs=0.006)
    # Rejected weak echoes keep the fitted weak-echo intensities (median 66, 10 % at 7 or below).
    assert np.median(weak) == pytest.approx(66, abs=3)
    assert np.quantile(weak, 0.1) == pytest.approx(7, abs=1.5)
    assert weak.min() >= 2 and weak.max() <= 255
    assert np.array_equal(placeholder_intensity(np.random.default_rng(1), np.array([0, 31]), np.array([False, True])),
                          placeholder_intensity(np.random.default_rng(1), np.array([0, 31]), np.array([False, True])))


def test_scene_returns_do_not_depend_on_the_near_sensor_model(world, scan):
    # The scene's points, their order and the caller's generator afterwards are the same whatever
    # the ego speed: sensor-fixed points draw from a child generator.
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a = scan_lidar(world, lidar_to_ego(), SMALL.sensors, rng_a, ego_speed=0.0)
    b = scan_lidar(world, lidar_to_ego(), SMALL.sensors, rng_b, ego_speed=SPEED)
    scene = a.hit_part == b.hit_part
    scene &= ~((a.hit_part >= 0) & world.is_ego[np.maximum(a.hit_part, 0)]) & (a.hit_part != PLACEHOLDER)
    assert scene.sum() > 20_000
    np.testing.assert_array_equal(a.points[scene], b.points[scene])
    assert rng_a.random() == rng_b.random()
    # With a standing ego the placeholders are at the sensor itself.
    assert np.all(a.points[a.hit_part == PLACEHOLDER, :3] == 0.0)


def test_points_inside_annotations_come_from_the_object_or_the_ground():
    for index in range(4):
        w = build_world(SEED, index)
        scan = scan_lidar(w, lidar_to_ego(), SMALL.sensors, np.random.default_rng(index), ego_speed=SPEED)
        ego = apply_transform(lidar_to_ego(), scan.points)
        a = w.annotations
        inside = points_in_boxes(ego, np.array([x.center for x in a]), np.array([x.size for x in a]), np.array([x.yaw for x in a]))
        for m in range(len(a)):
            parts = scan.hit_part[inside[m]]
            assert not np.any(parts == PLACEHOLDER), f"world {index}: a placeholder inside annotation {m}"
            owners = w.part_object[parts[parts >= 0]]  # the ego body is no object's (-1)
            assert np.all(owners == m), f"world {index}: clutter or another object inside annotation {m} ({a[m].name})"


def test_lidar_rings_intensity_and_frame(sample):
    rings = sample.points[:, 4]
    assert np.array_equal(rings, np.round(rings))
    assert rings.min() >= 0 and rings.max() == 31
    np.testing.assert_array_equal(np.bincount(rings.astype(int)), np.full(32, 1084))  # every firing
    intensity = sample.points[:, 3]
    assert intensity.min() >= 0 and intensity.max() <= 255 and np.array_equal(intensity, np.round(intensity))
    # The LiDAR frame of the nuScenes rig: ground about 1.84 m below the sensor (scene returns,
    # i.e. beyond the ego roof and the placeholders within 1 m).
    scene = np.linalg.norm(sample.points[:, :3], axis=1) >= 1.0
    assert abs(np.median(sample.points[scene, 2]) - (-1.84)) < 0.5
    # Ring elevation rises with the ring index (ring 0 is the lowest beam).
    elevation = np.degrees(np.arctan2(sample.points[:, 2], np.hypot(sample.points[:, 0], sample.points[:, 1])))
    low, high = elevation[scene & (rings == 8)], elevation[scene & (rings == 30)]
    assert np.median(low) < -15 and np.median(high) > 5


def test_intensity_is_higher_on_markings_than_on_asphalt():
    paint, asphalt = [], []
    for index in range(3):
        scan = scan_lidar(build_world(SEED, index), lidar_to_ego(), SMALL.sensors, np.random.default_rng(index))
        paint.append(scan.points[np.isin(scan.ground_material, lay.PAINT_MATERIALS), 3])
        asphalt.append(scan.points[scan.ground_material == lay.ASPHALT, 3])
    paint, asphalt = np.concatenate(paint), np.concatenate(asphalt)
    assert len(paint) > 50 and len(asphalt) > 1000
    assert paint.mean() > 4 * asphalt.mean()


def test_lane_markings_are_visible_in_the_front_camera(world, sample):
    cam = sample.camera("CAM_FRONT")
    hits = camera_hits(world, cam.camera_to_ego, cam.intrinsic, cam.size)
    ground = hits.kind == GROUND
    # Where the camera sees painted ground, the image is much brighter than where it sees asphalt.
    origin = cam.camera_to_ego[:3, 3]
    inv_k = np.linalg.inv(cam.intrinsic)
    rows, cols = np.nonzero(ground)
    pix = np.stack([cols, rows, np.ones_like(rows)], axis=-1) @ inv_k.T @ cam.camera_to_ego[:3, :3].T
    pix /= np.linalg.norm(pix, axis=1, keepdims=True)
    xy = origin[:2] + hits.t[rows, cols, None] * pix[:, :2]
    material = world.layout.ground_material(xy)
    brightness = cam.image[rows, cols].astype(float).mean(axis=1)
    on_paint = np.isin(material, lay.PAINT_MATERIALS)
    assert on_paint.sum() >= 30
    assert brightness[on_paint].mean() > brightness[material == lay.ASPHALT].mean() + 60


# ----- map layers --------------------------------------------------------------------------------


def test_map_layers_cover_the_road_network(sample):
    drivable, divider = _layer(sample, "drivable_area"), _layer(sample, "divider")
    assert 0.05 < drivable.mean() < 0.8
    assert divider.any() and (divider & drivable).sum() == divider.sum()
    assert _layer(sample, "walkway").any()
    assert not (_layer(sample, "walkway") & drivable).any()
    # The ego vehicle stands on the drivable area, in the middle of the raster.
    assert drivable[255:257, 255:257].all()


def test_map_raster_is_in_the_lidar_frame_under_the_points(sample, world):
    # Ground returns on asphalt / sidewalk must fall on drivable / walkway cells of the raster,
    # looked up with the MapRaster convention (row i <-> y, column j <-> x).
    scan = scan_lidar(world, lidar_to_ego(), SMALL.sensors, np.random.default_rng(1))
    m = sample.bev_map
    j = np.floor((scan.points[:, 0] - m.x_min) / m.resolution).astype(int)
    i = np.floor((scan.points[:, 1] - m.y_min) / m.resolution).astype(int)
    inside = (i >= 0) & (i < m.layers.shape[1]) & (j >= 0) & (j < m.layers.shape[2])
    for material, layer in ((lay.ASPHALT, "drivable_area"), (lay.SIDEWALK, "walkway")):
        sel = inside & (scan.ground_material == material)
        assert sel.sum() > 200
        assert _layer(sample, layer)[i[sel], j[sel]].mean() > 0.97


def test_intersections_have_crossings_and_stop_lines():
    kinds = {}
    for index in range(12):
        kinds.setdefault(build_world(SEED, index).layout.kind, index)
    assert "intersection" in kinds and "straight" in kinds and "curve" in kinds
    crossing = generate_sample(SMALL, SEED, kinds["intersection"]).bev_map
    assert crossing.layers[MAP_LAYERS.index("ped_crossing")].any()
    assert crossing.layers[MAP_LAYERS.index("stop_line")].any()
    straight = build_world(SEED, kinds["straight"]).layout
    xy = np.random.default_rng(0).uniform(-50, 50, (20_000, 2))
    assert not straight.layers(xy)[MAP_LAYERS.index("ped_crossing")].any()


def test_straight_and_arc_road_coordinates_round_trip():
    for road in (
        lay.Road((1.0, -2.0), 0.3, 2, 3.5, 3.0),
        lay.Road((0.0, 1.75), -0.1, 1, 3.5, 3.0, radius=80.0),
        lay.Road((0.0, 1.75), 0.2, 1, 3.5, 3.0, radius=-60.0),
    ):
        for s, d in ((0.0, 0.0), (12.5, -3.0), (-30.0, 4.2)):
            xy, _ = road.pose(s, d)
            s2, d2 = road.coords(xy[None])
            assert abs(s2[0] - s) < 1e-9 and abs(d2[0] - d) < 1e-9


# ----- objects ---------------------------------------------------------------------------------


def test_attributes_and_velocities_are_consistent_with_the_class():
    names = []
    for index in range(8):
        for a in build_world(SEED, index).annotations:
            names.append(a.name)
            allowed = CLASS_ATTRIBUTES[a.name]
            assert (a.attribute in allowed) if allowed else a.attribute == ""
            speed = float(np.hypot(*a.velocity))
            if a.attribute in ("vehicle.moving", "pedestrian.moving", "cycle.with_rider"):
                assert speed > 0.5
            else:
                assert speed == 0.0
            if speed > 0:  # moving things move along their heading
                heading = np.array([np.cos(a.yaw), np.sin(a.yaw)])
                assert np.dot(heading, a.velocity) / speed > 0.999
    counts = {name: names.count(name) for name in DETECTION_CLASSES}
    assert counts["car"] == max(counts.values())
    assert counts["pedestrian"] > counts["truck"] > 0
    assert sum(counts[c] > 0 for c in DETECTION_CLASSES) >= 8


def test_sizes_follow_nuscenes_priors_and_boxes_stand_on_the_ground(world):
    from mjpbench.synth.world import SIZE_PRIORS

    for a in world.annotations:
        ratio = a.size / np.array(SIZE_PRIORS[a.name])
        assert np.all((ratio >= 0.8) & (ratio <= 1.2))
        assert a.center[2] == pytest.approx(a.size[2] / 2)


def test_vehicles_follow_lanes_and_pedestrians_use_walkways():
    checked_vehicles = checked_peds = 0
    for index in range(6):
        w = build_world(SEED, index)
        for a in w.annotations:
            xy = a.center[None, :2]
            if a.attribute == "vehicle.moving":
                diffs = []
                for road in w.layout.roads:
                    s, _ = road.coords(xy)
                    _, heading = road.pose(float(s[0]), 0.0)
                    diffs.append(abs(np.angle(np.exp(2j * (a.yaw - heading)))) / 2)  # modulo pi
                assert min(diffs) < 0.2
                assert w.layout.layers(xy)[MAP_LAYERS.index("drivable_area"), 0]
                checked_vehicles += 1
            if a.attribute == "pedestrian.moving":
                layers = w.layout.layers(xy)[:, 0]
                assert layers[MAP_LAYERS.index("walkway")] or layers[MAP_LAYERS.index("ped_crossing")]
                checked_peds += 1
    assert checked_vehicles >= 10 and checked_peds >= 10


def _object_parts_local(world, m: int):
    """Parts of annotation m as (centre in the object's frame: x forward, y left, z up; half; part index)."""
    a = world.annotations[m]
    c, s = np.cos(a.yaw), np.sin(a.yaw)
    for k in np.flatnonzero(world.part_object == m):
        d = world.parts.center[k, :2] - a.center[:2]
        yield np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], world.parts.center[k, 2]]), world.parts.half[k], k


def test_every_object_part_lies_inside_its_annotation_box():
    for index in range(6):
        w = build_world(SEED, index)
        for m, a in enumerate(w.annotations):
            for centre, half, _ in _object_parts_local(w, m):
                assert np.all(np.abs(centre[:2]) + half[:2] <= a.size[[1, 0]] / 2 + 1e-9), a.name
                assert centre[2] - half[2] >= -1e-9 and centre[2] + half[2] <= a.size[2] + 1e-9, a.name


def test_vehicles_show_a_front_unlike_their_back():
    """What a sensor sees at each end of a vehicle's box differs (lights, windscreen, boom): with
    symmetric bodies the heading is a coin toss, as the 6000-iteration anchor's yaw errors showed."""
    from mjpbench.synth import appearance as look
    from mjpbench.synth.world import LIGHT_DEPTH

    seen = set()
    for index in range(12):
        w = build_world(SEED, index)
        for m, a in enumerate(w.annotations):
            if a.name not in ("car", "truck", "bus", "trailer", "construction_vehicle"):
                continue
            length = a.size[1]
            ends = {+1: set(), -1: set()}
            for centre, half, k in _object_parts_local(w, m):
                for side in ends:  # parts reaching the end slab of the box
                    if side * (centre[0] + side * half[0]) >= length / 2 - LIGHT_DEPTH - 1e-9:
                        ends[side].add((tuple(np.round(w.part_color[k], 1)), round(float(centre[2]), 2)))
            assert ends[+1] != ends[-1], a.name
            if a.name != "construction_vehicle":
                tail = [c for c, _ in ends[-1]]
                assert tuple(np.round(look.TAIL_LIGHT, 1)) in tail or any(abs(np.array(c) - look.TAIL_LIGHT).max() < 0.15 for c in tail)
            seen.add(a.name)
    assert {"car", "truck"} <= seen


def test_the_construction_vehicle_is_not_shaped_like_a_truck():
    """Above half height, a truck's front is its full-width cab; an excavator's is a narrow boom."""
    from mjpbench.synth.world import _Builder

    def widest_part_in_front_quarter(name: str) -> float:
        rng = np.random.default_rng(0)
        b = _Builder(rng, build_world(SEED, 0).layout)
        size = np.array([2.85, 6.37, 3.19]) if name == "construction_vehicle" else np.array([2.51, 6.93, 2.84])
        b._object_parts(name, 0, np.zeros(2), 0.0, size, "vehicle.parked")
        front = [(c, h) for c, h in zip(b.centers, b.halves) if c[0] + h[0] > 0.3 * size[1] and c[2] + h[2] > 0.5 * size[2]]
        return max((2 * h[1] / size[0] for _, h in front), default=0.0)

    assert widest_part_in_front_quarter("truck") > 0.95
    assert widest_part_in_front_quarter("construction_vehicle") < 0.3


def test_clutter_is_in_the_world_but_not_annotated(world):
    clutter = world.part_object < 0
    assert clutter.sum() > 50  # buildings, trees, poles, far masses
    tall = world.parts.half[clutter, 2] * 2 > 6
    assert tall.sum() >= 5  # facades and street lights
    far = np.hypot(world.parts.center[:, 0], world.parts.center[:, 1]) > 85
    assert (far & clutter).any() and not (far & ~clutter).any()


# ----- the ray caster on a hand-built case -----------------------------------------------------


def test_cast_hits_the_nearest_box_face_and_the_ground():
    boxes = BoxSet(
        center=np.array([[10.0, 0.0, 1.0], [20.0, 0.0, 1.0]]),
        half=np.array([[1.0, 1.0, 1.0], [1.0, 5.0, 5.0]]),
        yaw=np.array([0.0, np.pi / 2]),
    )
    origin = np.array([0.0, 0.0, 1.0])
    dirs = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [np.sqrt(0.5), 0.0, -np.sqrt(0.5)], [0.0, 1.0, 0.0]]])
    everything = (slice(0, 1), slice(0, 4))
    hits = cast(origin, dirs, boxes, [(1, everything), (0, everything)], max_t=100.0)
    assert hits.t[0, 0] == pytest.approx(9.0) and hits.kind[0, 0] == 0 and hits.face[0, 0] == 0  # -x face
    assert hits.kind[0, 1] == NO_HIT and np.isinf(hits.t[0, 1])
    assert hits.kind[0, 2] == GROUND and hits.t[0, 2] == pytest.approx(np.sqrt(2.0))
    assert hits.kind[0, 3] == NO_HIT
    # A box rotated by 90 degrees: its width axis (half 5) runs along -x, so the ray along +x
    # enters its local +y face at x = 15.
    hits = cast(origin, dirs[:, :1], boxes, [(1, (slice(0, 1), slice(0, 1)))], max_t=100.0)
    assert hits.t[0, 0] == pytest.approx(15.0) and hits.kind[0, 0] == 1 and hits.face[0, 0] == 3


def test_ego_pose_advances_along_a_route():
    from mjpbench.synth.generate import ROUTE_STEP_M, ego_pose

    p0, p1 = ego_pose(SEED, 0), ego_pose(SEED, 1)
    assert np.linalg.norm(p1[:3, 3] - p0[:3, 3]) == pytest.approx(ROUTE_STEP_M)
    np.testing.assert_allclose(p0[:3, :3], p1[:3, :3])
    np.testing.assert_array_equal(transform_from_pose(LIDAR_TOP.translation, LIDAR_TOP.rotation), lidar_to_ego())
