"""Camera columns of a keyframe: the 6 keyframe images (VAD order) with calibration and projection.

Frames: ``calibrated_sensor`` of a camera is its optical frame (x right, y down, z forward) → ego; each camera
image has its own ego pose (its exposure is a few ms off the LIDAR_TOP keyframe). ``ego2img`` maps the
*keyframe's* ego frame to pixels of the stored image, compensating the ego motion between the keyframe and
the exposure: ego2img = K4 · (cam2ego)⁻¹ · (camera's ego2global)⁻¹ · (keyframe's ego2global), where K4 is the
4x4 identity with K in its top-left 3x3, so [u·d, v·d, d, 1] = ego2img · [x, y, z, 1] (d = depth in metres).
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from genad_data.classes import CAMERA_CHANNELS
from genad_data.convert.ego import keyframe_sample_data, record_transform, table_path
from genad_data.frames import rigid_inverses, transform_matrices
from genad_data.nuscenes.fields import vector_column
from genad_data.nuscenes.paths import inside
from genad_data.nuscenes.tables import DatasetError, NuScenesTables

JPEG_QUALITY = 95
#: How the stored images are checked: "header" parses the JPEG markers (SOI, then the SOF segment's size;
#: microseconds an image), "full" also decodes every image (what a reader does; ~10 ms a 1600x900 image).
VERIFY_IMAGES = ("header", "full")
#: Start-of-frame markers (baseline, extended, progressive, lossless; Huffman and arithmetic coding).
_SOF_MARKERS = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's start-of-frame segment, or None when ``data`` does not start with the SOI
    marker followed by well-formed segments up to a SOF marker (i.e. is not a JPEG). Reads only the header."""
    if data[:2] != b"\xff\xd8":
        return None
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:                                   # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:         # segments without a length
            i += 2
            continue
        if marker in (0xD8, 0xD9, 0xDA):                     # SOI again, EOI or scan data before any SOF
            return None
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if length < 2:
            return None
        if marker in _SOF_MARKERS:
            if length < 8 or i + 9 > n:
                return None
            height = int.from_bytes(data[i + 5:i + 7], "big")
            width = int.from_bytes(data[i + 7:i + 9], "big")
            return width, height
        i += 2 + length
    return None


def read_image_bytes(path: Path | str) -> bytes:
    """The file's bytes, unchanged (raises ``OSError``, e.g. ``FileNotFoundError``)."""
    return Path(path).read_bytes()


def camera_columns(tables: NuScenesTables, sample: dict, ego2global: np.ndarray, image_scale: float = 1.0,
                   read_images: bool = True, verify_images: str = "header") -> dict:
    """The ``cam_*`` and ``ego2img`` columns of ``sample`` for ``CAMERA_CHANNELS`` (VAD order).

    ``image_scale == 1.0`` stores the JPEG files byte for byte (size from the sample_data record). Otherwise
    each image is decoded, resized with ``cv2.INTER_AREA`` to round(W·s) × round(H·s), re-encoded as JPEG
    (quality 95), and the first two rows of K are scaled by the actual width / height ratios. ``ego2global``
    is the keyframe's ego pose (4x4 ego → global, ``genad_data.convert.ego.keyframe_ego2global``).
    ``read_images=False`` stores empty bytes without touching the files; sizes, K and ``ego2img`` are those
    the scaled images would have (computed from the sample_data record's size).

    Every image file must lie inside the dataroot (``filename`` relative, no '..', links resolved) and be a JPEG
    whose header gives the record's width and height; ``verify_images="full"`` also decodes it (see
    ``VERIFY_IMAGES``). Otherwise a DatasetError names the file, the record and the field.
    """
    if verify_images not in VERIFY_IMAGES:
        raise ValueError(f"verify_images must be one of {', '.join(VERIFY_IMAGES)}, got {verify_images!r}")
    if not (math.isfinite(image_scale) and image_scale > 0.0):
        raise ValueError(f"image_scale must be a positive number, got {image_scale!r}")
    ego2global = np.asarray(ego2global, dtype=np.float64)
    columns: dict[str, list] = {name: [] for name in (
        "cam_channel", "cam_jpeg", "cam_width", "cam_height", "cam_intrinsic", "cam2ego", "ego2img",
        "cam_timestamp_us")}
    for channel in CAMERA_CHANNELS:
        sd = keyframe_sample_data(tables, sample, channel)
        cam2ego, intrinsic, ego2pixels = _calibration(tables, sd["calibrated_sensor_token"])
        cam_ego2global = record_transform(tables, "ego_pose", tables.get("ego_pose", sd["ego_pose_token"]))
        width, height = _image_size(tables, sd)
        unscaled = intrinsic
        if read_images:
            jpeg, width, height, intrinsic = _image(tables, sd, (width, height), intrinsic, image_scale,
                                                    verify_images)
        else:
            jpeg = b""
            if image_scale != 1.0:
                new_size = scaled_size((width, height), image_scale)
                width, height, intrinsic = *new_size, scaled_intrinsic(intrinsic, (width, height), new_size)
        columns["cam_channel"].append(channel)
        columns["cam_jpeg"].append(jpeg)
        columns["cam_width"].append(width)
        columns["cam_height"].append(height)
        columns["cam_intrinsic"].append(intrinsic.ravel().tolist())
        columns["cam2ego"].append(cam2ego.ravel().tolist())
        if intrinsic is not unscaled:      # (re-encoded images: K scaled)
            ego2pixels = _k4(intrinsic) @ _rigid_inverse(cam2ego)
        columns["ego2img"].append((ego2pixels @ _rigid_inverse(cam_ego2global) @ ego2global).ravel().tolist())
        columns["cam_timestamp_us"].append(int(sd["timestamp"]))
    return columns


class SceneCameras:
    """``camera_columns`` of every keyframe of a scene, the projections of the whole scene computed at once.

    A keyframe whose camera records all read (its 6 keyframe sample_data, their calibrations — checked once per
    record, ``tables.memo`` — their ego poses, checked in bulk, and their image sizes) takes the batched path:
    every exposure's ego → global and ``ego2img`` are multiplied for the scene together (the same products, in
    the same order, as ``camera_columns``; the values are bit for bit those of ``camera_columns``), and
    ``cam_intrinsic`` / ``cam2ego`` / ``ego2img`` are numpy arrays (6, 9) / (6, 16) / (6, 16) (row-major; what
    ``genad_data.convert.shard_table`` builds a column from). The images (with ``read_images``) are read and
    checked per keyframe, camera after camera. Any other keyframe, and every keyframe when ``image_scale``
    is not 1, goes through ``camera_columns`` itself, which raises its first problem.
    """

    def __init__(self, tables: NuScenesTables, samples: list[dict], ego2global: list[np.ndarray | None],
                 image_scale: float = 1.0, read_images: bool = True, verify_images: str = "header"):
        """``ego2global``: the keyframe ego pose (4x4 ego → global) of each sample, None where it does not read."""
        if verify_images not in VERIFY_IMAGES:
            raise ValueError(f"verify_images must be one of {', '.join(VERIFY_IMAGES)}, got {verify_images!r}")
        if not (math.isfinite(image_scale) and image_scale > 0.0):
            raise ValueError(f"image_scale must be a positive number, got {image_scale!r}")
        self.tables, self.samples, self.ego2global = tables, samples, ego2global
        self.image_scale, self.read_images, self.verify_images = image_scale, read_images, verify_images
        records = {k: _camera_records(tables, s) for k, s in enumerate(samples)
                   if image_scale == 1.0 and ego2global[k] is not None}
        records = {k: r for k, r in records.items() if r is not None}
        poses = [pose for k in records for _, _, pose in records[k]]
        translations, ok_t = vector_column([p.get("translation") for p in poses], 3)
        rotations, ok_r = vector_column([p.get("rotation") for p in poses], 4, quaternion=True)
        # the bulk check and ``is_quaternion`` sum the squares differently: a norm near the limit is left to it
        ok = (ok_t & ok_r & (np.einsum("ij,ij->i", rotations, rotations) > _SAFE_QUATERNION_NORM2)).reshape(-1, 6)
        self._row: dict[int, int] = {}             # keyframe → its block of 6 rows in the arrays below
        keep = []
        for i, k in enumerate(records):
            if ok[i].all():
                self._row[k] = len(keep)
                keep.append(i)
        self._records = {k: records[k] for k in self._row}
        rows = (np.asarray(keep, dtype=np.intp)[:, None] * 6 + np.arange(6)).ravel()
        calibrations = [calib for k in self._row for _, calib, _ in records[k]]
        cam_ego2global = transform_matrices(translations[rows], rotations[rows])
        keyframe = np.stack([ego2global[k] for k in self._row for _ in range(6)]) if rows.size else np.zeros((0, 4, 4))
        ego2pixels = np.stack([c[2] for c in calibrations]) if calibrations else np.zeros((0, 4, 4))
        self._ego2img = (ego2pixels @ rigid_inverses(cam_ego2global) @ keyframe).reshape(-1, 16)
        self._cam2ego = np.stack([c[0].ravel() for c in calibrations]) if calibrations else np.zeros((0, 16))
        self._intrinsic = np.stack([c[1].ravel() for c in calibrations]) if calibrations else np.zeros((0, 9))

    def columns(self, k: int) -> dict:
        """``camera_columns`` of the k-th sample."""
        if k not in self._row:
            return camera_columns(self.tables, self.samples[k], self.ego2global[k], self.image_scale,
                                  read_images=self.read_images, verify_images=self.verify_images)
        records = self._records[k]
        jpegs = []
        for sd, calib, _ in records:
            if self.read_images:
                size = (sd["width"], sd["height"])
                jpegs.append(_image(self.tables, sd, size, calib[1], 1.0, self.verify_images)[0])
            else:
                jpegs.append(b"")
        a = 6 * self._row[k]
        return {"cam_channel": list(CAMERA_CHANNELS), "cam_jpeg": jpegs,
                "cam_width": [sd["width"] for sd, _, _ in records], "cam_height": [sd["height"] for sd, _, _ in records],
                "cam_intrinsic": self._intrinsic[a:a + 6], "cam2ego": self._cam2ego[a:a + 6],
                "ego2img": self._ego2img[a:a + 6], "cam_timestamp_us": [int(sd["timestamp"]) for sd, _, _ in records]}


#: Quaternions whose squared norm is below this are checked by ``camera_columns`` one by one.
_SAFE_QUATERNION_NORM2 = 1e-20


def _camera_records(tables: NuScenesTables, sample: dict) -> list[tuple[dict, tuple, dict]] | None:
    """(sample_data, ``_calibration``, ego_pose record) of the sample's cameras (``CAMERA_CHANNELS`` order), or
    None if one of them does not read (missing, a bad calibration, a bad image size): ``camera_columns`` then
    says why."""
    channels = tables.sample_data_by_channel.get(sample["token"], {})
    sample_data, ego_poses = tables.by_token["sample_data"], tables.by_token["ego_pose"]
    out = []
    for channel in CAMERA_CHANNELS:
        sd = sample_data.get(channels.get(channel))
        pose = ego_poses.get(sd["ego_pose_token"]) if sd is not None else None
        if pose is None:
            return None
        try:
            _image_size(tables, sd)
            calibration = _calibration(tables, sd["calibrated_sensor_token"])
        except DatasetError:
            return None
        out.append((sd, calibration, pose))
    return out


def ego2img(intrinsic: np.ndarray, cam2ego: np.ndarray, cam_ego2global: np.ndarray,
            keyframe_ego2global: np.ndarray) -> np.ndarray:
    """4x4 keyframe ego → image: K4 · (cam2ego)⁻¹ · (cam_ego2global)⁻¹ · keyframe_ego2global (multiplied in that
    order, left to right, as ``camera_columns`` does)."""
    return _k4(intrinsic) @ _rigid_inverse(cam2ego) @ _rigid_inverse(cam_ego2global) @ keyframe_ego2global


def _k4(intrinsic: np.ndarray) -> np.ndarray:
    k4 = np.eye(4)
    k4[:3, :3] = intrinsic
    return k4


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    """[Rᵀ | −Rᵀt] of a 4x4 [R | t]."""
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def _calibration(tables: NuScenesTables, token: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cam2ego 4x4, K 3x3, K4 · (cam2ego)⁻¹ 4x4) of a calibrated_sensor record, checked once per record
    (``tables.memo``)."""
    memo = tables.memo.setdefault("camera_calibration", {})
    if token not in memo:
        calib = tables.get("calibrated_sensor", token)
        cam2ego, intrinsic = record_transform(tables, "calibrated_sensor", calib), _intrinsic(tables, calib)
        memo[token] = (cam2ego, intrinsic, _k4(intrinsic) @ _rigid_inverse(cam2ego))
    return memo[token]


def _intrinsic(tables: NuScenesTables, calib: dict) -> np.ndarray:
    value = calib.get("camera_intrinsic")
    try:
        k = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        k = None
    if k is None or k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise DatasetError(f"{table_path(tables, 'calibrated_sensor')}: record {calib.get('token')!r}: field "
                           f"'camera_intrinsic' must be a 3x3 matrix of finite numbers, got {value!r}")
    return k


def _image_size(tables: NuScenesTables, sd: dict) -> tuple[int, int]:
    out = []
    for field in ("width", "height"):
        value = sd.get(field)
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise DatasetError(f"{table_path(tables, 'sample_data')}: record {sd['token']!r}: field {field!r} "
                               f"must be a positive integer (pixels) for a camera image, got {value!r}")
        out.append(value)
    return out[0], out[1]


def scaled_size(size: tuple[int, int], scale: float) -> tuple[int, int]:
    """(round(W·s), round(H·s)), at least 1 px each; the size itself for scale 1."""
    if scale == 1.0:
        return size
    return max(1, round(size[0] * scale)), max(1, round(size[1] * scale))


def scaled_intrinsic(intrinsic: np.ndarray, size: tuple[int, int], new_size: tuple[int, int]) -> np.ndarray:
    """K for an image resized from ``size`` to ``new_size`` (W, H): rows 0 and 1 times the width / height ratio."""
    k = np.array(intrinsic, dtype=np.float64)
    k[0] *= new_size[0] / size[0]
    k[1] *= new_size[1] / size[1]
    return k


def _image(tables: NuScenesTables, sd: dict, size: tuple[int, int], intrinsic: np.ndarray,
           scale: float, verify: str = "header") -> tuple[bytes, int, int, np.ndarray]:
    """(JPEG bytes, width, height, K) of the sample_data's image: the file's bytes for scale 1, else resized;
    checked as ``camera_columns`` says."""
    where = f"{table_path(tables, 'sample_data')}: record {sd['token']!r} field 'filename'"
    path = inside(tables.dataroot, sd.get("filename"), where)
    try:
        jpeg = read_image_bytes(path)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the image of sample_data {sd['token']!r} (field 'filename' "
                           f"= {sd['filename']!r}): {exc.strerror or exc}") from exc
    found = jpeg_size(jpeg)
    if found is None:
        raise DatasetError(f"{path}: the image of sample_data {sd['token']!r} (field 'filename') is not a JPEG "
                           f"(no SOI marker followed by a start-of-frame segment)")
    if found != size:
        raise DatasetError(f"{path}: the JPEG is {found[0]}x{found[1]} px but sample_data {sd['token']!r} says "
                           f"{size[0]}x{size[1]} (fields 'width', 'height')")
    if scale == 1.0:
        if verify == "full":
            _decoded(sd, path, jpeg, size)
        return jpeg, size[0], size[1], intrinsic
    return _rescaled(sd, path, jpeg, size, intrinsic, scale)


def _decoded(sd: dict, path: Path, jpeg: bytes, size: tuple[int, int]) -> np.ndarray:
    """The decoded image, checked to have ``size``; a DatasetError naming the record otherwise."""
    image = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: the image of sample_data {sd['token']!r} (field 'filename') is not a "
                           f"decodable image")
    height, width = image.shape[:2]
    if (width, height) != size:
        raise DatasetError(f"{path}: the image is {width}x{height} px but sample_data {sd['token']!r} says "
                           f"{size[0]}x{size[1]} (fields 'width', 'height')")
    return image


def _rescaled(sd: dict, path: Path, jpeg: bytes, size: tuple[int, int],
              intrinsic: np.ndarray, scale: float) -> tuple[bytes, int, int, np.ndarray]:
    """(JPEG bytes, width, height, K) of the image resized by ``scale``."""
    image = _decoded(sd, path, jpeg, size)
    new_w, new_h = scaled_size(size, scale)
    resized = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg", resized, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError(f"JPEG encoding of {path} failed")
    return encoded.tobytes(), new_w, new_h, scaled_intrinsic(intrinsic, size, (new_w, new_h))
