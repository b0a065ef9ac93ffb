"""The nuScenes CAN bus expansion: the ``pose`` messages of a scene (``<dataroot>/can_bus/<scene>_pose.json``).

A pose message (50 Hz in the release) holds ``utime`` (µs, the same clock as the sample timestamps),
``pos`` (ego position in the global frame, m), ``orientation`` (ego → global, quaternion [w, x, y, z]) and,
in the **ego** frame, ``accel`` (m/s², gravity included on z), ``rotation_rate`` (rad/s, [2] is the yaw rate,
counter-clockwise) and ``vel`` (m/s, [0] forward).

The files live where the devkit's ``NuScenesCanBus(dataroot)`` looks for them (``<dataroot>/can_bus``);
VAD keeps them beside the dataroot, so ``CanBus`` takes another folder through ``can_dir``. The devkit is
not used at run time.
"""
from __future__ import annotations

import json
import re
from operator import itemgetter
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import orjson

from genad_data.nuscenes.fields import vector_column
from genad_data.nuscenes.paths import inside
from genad_data.nuscenes.tables import DatasetError

#: Scene numbers the nuScenes CAN bus expansion has no data for (the devkit refuses them; VAD writes zeros).
CAN_BLACKLIST: Final[frozenset[int]] = frozenset((161, 162, 163, 164, 165, 166, 167, 168, 170, 171, 172, 173,
                                                  174, 175, 176, 309, 310, 311, 312, 313, 314))

_SCENE_NAME = re.compile(r"^scene-(\d{4})$")
#: Vector fields of a pose message and their lengths.
_POSE_FIELDS: Final[dict[str, int]] = {"pos": 3, "orientation": 4, "accel": 3, "rotation_rate": 3, "vel": 3}


@dataclass(frozen=True)
class PoseMessages:
    """The pose messages of one scene, sorted by time (stable: equal times keep their file order).

    ``utime`` (N,) int64 µs; ``pos`` (N, 3) global m; ``orientation`` (N, 4) ego → global [w, x, y, z];
    ``accel`` (N, 3) m/s², ``rotation_rate`` (N, 3) rad/s, ``vel`` (N, 3) m/s, all three in the ego frame.
    """

    utime: np.ndarray
    pos: np.ndarray
    orientation: np.ndarray
    accel: np.ndarray
    rotation_rate: np.ndarray
    vel: np.ndarray

    def __len__(self) -> int:
        return int(self.utime.shape[0])

    def at_or_before(self, utime: int) -> int:
        """Index of the last message with ``utime <= utime`` (µs); the first message if every one is later."""
        i = int(np.searchsorted(self.utime, np.int64(utime), side="right")) - 1
        return max(i, 0)


class CanBus:
    """Reads the CAN bus pose messages of the scenes of a dataset."""

    def __init__(self, dataroot: Path | str, can_dir: Path | str | None = None) -> None:
        """``can_dir`` defaults to ``<dataroot>/can_bus`` (where the devkit looks). The files read must lie inside
        ``can_dir`` when it is given, else inside ``dataroot`` (links resolved)."""
        self.can_dir = Path(can_dir) if can_dir is not None else Path(dataroot) / "can_bus"
        self._base, self._prefix = (Path(can_dir), "") if can_dir is not None else (Path(dataroot), "can_bus/")

    def pose_path(self, scene_name: str) -> Path:
        """``<can_dir>/<scene_name>_pose.json``; a DatasetError when the scene name (from the scene table) is not
        a plain name or the file leads outside the dataset."""
        where = f"scene {scene_name!r}: the CAN bus file named by field 'name' of the scene table"
        if not isinstance(scene_name, str) or "/" in scene_name or "\\" in scene_name:
            raise DatasetError(f"{where}: a scene name must not contain a path separator, got {scene_name!r}")
        return inside(self._base, f"{self._prefix}{scene_name}_pose.json", where)

    def scene_pose_messages(self, scene_name: str) -> PoseMessages | None:
        """The scene's pose messages, or None when the scene has none.

        None when the CAN folder or the scene's pose file is missing, when the file holds no message, or
        when the scene is on the nuScenes CAN blacklist (the devkit refuses those scenes and VAD falls back
        to zeros, so their files, if any, are not trusted). A file that is not a list of well-formed pose
        messages raises ``DatasetError`` naming the file, the message and the field.
        """
        match = _SCENE_NAME.match(scene_name)
        if match and int(match.group(1)) in CAN_BLACKLIST:
            return None
        path = self.pose_path(scene_name)
        if not path.is_file():
            return None
        try:
            raw = path.read_bytes()
            try:
                messages = orjson.loads(raw)
            except orjson.JSONDecodeError:       # what orjson refuses (NaN, ...): the standard parser decides
                messages = json.loads(raw.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from exc
        if not isinstance(messages, list):
            raise DatasetError(f"{path}: expected a JSON list of pose messages, got {type(messages).__name__}")
        if not messages:
            return None
        return _parse_pose_messages(path, messages)


def _parse_pose_messages(path: Path, messages: list) -> PoseMessages:
    """Validate and stack the messages: in bulk, or else message by message, so that an error names the
    message and the field."""
    stacked = _stacked(messages)
    if stacked is None:
        return _parse_one_by_one(path, messages)
    utime, arrays = stacked
    order = np.argsort(utime, kind="stable")
    return PoseMessages(utime=utime[order], **{name: a[order] for name, a in arrays.items()})


def _stacked(messages: list) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """(utime, field → (N, n) array) when every message is an object of integer ``utime`` and finite number
    lists of the right lengths; None otherwise (the one-by-one check then finds the problem)."""
    if set(map(type, messages)) != {dict}:
        return None
    try:
        times = list(map(itemgetter("utime"), messages))
        if set(map(type, times)) != {int}:
            return None
        utime = np.array(times, dtype=np.int64)
        arrays = {}
        for name, n in _POSE_FIELDS.items():
            values, ok = vector_column(list(map(itemgetter(name), messages)), n)
            if not ok.all():
                return None
            arrays[name] = values
    except (KeyError, OverflowError):
        return None
    return utime, arrays


def _parse_one_by_one(path: Path, messages: list) -> PoseMessages:
    utime = np.empty(len(messages), dtype=np.int64)
    arrays = {name: np.empty((len(messages), n), dtype=np.float64) for name, n in _POSE_FIELDS.items()}
    for i, msg in enumerate(messages):
        if not isinstance(msg, dict):
            raise DatasetError(f"{path}: message {i} is not a JSON object")
        t = msg.get("utime")
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not np.isfinite(t) or t != int(t):
            raise DatasetError(f"{path}: message {i}: field 'utime' must be an integer (µs), got {t!r}")
        utime[i] = int(t)
        for name, n in _POSE_FIELDS.items():
            arrays[name][i] = _vector(path, i, msg, name, n)
    order = np.argsort(utime, kind="stable")
    return PoseMessages(utime=utime[order], **{name: a[order] for name, a in arrays.items()})


def _vector(path: Path, index: int, msg: dict, name: str, n: int) -> np.ndarray:
    value = msg.get(name)
    try:
        vec = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        vec = None
    if vec is None or vec.shape != (n,) or not np.all(np.isfinite(vec)):
        raise DatasetError(f"{path}: message {index} (utime {msg.get('utime')!r}): field {name!r} must be "
                           f"{n} finite numbers, got {value!r}")
    return vec
