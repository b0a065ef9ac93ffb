"""Ego columns of a keyframe: poses, ego state, VAD's can_bus vector, ego history / future and driving command.

Frames (see ``genad_data.frames``): the *ego pose* of a sample is the ego_pose record of its LIDAR_TOP keyframe
sample_data (ego → global); "the current ego frame" is that pose at the current sample. Positions in metres,
yaw in radians (counter-clockwise from the ego +x axis), velocities m/s, accelerations m/s², rates rad/s,
timestamps µs (``sample.timestamp``; in nuScenes it equals the LIDAR_TOP keyframe's timestamp).

This module also holds the checked access to pose records (``record_transform`` etc.) that the box and camera
converters share: malformed translations / quaternions raise ``DatasetError`` naming file, token and field.
"""
from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from genad_data.classes import LIDAR_CHANNEL
from genad_data.frames import ground_pose, quaternion_to_matrix, quaternion_yaw, transform_matrix, wrap_angle
from genad_data.nuscenes.can_bus import PoseMessages
from genad_data.nuscenes.fields import field_problem, is_finite_list, is_quaternion, quaternion_value, vector_value
from genad_data.nuscenes.tables import DatasetError, NuScenesTables
from genad_data.shards.schema import COMMANDS, NUM_FUTURE, NUM_HISTORY

#: Lateral threshold of VAD's driving command: |x| of the LiDAR origin at 3 s in the current LIDAR_TOP frame (m).
COMMAND_THRESHOLD_M = 2.0
COMMAND_RIGHT, COMMAND_LEFT, COMMAND_STRAIGHT = (COMMANDS.index(c) for c in ("right", "left", "straight"))
STATE_FROM_CAN, STATE_FROM_POSES = "can_bus", "poses"


# ============================================================================== checked access to pose records

def table_path(tables: NuScenesTables, table: str) -> Path:
    """``<dataroot>/<version>/<table>.json`` (for error messages)."""
    return tables.dataroot / tables.version / f"{table}.json"


def _field_error(tables: NuScenesTables, table: str, record: dict, field: str, problem: str) -> DatasetError:
    return DatasetError(field_problem(table_path(tables, table), record, field, problem))


def vector_field(tables: NuScenesTables, table: str, record: dict, field: str, n: int = 3) -> np.ndarray:
    """The field as ``n`` finite float64 values; ``DatasetError`` (file, token, field) otherwise."""
    value = record.get(field)
    if is_finite_list(value, n):
        return np.array(value, dtype=np.float64)
    return vector_value(table_path(tables, table), record, field, n)     # raises, naming the file


def quaternion_field(tables: NuScenesTables, table: str, record: dict, field: str = "rotation") -> np.ndarray:
    """The field as a quaternion [w, x, y, z] (as stored, not normalised); ``DatasetError`` if it is not
    4 finite numbers with a non-zero norm."""
    value = record.get(field)
    if is_quaternion(value):
        return np.array(value, dtype=np.float64)
    return quaternion_value(table_path(tables, table), record, field)


def record_rotation(tables: NuScenesTables, table: str, record: dict) -> np.ndarray:
    """Rotation matrix (3, 3) of the record's ``rotation`` (checked)."""
    return quaternion_to_matrix(quaternion_field(tables, table, record))


def record_transform(tables: NuScenesTables, table: str, record: dict) -> np.ndarray:
    """4x4 [R | t] of the record's ``translation`` and ``rotation`` (checked): ego → global for ego_pose,
    sensor → ego for calibrated_sensor, box → global for sample_annotation."""
    return transform_matrix(vector_field(tables, table, record, "translation"),
                            quaternion_field(tables, table, record))


def keyframe_sample_data(tables: NuScenesTables, sample: dict, channel: str) -> dict:
    """The sample's keyframe sample_data record of ``channel``; ``DatasetError`` if the sample has none."""
    token = tables.sample_data_by_channel.get(sample["token"], {}).get(channel)
    if token is None:
        tables.check_sample(sample)         # a bad record of the sample (lenient load) is the reason
        raise DatasetError(f"{table_path(tables, 'sample_data')}: sample {sample['token']!r} has no keyframe "
                           f"sample_data for channel {channel!r}")
    return tables.get("sample_data", token)


def keyframe_ego_pose(tables: NuScenesTables, sample: dict) -> dict:
    """The ego_pose record of the sample's LIDAR_TOP keyframe."""
    return tables.get("ego_pose", keyframe_sample_data(tables, sample, LIDAR_CHANNEL)["ego_pose_token"])


def keyframe_ego2global(tables: NuScenesTables, sample: dict) -> np.ndarray:
    """4x4 ego → global of the sample (the ego pose of its LIDAR_TOP keyframe); the ``ego2global`` argument
    of ``box_columns`` / ``camera_columns``."""
    return record_transform(tables, "ego_pose", keyframe_ego_pose(tables, sample))


def keyframe_lidar2ego(tables: NuScenesTables, sample: dict) -> np.ndarray:
    """4x4 LIDAR_TOP → ego (calibration of the sample's LIDAR_TOP keyframe)."""
    sd = keyframe_sample_data(tables, sample, LIDAR_CHANNEL)
    return record_transform(tables, "calibrated_sensor", tables.get("calibrated_sensor", sd["calibrated_sensor_token"]))


# ============================================================================== ego columns

class ScenePoses:
    """Every keyframe's ego pose (4x4 ego → global) and LiDAR calibration (4x4 LIDAR_TOP → ego) of a scene,
    read once; a sample whose record is bad keeps its error, raised for whoever reads that sample."""

    def __init__(self, tables: NuScenesTables, scene_samples: Sequence[dict]):
        self.ego2global: list[np.ndarray | None] = []
        self.lidar2ego: list[np.ndarray | None] = []
        self._errors: dict[tuple[str, int], DatasetError] = {}
        for j, sample in enumerate(scene_samples):
            for name, read in (("ego2global", keyframe_ego2global), ("lidar2ego", keyframe_lidar2ego)):
                try:
                    getattr(self, name).append(read(tables, sample))
                except DatasetError as exc:
                    getattr(self, name).append(None)
                    self._errors[(name, j)] = exc

    def window(self, name: str, indices: Sequence[int]) -> dict[int, np.ndarray]:
        """``{j: pose}`` of ``name`` ("ego2global" or "lidar2ego") for ``indices``; raises the first bad one's
        error."""
        for j in indices:
            if (name, j) in self._errors:
                raise self._errors[(name, j)]
        return {j: getattr(self, name)[j] for j in indices}

    def global2ego(self, k: int) -> np.ndarray:
        """``np.linalg.inv`` of keyframe k's ego pose (4x4 global → ego), inverted for the whole scene at once
        (the same LAPACK solve per matrix); the keyframe's pose must read."""
        return self._inverses[k]

    @functools.cached_property
    def _inverses(self) -> dict[int, np.ndarray]:
        readable = [j for j, m in enumerate(self.ego2global) if m is not None]
        inverses = np.linalg.inv(np.stack([self.ego2global[j] for j in readable])) if readable else []
        return dict(zip(readable, inverses))

    def all_ego2global(self) -> list[np.ndarray]:
        """Every keyframe's ego pose; raises the first bad one's error."""
        return list(self.window("ego2global", range(len(self.ego2global))).values())


def ego_columns(tables: NuScenesTables, scene_samples: Sequence[dict], k: int, can: PoseMessages | None,
                poses: ScenePoses | None = None, as_arrays: bool = False) -> dict:
    """The ego columns of ``scene_samples[k]`` (the scene's samples in time order).

    * ``ego2global`` / ``lidar2ego``: 4x4 row-major of the LIDAR_TOP keyframe's ego pose / calibration.
    * ``ego_history_poses`` / ``ego_future_poses``: (x, y, yaw) of the ego poses of samples k-4 .. k-1 /
      k+1 .. k+6 (oldest first) in the current ego frame (full 3-D transform; yaw of the image of the x
      axis). Steps outside the scene have mask False and zeros: nothing is extrapolated.
    * ``future_ego2ego``: the same future poses as full 4x4 transforms future ego → current ego (z, roll and
      pitch kept: VAD's LiDAR-frame path needs them), identity outside the scene.
    * Ego state (``ego_velocity_mps`` (vx, vy), ``ego_acceleration_mps2`` (ax, ay), ``ego_yaw_rate_radps``):
      with ``can``, from the pose message at or before the sample timestamp (``vel[:2]``, ``accel[:2]``,
      ``rotation_rate[2]``, all ego frame), source ``'can_bus'``. Without, source ``'poses'``: finite
      differences of the ego poses, see ``ego_state_from_poses``.
    * ``can_bus``: VAD's 18 values after its dataset's overwrite, see ``can_bus_vector``.
    * ``driving_command``: VAD's rule, see ``driving_command``.

    ``poses``: the scene's ``ScenePoses`` (read here when not given). ``as_arrays``: the pose, history, future
    and ``future_ego2ego`` columns as numpy arrays (the same values, row-major; what
    ``genad_data.convert.shard_table`` builds a column from without Python floats).
    """
    n = len(scene_samples)
    if not 0 <= k < n:
        raise IndexError(f"sample index {k} outside the scene's {n} samples")
    sample = scene_samples[k]
    tables.check_sample(sample)
    lo, hi = max(k - NUM_HISTORY, 0), min(k + NUM_FUTURE, n - 1)
    window = range(lo, hi + 1)
    poses = poses if poses is not None else ScenePoses(tables, scene_samples)
    ego2global = poses.window("ego2global", window)
    lidar2ego = poses.window("lidar2ego", window)
    relative = _relative_matrices(poses.global2ego(k), ego2global)

    history, history_mask = _relative_poses(relative, range(k - NUM_HISTORY, k))
    future, future_mask = _relative_poses(relative, range(k + 1, k + NUM_FUTURE + 1))

    times_s = _timestamps_s(tables, [scene_samples[j] for j in window])
    if can is not None:
        velocity, acceleration, yaw_rate, dynamics = ego_state_from_can(can, int(sample["timestamp"]))
        source = STATE_FROM_CAN
    else:
        velocity, acceleration, yaw_rate = ego_state_from_poses([ego2global[j] for j in window], times_s, k - lo)
        dynamics = np.zeros(9)
        source = STATE_FROM_POSES

    lidar2global = dict(zip(window, np.stack([ego2global[j] for j in window])    # one stacked 4x4 product each
                            @ np.stack([lidar2ego[j] for j in window])))
    path = lidar_future_path(lidar2global[k], [lidar2global[j] for j in range(k + 1, hi + 1)])
    columns = {
        "ego2global": ego2global[k],
        "lidar2ego": lidar2ego[k],
        "ego_velocity_mps": [float(v) for v in velocity],
        "ego_acceleration_mps2": [float(a) for a in acceleration],
        "ego_yaw_rate_radps": float(yaw_rate),
        "ego_state_source": source,
        "can_bus": can_bus_vector(tables, keyframe_ego_pose(tables, sample), dynamics),
        "ego_history_poses": history,
        "ego_history_mask": history_mask,
        "ego_future_poses": future,
        "ego_future_mask": future_mask,
        "future_ego2ego": _relative_transforms(relative, range(k + 1, k + NUM_FUTURE + 1)),
        "driving_command": driving_command(path),
    }
    if not as_arrays:
        columns = {name: v.ravel().tolist() if isinstance(v, np.ndarray) else v for name, v in columns.items()}
    return columns


def _timestamps_s(tables: NuScenesTables, samples: Sequence[dict]) -> list[float]:
    """Sample timestamps in seconds after the first one (differences taken in integer µs: absolute times in
    seconds lose ~0.2 µs to float64); ``DatasetError`` unless they are integers (µs) that increase."""
    out: list[float] = []
    for i, sample in enumerate(samples):
        t = sample.get("timestamp")
        if isinstance(t, bool) or not isinstance(t, int):
            raise _field_error(tables, "sample", sample, "timestamp", f"must be an integer (µs), got {t!r}")
        if i and t <= samples[i - 1]["timestamp"]:
            raise _field_error(tables, "sample", sample, "timestamp",
                               f"= {t} does not follow the previous sample's {samples[i - 1]['timestamp']} "
                               f"({samples[i - 1]['token']!r}) of the scene")
        out.append((t - samples[0]["timestamp"]) * 1e-6)
    return out


def _relative_matrices(global2ego: np.ndarray, ego2global: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """``{j: global2ego @ ego2global[j]}`` (4x4 sample j's ego → the current ego), multiplied in one stacked
    matmul (the same 4x4 product per matrix)."""
    indices = list(ego2global)
    return dict(zip(indices, global2ego @ np.stack([ego2global[j] for j in indices]))) if indices else {}


def _relative_transforms(relative: dict[int, np.ndarray], indices: range) -> np.ndarray:
    """The 4x4 transforms (row-major, flattened: (16·len(indices),)) of the samples ``indices`` into the current
    ego frame (``relative``: ``_relative_matrices``), identity for a sample outside the scene."""
    return np.concatenate([relative[j].ravel() if j in relative else _IDENTITY for j in indices])


_IDENTITY = np.eye(4).ravel()


def _relative_poses(relative: dict[int, np.ndarray], indices: range) -> tuple[np.ndarray, list[bool]]:
    """(len(indices), 3) poses (x, y, yaw) of the samples ``indices`` in the current ego frame (``relative``:
    ``_relative_matrices``), and the mask."""
    poses = np.zeros((len(indices), 3))
    mask = [False] * len(indices)
    for i, j in enumerate(indices):
        if j in relative:
            poses[i] = ground_pose(relative[j])
            mask[i] = True
    return poses, mask


# ------------------------------------------------------------------------------ ego state

def ego_state_from_can(can: PoseMessages, timestamp_us: int) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(velocity (2,), acceleration (2,), yaw rate, dynamics (9,)) from the pose message at or before
    ``timestamp_us``; ``dynamics`` = accel (3), rotation_rate (3), vel (3) as in can_bus[7:16]. Ego frame."""
    i = can.at_or_before(timestamp_us)
    dynamics = np.concatenate([can.accel[i], can.rotation_rate[i], can.vel[i]])
    return can.vel[i, :2].copy(), can.accel[i, :2].copy(), float(can.rotation_rate[i, 2]), dynamics


def ego_state_from_poses(ego2global: Sequence[np.ndarray], times_s: Sequence[float],
                         k: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Ego state at ``k`` by finite differences of consecutive ego poses (4x4 ego → global) at ``times_s``.

    With p the global positions, yaw the ego yaws and R_k the current ego → global rotation:

    * velocity = R_kᵀ (p_j − p_i) / (t_j − t_i) with i = max(k−1, 0), j = min(k+1, n−1): centred where
      both neighbours exist, else one-sided;
    * acceleration = R_kᵀ · 2 [(p_c − p_b)/(t_c − t_b) − (p_b − p_a)/(t_b − t_a)] / (t_c − t_a), the second
      difference over the three consecutive samples a, b, c centred on k (at the ends: the first / last
      three, i.e. one-sided); zero with fewer than 3 samples;
    * yaw rate = wrap(yaw_j − yaw_i) / (t_j − t_i) with the same i, j as the velocity.

    Vectors are the ego-frame (x, y) components; a single pose gives zeros. ``times_s`` must increase.
    """
    n = len(ego2global)
    if n < 2:
        return np.zeros(2), np.zeros(2), 0.0
    p = np.array([m[:3, 3] for m in ego2global])
    t = np.asarray(times_s, dtype=np.float64)
    if np.any(np.diff(t) <= 0.0):
        raise ValueError(f"times must increase, got {t.tolist()} s")
    to_ego = ego2global[k][:3, :3].T
    i, j = max(k - 1, 0), min(k + 1, n - 1)
    velocity = to_ego @ (p[j] - p[i]) / (t[j] - t[i])
    yaws = [ground_pose(m)[2] for m in (ego2global[i], ego2global[j])]
    yaw_rate = float(wrap_angle(yaws[1] - yaws[0])) / (t[j] - t[i])
    acceleration = np.zeros(3)
    if n >= 3:
        a = min(max(k - 1, 0), n - 3)
        b, c = a + 1, a + 2
        second = 2.0 * ((p[c] - p[b]) / (t[c] - t[b]) - (p[b] - p[a]) / (t[b] - t[a])) / (t[c] - t[a])
        acceleration = to_ego @ second
    return velocity[:2], acceleration[:2], yaw_rate


# ------------------------------------------------------------------------------ can_bus

def can_bus_vector(tables: NuScenesTables, ego_pose: dict, dynamics: np.ndarray) -> list[float]:
    """VAD's 18-value ``can_bus`` as its dataset's ``get_data_info`` leaves it.

    [0:3] ego2global translation (global, m) and [3:7] rotation (w, x, y, z) as stored in the ego_pose record;
    [7:16] ``dynamics`` = accel, rotation_rate, vel of the CAN pose message at or before the keyframe (ego
    frame; zeros without CAN — VAD's converter takes the message *after* the keyframe, a bug not reproduced);
    [16] ego yaw in [0, 2π) rad and [17] the same in degrees (computed as VAD does: degrees first).
    """
    translation = vector_field(tables, "ego_pose", ego_pose, "translation")
    rotation = quaternion_field(tables, "ego_pose", ego_pose)
    degrees = quaternion_yaw(rotation) / np.pi * 180.0
    if degrees < 0.0:
        degrees += 360.0
    if degrees >= 360.0:   # -1e-15 + 360 rounds to 360
        degrees -= 360.0
    return [*translation.tolist(), *rotation.tolist(), *np.asarray(dynamics, dtype=np.float64).tolist(),
            degrees / 180.0 * np.pi, degrees]


# ------------------------------------------------------------------------------ driving command

def lidar_future_path(lidar2global_now: np.ndarray, lidar2global_future: Sequence[np.ndarray]) -> np.ndarray:
    """(6, 3) positions of the LiDAR origin at the next 6 samples in the current LIDAR_TOP frame (x right,
    y forward, z up), as VAD's converter builds them: each future sample's lidar2global translation mapped
    with the inverse of the current lidar2global; past the end of the scene padded with the last valid
    position (the current one, 0, if the scene has no future sample)."""
    global2lidar = np.linalg.inv(lidar2global_now)
    path = np.zeros((NUM_FUTURE, 3))
    for i, pose in enumerate(lidar2global_future[:NUM_FUTURE]):
        path[i] = global2lidar[:3, :3] @ pose[:3, 3] + global2lidar[:3, 3]
    count = min(len(lidar2global_future), NUM_FUTURE)
    if 0 < count < NUM_FUTURE:
        path[count:] = path[count - 1]
    return path


def driving_command(lidar_path: np.ndarray) -> int:
    """VAD's driving command from the padded LiDAR-origin path (6, ≥2) in the current LIDAR_TOP frame.

    x of the 3 s position ≥ 2 m → 0 (right), ≤ −2 m → 1 (left), else 2 (straight). In ego-frame terms: the
    LIDAR_TOP x axis points to the vehicle's right (lidar x ≈ −ego y, lidar y ≈ ego x, mounting yaw ≈ −90°),
    so "right" means the LiDAR origin — mounted ≈ 0.94 m ahead of the rear axle, not the ego origin — ends
    up ≳ 2 m to the right of the current heading line through it (ego y ≲ −2 m) after 3 s, "left" the
    mirror image. The thresholds are on the lateral offset alone: a slow turn (or standing still) is
    "straight", and at the end of a scene (no future sample) the command is always "straight".
    """
    x = float(lidar_path[-1][0])
    if x >= COMMAND_THRESHOLD_M:
        return COMMAND_RIGHT
    if x <= -COMMAND_THRESHOLD_M:
        return COMMAND_LEFT
    return COMMAND_STRAIGHT
