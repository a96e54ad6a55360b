"""The nuScenes reader against the real one-sample dataroot (shared/nuscenes-sample/expected.json),
hand-built geometry cases, and broken dataroots built in tmp_path."""

from __future__ import annotations

import json
import re
import os
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from mjpbench.data.classes import CAMERAS
from mjpbench.data.geometry import (
    apply_transform,
    boxes_in_image,
    invert_transform,
    matrix_to_quaternion,
    matrix_to_yaw,
    points_in_boxes,
    quaternion_to_matrix,
    transform_from_pose,
    yaw_to_matrix,
)
from mjpbench.data.nuscenes import (
    TABLES,
    annotation_rotations,
    category_counts,
    class_counts,
    load_sample,
    read_dataroot,
)
from mjpbench.errors import InputError

SAMPLE_ROOT = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"
needs_sample = pytest.mark.skipif(not SAMPLE_ROOT.is_dir(), reason=f"real nuScenes sample not found at {SAMPLE_ROOT}")


@pytest.fixture(scope="module")
def expected() -> dict:
    return json.loads((SAMPLE_ROOT / "expected.json").read_text())


@pytest.fixture(scope="module")
def db():
    return read_dataroot(SAMPLE_ROOT)


@pytest.fixture(scope="module")
def sample(db):
    return load_sample(db, 0)


def copy_dataroot(dst: Path) -> Path:
    """A writable copy of the real sample: tables copied, sensor files linked (replace to break)."""
    (dst / "v1.0-mini").mkdir(parents=True)
    for table in TABLES:
        shutil.copyfile(SAMPLE_ROOT / "v1.0-mini" / f"{table}.json", dst / "v1.0-mini" / f"{table}.json")
    shutil.copytree(SAMPLE_ROOT / "samples", dst / "samples", copy_function=os.symlink)
    return dst


def edit_table(root: Path, table: str, edit) -> None:
    path = root / "v1.0-mini" / f"{table}.json"
    rows = json.loads(path.read_text())
    rows = edit(rows) or rows
    path.write_text(json.dumps(rows))


# ---------------------------------------------------------------- geometry, hand-built cases


def test_quaternion_matrix_round_trip_and_known_rotation():
    q90 = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # 90 degrees about z
    np.testing.assert_allclose(quaternion_to_matrix(q90), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    assert matrix_to_yaw(quaternion_to_matrix(q90)) == pytest.approx(np.pi / 2)
    rng = np.random.default_rng(0)
    for q in rng.normal(size=(50, 4)):
        q /= np.linalg.norm(q)
        back = matrix_to_quaternion(quaternion_to_matrix(q))
        np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-12)
    # The 180-degree case has trace -1 and exercises a non-trace branch.
    np.testing.assert_allclose(matrix_to_quaternion(np.diag([-1.0, -1.0, 1.0])), [0, 0, 0, 1], atol=1e-15)


def test_transform_inverse_and_apply():
    t = transform_from_pose([1.0, 2.0, 3.0], [np.cos(0.3), 0.0, np.sin(0.3), 0.0])
    np.testing.assert_allclose(invert_transform(t) @ t, np.eye(4), atol=1e-15)
    pts = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(apply_transform(transform_from_pose([1, 2, 3], [1, 0, 0, 0]), pts), [[2, 2, 3], [1, 2, 3]])


def test_points_in_boxes_hand_built_inclusive_faces_and_yaw():
    # One 2 m wide, 4 m long, 2 m high box at the origin turned 90 degrees: its length runs along y.
    pts = np.array(
        [
            [0.0, 0.0, 0.0],  # center
            [0.0, 2.0, 0.0],  # on the front face (length/2 along y): inside, faces included
            [0.0, 2.01, 0.0],  # just past the front face
            [1.5, 0.0, 0.0],  # past the side (width/2 = 1 along x)
            [1.0, 1.9, 0.99],  # near a corner, inside
            [0.0, 0.0, 1.01],  # above the roof
        ]
    )
    mask = points_in_boxes(pts, np.zeros((1, 3)), np.array([[2.0, 4.0, 2.0]]), np.array([np.pi / 2]))
    assert mask.tolist() == [[True, True, False, False, True, False]]
    # A full rotation equal to the yaw gives the same answer.
    same = points_in_boxes(pts, np.zeros((1, 3)), np.array([[2.0, 4.0, 2.0]]), yaw_to_matrix(np.pi / 2)[None])
    assert same.tolist() == mask.tolist()
    assert points_in_boxes(pts, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)).shape == (0, 6)


def test_boxes_in_image_devkit_any_rule():
    intrinsic = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    lidar_to_camera = np.eye(4)  # camera looks along LiDAR z here
    corners = np.array(
        [
            np.full((8, 3), [0.0, 0.0, 10.0]),  # straight ahead: visible
            np.full((8, 3), [0.0, 0.0, -10.0]),  # behind
            np.full((8, 3), [0.0, 0.0, 0.5]),  # in front but within 1 m: the devkit rejects it
            np.full((8, 3), [100.0, 0.0, 10.0]),  # ahead but outside the 100x100 image
        ]
    )
    assert boxes_in_image(corners, lidar_to_camera, intrinsic, (100, 100)).tolist() == [True, False, False, False]


# ---------------------------------------------------------------- the real sample


@needs_sample
def test_tables_tokens_and_iteration(db, expected):
    assert db.version == expected["version"]
    assert {t: len(db.tables[t]) for t in TABLES} == expected["table_counts"]
    assert len(db) == 1
    assert list(db) == [expected["sample_token"]]


@needs_sample
def test_sample_cameras_points_and_metadata(sample, expected):
    assert sample.token == expected["sample_token"]
    assert sample.timestamp == expected["sample_timestamp"]
    assert sample.scene == expected["scene_name"]
    assert sample.source == "nuscenes"
    assert sample.bev_map is None
    assert [c.name for c in sample.cameras] == list(CAMERAS)
    for cam in sample.cameras:
        exp = expected["cameras"][cam.name]
        assert (cam.token, cam.filename, cam.timestamp) == (exp["sample_data_token"], exp["filename"], exp["timestamp"])
        assert cam.size == (exp["width"], exp["height"])
        assert cam.image.dtype == np.uint8 and cam.image.shape == (exp["height"], exp["width"], 3)
    lidar = expected["lidar"]
    assert sample.points.shape == (lidar["num_points"], lidar["values_per_point"])
    assert sample.points.dtype == np.float32
    assert (sample.lidar_token, sample.lidar_filename) == (lidar["sample_data_token"], lidar["filename"])


@needs_sample
def test_cam_front_calibration_matches_devkit_chain(sample, expected):
    cam = sample.camera("CAM_FRONT")
    exp = expected["CAM_FRONT"]
    np.testing.assert_allclose(cam.intrinsic, exp["camera_intrinsic"], atol=1e-6)
    np.testing.assert_allclose(cam.lidar_to_camera, exp["lidar_to_camera"], atol=1e-6)
    np.testing.assert_allclose(cam.lidar_to_image, exp["lidar_to_image"], atol=1e-6)


@needs_sample
def test_annotations_counts_and_classes(db, sample, expected):
    assert len(sample.boxes) == expected["num_annotations"] == 69
    assert dict(Counter(sample.boxes.names)) == expected["annotations_per_detection_class"]
    assert class_counts(db) == expected["annotations_per_detection_class"]
    assert category_counts(db) == expected["annotations_per_category"]


@needs_sample
def test_first_annotation_back_to_global_and_fields(db, sample, expected):
    first = expected["first_annotation"]
    i = sample.boxes.tokens.index(first["token"])
    lidar_to_global = sample.ego_to_global @ sample.lidar_to_ego
    np.testing.assert_allclose(apply_transform(lidar_to_global, sample.boxes.center[i : i + 1])[0], first["translation"], atol=1e-9)
    np.testing.assert_array_equal(sample.boxes.size[i], first["size"])
    assert sample.boxes.names[i] == "pedestrian"
    assert sample.boxes.attributes[i] == "pedestrian.standing"
    assert sample.boxes.num_pts[i] == first["num_lidar_pts"]
    # Rotating the LiDAR-frame heading back to global gives the annotation's yaw.
    global_yaw = matrix_to_yaw(lidar_to_global[:3, :3] @ yaw_to_matrix(sample.boxes.yaw[i]))
    assert global_yaw == pytest.approx(matrix_to_yaw(quaternion_to_matrix(first["rotation"])), abs=1e-3)
    # No prev/next in the trimmed tables: velocity unknown, as devkit box_velocity says.
    assert np.isnan(sample.boxes.velocity).all()
    # Cones, barriers and the pushable_pullable box carry no attribute.
    no_attr = {n for n, a in zip(sample.boxes.names, sample.boxes.attributes) if a == ""}
    assert no_attr == {"traffic_cone", "barrier", "ignored"}


@needs_sample
def test_num_pts_equals_points_in_boxes_recount(db, sample):
    rotations = annotation_rotations(db, sample)
    counts = points_in_boxes(sample.points, sample.boxes.center, sample.boxes.size, rotations).sum(axis=1)
    assert (counts == sample.boxes.num_pts).sum() == 69
    # The yaw-only boxes differ from the full rotation by the ego's ~2 degree tilt only.
    tilt = np.degrees(np.arccos(np.clip(rotations[:, 2, 2], -1, 1)))
    assert 0.5 < tilt.max() < 5
    np.testing.assert_allclose([matrix_to_yaw(r) for r in rotations], sample.boxes.yaw, atol=1e-12)


@needs_sample
def test_boxes_per_camera_box_visibility_any(sample, expected):
    corners = sample.boxes.corners()
    got = {c.name: int(boxes_in_image(corners, c.lidar_to_camera, c.intrinsic, c.size).sum()) for c in sample.cameras}
    assert got == expected["boxes_in_camera_BoxVisibility_ANY"]


@needs_sample
def test_load_by_token_equals_by_index_and_bad_keys(db, sample):
    again = load_sample(db, sample.token)
    np.testing.assert_array_equal(again.points, sample.points)
    with pytest.raises(InputError, match="index 1: out of range, the dataroot has 1 samples"):
        load_sample(db, 1)
    with pytest.raises(InputError, match="sample 'nope': not found in v1.0-mini/sample.json"):
        load_sample(db, "nope")


@needs_sample
def test_velocity_from_prev_next_like_devkit(tmp_path):
    # Add a next sample 0.5 s later holding the first annotation 1 m further along global x.
    root = copy_dataroot(tmp_path / "root")
    base = json.loads((SAMPLE_ROOT / "v1.0-mini" / "sample.json").read_text())[0]
    ann0 = json.loads((SAMPLE_ROOT / "v1.0-mini" / "sample_annotation.json").read_text())[0]

    def add_sample(rows):
        rows[0]["next"] = "s2"
        rows.append({**base, "token": "s2", "timestamp": base["timestamp"] + 500_000, "prev": base["token"], "next": ""})

    def add_annotation(rows):
        rows[0]["next"] = "a2"
        moved = list(ann0["translation"])
        moved[0] += 1.0
        rows.append({**ann0, "token": "a2", "sample_token": "s2", "translation": moved, "prev": ann0["token"], "next": ""})

    edit_table(root, "sample", add_sample)
    edit_table(root, "sample_annotation", add_annotation)
    db = read_dataroot(root)
    assert len(db) == 2
    sample = load_sample(db, 0)
    i = sample.boxes.tokens.index(ann0["token"])
    global_to_lidar = invert_transform(sample.ego_to_global @ sample.lidar_to_ego)
    expected_v = (global_to_lidar[:3, :3] @ np.array([2.0, 0.0, 0.0]))[:2]  # 1 m / 0.5 s
    np.testing.assert_allclose(sample.boxes.velocity[i], expected_v, atol=1e-9)
    assert np.isnan(np.delete(sample.boxes.velocity, i, axis=0)).all()
    # Beyond devkit's 1.5 s limit (one neighbour), velocity is unknown again.
    edit_table(root, "sample", lambda rows: rows[1].update(timestamp=base["timestamp"] + 2_000_000))
    far = load_sample(read_dataroot(root), 0)
    assert np.isnan(far.boxes.velocity[i]).all()


# ---------------------------------------------------------------- bad input


def test_missing_dataroot(tmp_path):
    with pytest.raises(InputError, match=re.escape(f"{tmp_path / 'nope'}: dataroot not found")):
        read_dataroot(tmp_path / "nope")


def test_no_or_several_version_folders(tmp_path):
    with pytest.raises(InputError, match="no v1.0-\\* table folder"):
        read_dataroot(tmp_path)
    (tmp_path / "v1.0-mini").mkdir()
    (tmp_path / "v1.0-trainval").mkdir()
    with pytest.raises(InputError, match="several table folders \\(v1.0-mini, v1.0-trainval\\)"):
        read_dataroot(tmp_path)


@needs_sample
def test_missing_table_names_the_file(tmp_path):
    root = copy_dataroot(tmp_path / "root")
    (root / "v1.0-mini" / "ego_pose.json").unlink()
    with pytest.raises(InputError, match=r"v1.0-mini/ego_pose.json: missing table 'ego_pose'"):
        read_dataroot(root)


@needs_sample
def test_malformed_json_names_file_and_position(tmp_path):
    root = copy_dataroot(tmp_path / "root")
    (root / "v1.0-mini" / "sample.json").write_text('[{"token": "x",}]')
    with pytest.raises(InputError, match=r"v1.0-mini/sample.json: malformed JSON \(.* at line 1 column \d+\)"):
        read_dataroot(root)
    (root / "v1.0-mini" / "sample.json").write_text('{"token": "x"}')
    with pytest.raises(InputError, match=r"sample.json: expected a JSON list of records, got dict"):
        read_dataroot(root)
    (root / "v1.0-mini" / "sample.json").write_text('[{"timestamp": 1}]')
    with pytest.raises(InputError, match=r"sample.json: record 0 is missing field 'token'"):
        read_dataroot(root)


@needs_sample
@pytest.mark.parametrize(
    ("table", "field"),
    [
        ("sample_data", "calibrated_sensor_token"),  # needed by the keyframe index (read time)
        ("sample_annotation", "sample_token"),  # needed by the annotation index (read time)
        ("sample_data", "filename"),  # the rest at load time
        ("sample_annotation", "translation"),
        ("calibrated_sensor", "rotation"),
        ("ego_pose", "translation"),
        ("instance", "category_token"),
    ],
)
def test_record_missing_required_field(tmp_path, table, field):
    root = copy_dataroot(tmp_path / "root")

    def drop(rows):
        for row in rows:
            del row[field]

    edit_table(root, table, drop)
    pattern = rf"v1.0-mini/{table}.json: record '[0-9a-f]+' is missing field '{field}'"
    with pytest.raises(InputError, match=pattern):
        load_sample(read_dataroot(root), 0)


@needs_sample
def test_bad_field_value_names_field(tmp_path):
    root = copy_dataroot(tmp_path / "root")
    edit_table(root, "sample_annotation", lambda rows: rows[3].update(size=[1.0, 2.0]))
    with pytest.raises(InputError, match=r"sample_annotation.json: record '\w+' field 'size' must be 3 finite numbers"):
        load_sample(read_dataroot(root), 0)


@needs_sample
def test_dangling_token_names_table(tmp_path):
    root = copy_dataroot(tmp_path / "root")
    edit_table(root, "instance", lambda rows: rows[0].update(category_token="missing"))
    with pytest.raises(InputError, match=r"v1.0-mini/category.json: no record with token 'missing'"):
        load_sample(read_dataroot(root), 0)


@needs_sample
def test_pcd_bin_not_multiple_of_20_bytes(tmp_path):
    root = copy_dataroot(tmp_path / "root")
    (pcd,) = (root / "samples" / "LIDAR_TOP").iterdir()
    data = pcd.read_bytes()
    pcd.unlink()
    pcd.write_bytes(data[:-4])
    with pytest.raises(InputError, match=rf"{re.escape(pcd.name)}: size 693756 bytes is not a multiple of 20"):
        load_sample(read_dataroot(root), 0)


@needs_sample
def test_missing_or_broken_image(tmp_path):
    root = copy_dataroot(tmp_path / "root")
    (jpg,) = (root / "samples" / "CAM_BACK").iterdir()
    jpg.unlink()
    with pytest.raises(InputError, match=rf"{re.escape(jpg.name)}: missing image file"):
        load_sample(read_dataroot(root), 0)
    jpg.write_bytes(b"not a jpeg")
    with pytest.raises(InputError, match=rf"{re.escape(jpg.name)}: unreadable image"):
        load_sample(read_dataroot(root), 0)
