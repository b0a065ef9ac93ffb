"""Camera columns on hand-made tables: byte copies, rescaling, ego-motion compensated projection, errors."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from genad_data.classes import CAMERA_CHANNELS
from genad_data.convert.cameras import SceneCameras, camera_columns, jpeg_size, read_image_bytes
from genad_data.convert.ego import keyframe_ego2global
from genad_data.nuscenes.tables import DatasetError
from tests.genad_data.convert.test_ego import (
    CAMERA_DELAY_US,
    CAMERA_TRANSLATION,
    INTRINSIC,
    TinyDataset,
    assert_schema_types,
)

CAM_COLUMNS = ("cam_channel", "cam_jpeg", "cam_width", "cam_height", "cam_intrinsic", "cam2ego", "ego2img",
               "cam_timestamp_us")
KEYFRAME_POSE = (10.0, 20.0, 0.5)
#: The ego at the cameras' exposure: 1 m further along its heading and turned by 0.05 rad.
CAMERA_POSE = (10.0 + math.cos(0.5), 20.0 + math.sin(0.5), 0.55)


@pytest.fixture()
def dataset(tmp_path):
    ds = TinyDataset(tmp_path)
    [sample] = ds.add_scene("scene-0061", [KEYFRAME_POSE], camera_poses=[CAMERA_POSE])
    ds.write_images()
    tables = ds.load()
    return ds, tables, tables.get("sample", sample)


def _columns(tables, sample, scale=1.0):
    return camera_columns(tables, sample, keyframe_ego2global(tables, sample), image_scale=scale)


def _project(ego2img: list[float], point_ego) -> tuple[float, float, float]:
    u, v, d, _ = np.reshape(ego2img, (4, 4)) @ np.array([*point_ego, 1.0])
    return u / d, v / d, d


def _keyframe_ego_point(point_in_camera_ego) -> np.ndarray:
    """Closed form: a point given in the ego frame at the exposure, expressed in the keyframe's ego frame."""
    x, y, z = point_in_camera_ego
    c, s = math.cos(CAMERA_POSE[2]), math.sin(CAMERA_POSE[2])
    gx, gy = CAMERA_POSE[0] + c * x - s * y, CAMERA_POSE[1] + s * x + c * y
    dx, dy = gx - KEYFRAME_POSE[0], gy - KEYFRAME_POSE[1]
    c, s = math.cos(KEYFRAME_POSE[2]), math.sin(KEYFRAME_POSE[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, z])


def test_scale_one_copies_the_files_and_the_calibration(dataset):
    ds, tables, sample = dataset
    cols = _columns(tables, sample)
    assert tuple(cols) == CAM_COLUMNS
    assert_schema_types(cols)
    assert cols["cam_channel"] == list(CAMERA_CHANNELS)
    for i, channel in enumerate(CAMERA_CHANNELS):
        sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]][channel])
        assert cols["cam_jpeg"][i] == (ds.root / sd["filename"]).read_bytes()
        assert (cols["cam_width"][i], cols["cam_height"][i]) == (1600, 900)
        assert cols["cam_intrinsic"][i] == [v for row in INTRINSIC for v in row]
        assert cols["cam_timestamp_us"][i] == sample["timestamp"] + CAMERA_DELAY_US
        cam2ego = np.reshape(cols["cam2ego"][i], (4, 4))
        np.testing.assert_allclose(cam2ego[:3, 3], CAMERA_TRANSLATION)
        np.testing.assert_allclose(cam2ego[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)    # image down = ego down
    assert read_image_bytes(ds.root / tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]
                                                 ["CAM_FRONT"])["filename"]) == cols["cam_jpeg"][0]


def test_ego2img_compensates_the_ego_motion_between_keyframe_and_exposure(dataset):
    _, tables, sample = dataset
    cols = _columns(tables, sample)
    fx, cx, cy = INTRINSIC[0][0], INTRINSIC[0][2], INTRINSIC[1][2]
    front, back = cols["ego2img"][0], cols["ego2img"][3]
    # 10 m ahead of CAM_FRONT at the exposure (2 m to its left): the principal point (left of it), depth 10 m
    ahead = _keyframe_ego_point((CAMERA_TRANSLATION[0] + 10.0, 0.0, CAMERA_TRANSLATION[2]))
    np.testing.assert_allclose(_project(front, ahead), (cx, cy, 10.0), atol=1e-9)
    left = _keyframe_ego_point((CAMERA_TRANSLATION[0] + 10.0, 2.0, CAMERA_TRANSLATION[2]))
    np.testing.assert_allclose(_project(front, left), (cx - fx * 2.0 / 10.0, cy, 10.0), atol=1e-9)
    # 1 m below the optical axis appears below the principal point
    low = _keyframe_ego_point((CAMERA_TRANSLATION[0] + 10.0, 0.0, CAMERA_TRANSLATION[2] - 1.0))
    np.testing.assert_allclose(_project(front, low), (cx, cy + fx / 10.0, 10.0), atol=1e-9)
    # CAM_BACK looks along -x from the same mounting point
    behind = _keyframe_ego_point((CAMERA_TRANSLATION[0] - 8.0, 0.0, CAMERA_TRANSLATION[2]))
    np.testing.assert_allclose(_project(back, behind), (cx, cy, 8.0), atol=1e-9)
    # without the compensation the keyframe point would sit 1 m closer: the test would see it
    assert np.linalg.norm(ahead[:2] - [CAMERA_TRANSLATION[0] + 10.0, 0.0]) > 0.9


@pytest.mark.parametrize("scale, size", [(0.4, (640, 360)), (0.333, (533, 300))])
def test_rescaled_images_and_intrinsics(dataset, scale, size):
    _, tables, sample = dataset
    full = _columns(tables, sample)
    cols = _columns(tables, sample, scale)
    assert_schema_types(cols)
    sx, sy = size[0] / 1600, size[1] / 900
    for i in range(len(CAMERA_CHANNELS)):
        assert (cols["cam_width"][i], cols["cam_height"][i]) == size
        image = cv2.imdecode(np.frombuffer(cols["cam_jpeg"][i], np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (size[1], size[0], 3)
        k = np.reshape(cols["cam_intrinsic"][i], (3, 3))
        np.testing.assert_allclose(k, np.diag([sx, sy, 1.0]) @ np.array(INTRINSIC))
        np.testing.assert_allclose(np.reshape(cols["ego2img"][i], (4, 4)),
                                   np.diag([sx, sy, 1.0, 1.0]) @ np.reshape(full["ego2img"][i], (4, 4)), atol=1e-9)
        assert cols["cam2ego"][i] == full["cam2ego"][i]
    # the picture is the same, smaller: compare with a direct resize of the source
    source = cv2.imdecode(np.frombuffer(full["cam_jpeg"][0], np.uint8), cv2.IMREAD_COLOR)
    reference = cv2.resize(source, size, interpolation=cv2.INTER_AREA).astype(float)
    decoded = cv2.imdecode(np.frombuffer(cols["cam_jpeg"][0], np.uint8), cv2.IMREAD_COLOR).astype(float)
    assert np.abs(decoded - reference).mean() < 3.0


def test_missing_image_names_path_token_and_field(dataset):
    ds, tables, sample = dataset
    sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]["CAM_BACK"])
    (ds.root / sd["filename"]).unlink()
    for scale in (1.0, 0.5):
        with pytest.raises(DatasetError) as err:
            _columns(tables, sample, scale)
        message = str(err.value)
        assert str(ds.root / sd["filename"]) in message and repr(sd["token"]) in message and "'filename'" in message


def test_bad_image_scale_and_undecodable_image(dataset):
    ds, tables, sample = dataset
    with pytest.raises(ValueError, match="image_scale"):
        _columns(tables, sample, 0.0)
    sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]["CAM_FRONT"])
    (ds.root / sd["filename"]).write_bytes(b"not a jpeg")
    with pytest.raises(DatasetError, match=rf"{sd['token']}.*is not a JPEG"):     # scale 1 checks the header
        _columns(tables, sample)
    with pytest.raises(DatasetError, match="is not a JPEG"):
        _columns(tables, sample, 0.5)


@pytest.mark.parametrize("scale", [1.0, 0.4])
def test_without_reading_images_only_the_bytes_are_left_out(dataset, scale):
    ds, tables, sample = dataset
    for sd in tables.records["sample_data"]:
        if sd["fileformat"] == "jpg":
            (ds.root / sd["filename"]).unlink()          # not read at all
    cols = camera_columns(tables, sample, keyframe_ego2global(tables, sample), scale, read_images=False)
    assert_schema_types(cols)
    assert cols["cam_jpeg"] == [b""] * 6
    assert cols["cam_width"] == [round(1600 * scale)] * 6 and cols["cam_height"] == [round(900 * scale)] * 6
    np.testing.assert_allclose(np.reshape(cols["cam_intrinsic"][0], (3, 3)),
                               np.diag([scale, scale, 1.0]) @ np.array(INTRINSIC))


def _plain(columns: dict) -> dict:
    return {name: np.asarray(v).tolist() if isinstance(v, np.ndarray) else v for name, v in columns.items()}


@pytest.mark.parametrize("read_images", [True, False])
def test_scene_cameras_give_the_values_of_camera_columns_bit_for_bit(dataset, read_images):
    _, tables, sample = dataset
    ego2global = keyframe_ego2global(tables, sample)
    scene = SceneCameras(tables, [sample], [ego2global], read_images=read_images).columns(0)
    assert isinstance(scene["ego2img"], np.ndarray) and scene["ego2img"].shape == (6, 16)   # the batched path
    one = camera_columns(tables, sample, ego2global, read_images=read_images)
    assert tuple(scene) == CAM_COLUMNS and _plain(scene) == one


def test_scene_cameras_leave_a_keyframe_with_a_bad_record_to_camera_columns(dataset):
    ds, tables, sample = dataset
    sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]["CAM_BACK_LEFT"])
    pose = tables.get("ego_pose", sd["ego_pose_token"])
    sd["width"], good = 0, pose["rotation"]
    with pytest.raises(DatasetError, match="'width' must be a positive integer"):
        SceneCameras(tables, [sample], [keyframe_ego2global(tables, sample)]).columns(0)
    pose["rotation"] = [0.0, 0.0, 0.0, 0.0]       # the pose is read before the size, as camera_columns does
    with pytest.raises(DatasetError) as err:
        SceneCameras(tables, [sample], [keyframe_ego2global(tables, sample)]).columns(0)
    assert "ego_pose.json" in str(err.value) and repr(sd["ego_pose_token"]) in str(err.value)
    assert "'rotation'" in str(err.value)
    sd["width"], pose["rotation"] = 1600, good
    assert isinstance(SceneCameras(tables, [sample], [keyframe_ego2global(tables, sample)]).columns(0)["cam2ego"],
                      np.ndarray)


# ============================================================================ safety: files and JPEG headers

@pytest.mark.parametrize("filename", ["/etc/passwd", "../../../../etc/hostname", "samples/../../outside.jpg"])
def test_image_paths_must_stay_inside_the_dataroot(dataset, filename):
    ds, tables, sample = dataset
    sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]["CAM_FRONT"])
    sd["filename"] = filename
    with pytest.raises(DatasetError) as err:
        _columns(tables, sample)
    message = str(err.value)
    assert "sample_data.json" in message and repr(sd["token"]) in message and "'filename'" in message
    assert "absolute" in message or "leaves the dataroot" in message


def test_an_image_that_links_outside_the_dataroot_is_refused(dataset, tmp_path_factory):
    ds, tables, sample = dataset
    sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]["CAM_BACK"])
    outside = tmp_path_factory.mktemp("elsewhere") / "secret.jpg"
    (ds.root / sd["filename"]).rename(outside)
    (ds.root / sd["filename"]).symlink_to(outside)
    with pytest.raises(DatasetError, match=rf"record '{sd['token']}' field 'filename' .* leads outside the dataroot"):
        _columns(tables, sample)


def test_jpeg_headers_must_give_the_size_the_record_claims(dataset):
    ds, tables, sample = dataset
    sd = tables.get("sample_data", tables.sample_data_by_channel[sample["token"]]["CAM_FRONT_LEFT"])
    path = ds.root / sd["filename"]
    good = path.read_bytes()
    assert jpeg_size(good) == (1600, 900)
    small = cv2.imencode(".jpg", np.zeros((90, 160, 3), np.uint8))[1].tobytes()
    path.write_bytes(small)
    with pytest.raises(DatasetError, match=rf"the JPEG is 160x90 px but sample_data '{sd['token']}' says 1600x900"):
        _columns(tables, sample)
    png = cv2.imencode(".png", np.zeros((900, 1600, 3), np.uint8))[1].tobytes()
    for data in (png, b"", b"\xff\xd8\xff\xe0\x00", b"\xff\xd8\xff\xda\x00\x08" + b"\x00" * 20):
        path.write_bytes(data)
        with pytest.raises(DatasetError, match=rf"sample_data '{sd['token']}' \(field 'filename'\) is not a JPEG"):
            _columns(tables, sample)
    # A JPEG cut after its header passes the cheap check; the full decode refuses it.
    path.write_bytes(good[:600])
    assert _columns(tables, sample)["cam_jpeg"][2] == good[:600]
    with pytest.raises(DatasetError, match="not a decodable image"):
        camera_columns(tables, sample, keyframe_ego2global(tables, sample), verify_images="full")
    path.write_bytes(good)
    assert camera_columns(tables, sample, keyframe_ego2global(tables, sample), verify_images="full")["cam_jpeg"][2] == good


def test_jpeg_size_reads_progressive_and_segment_rich_headers():
    image = np.zeros((37, 53, 3), np.uint8)
    progressive = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    assert progressive[2:4] != b"\xff\xc0" and jpeg_size(progressive) == (53, 37)
    baseline = cv2.imencode(".jpg", image)[1].tobytes()
    comment = b"\xff\xfe" + (2 + 300).to_bytes(2, "big") + b"\xff" * 300       # a COM segment full of 0xFF
    assert jpeg_size(baseline[:2] + comment + baseline[2:]) == (53, 37)
