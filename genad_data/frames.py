"""The one module of frame transforms: quaternions (w, x, y, z), rotation matrices and SE(3) matrices.

Frames: ``global`` (map frame, metres, x east, y north), ``ego`` (rear axle on the ground, x forward,
y left, z up), sensor frames (``lidar``: x right, y forward, z up; ``camera``: x right, y down, z forward).
A matrix named ``a_from_b`` (or ``b2a``) maps points in frame b to frame a. Angles in radians.
"""
from __future__ import annotations

import numpy as np


def quaternion_to_matrix(q_wxyz) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternions_to_matrices(q_wxyz: np.ndarray) -> np.ndarray:
    """Vectorised :func:`quaternion_to_matrix`: quaternions (N, 4) [w, x, y, z] → rotation matrices (N, 3, 3)."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] (w >= 0) of a rotation matrix (3, 3)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def yaw_to_quaternion(yaw_rad: float) -> np.ndarray:
    """Quaternion [w, x, y, z] of a rotation by ``yaw_rad`` about +z."""
    return np.array([np.cos(yaw_rad / 2.0), 0.0, 0.0, np.sin(yaw_rad / 2.0)])


def euler_to_quaternion(yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> np.ndarray:
    """Quaternion [w, x, y, z] of R = Rz(yaw) · Ry(pitch) · Rx(roll) (intrinsic z-y'-x'')."""
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quaternion_yaw(q_wxyz) -> float:
    """Yaw (radians, CCW from +x) of the image of the x axis under the rotation, as the devkit defines it."""
    r = quaternion_to_matrix(q_wxyz)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def transform_matrix(translation, rotation_wxyz, inverse: bool = False) -> np.ndarray:
    """4x4 SE(3) matrix [R | t] of a translation (3,) and a quaternion; ``inverse`` gives [Rᵀ | −Rᵀt]."""
    r = quaternion_to_matrix(rotation_wxyz)
    t = np.asarray(translation, dtype=np.float64)
    m = np.eye(4)
    if inverse:
        m[:3, :3] = r.T
        m[:3, 3] = -r.T @ t
    else:
        m[:3, :3] = r
        m[:3, 3] = t
    return m


def pose_matrix_2d(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> np.ndarray:
    """4x4 SE(3) matrix of a planar pose: rotation by yaw about +z, then translation (x, y, z)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = [x_m, y_m, z_m]
    return m


def apply_transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points (..., 3); returns (..., 3)."""
    p = np.asarray(points, dtype=np.float64)
    return p @ matrix[:3, :3].T + matrix[:3, 3]


def wrap_angle(angle_rad):
    """Wrap angles to [-π, π)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------- ground plane
# The map is planar: a pose a→global is used on the map by its translation (x, y) and its yaw only (VAD's and
# BEV-Planner's vectorisers locate a patch this way). "a_ground" is the planar frame at that (x, y) and yaw.

def ground_pose(matrix: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of a 4x4 pose a→global on the map plane: the translation's x, y (m) and the yaw (rad) of the
    image of the x axis (the devkit's ``quaternion_yaw``)."""
    m = np.asarray(matrix, dtype=np.float64)
    return float(m[0, 3]), float(m[1, 3]), float(np.arctan2(m[1, 0], m[0, 0]))


def ground_matrix(matrix: np.ndarray) -> np.ndarray:
    """3x3 planar transform a_ground→global (homogeneous 2-D) of a 4x4 pose a→global (see ``ground_pose``)."""
    x, y, yaw = ground_pose(matrix)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def lidar_ground2ego_ground(ego2global: np.ndarray, lidar2ego: np.ndarray) -> np.ndarray:
    """3x3 planar transform from the lidar ground-plane frame (VAD's map frame: the LiDAR's global (x, y) and
    yaw) to the ego ground-plane frame (the ego pose's global (x, y) and yaw: the frame of the shards' maps)."""
    ego2global = np.asarray(ego2global, dtype=np.float64)
    return np.linalg.inv(ground_matrix(ego2global)) @ ground_matrix(ego2global @ np.asarray(lidar2ego, np.float64))


# ---------------------------------------------------------------------------------------------- many at once

def transform_matrices(translations: np.ndarray, rotations_wxyz: np.ndarray) -> np.ndarray:
    """Vectorised :func:`transform_matrix` (``inverse=False``): translations (N, 3) and quaternions (N, 4)
    [w, x, y, z] → 4x4 SE(3) matrices (N, 4, 4) [R | t], the same operations as one call per row."""
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(t), 4, 4))
    out[:, :3, :3] = quaternions_to_matrices(rotations_wxyz)
    out[:, :3, 3] = t
    out[:, 3, 3] = 1.0
    return out


def rigid_inverses(matrices: np.ndarray) -> np.ndarray:
    """[Rᵀ | −Rᵀt] (N, 4, 4) of 4x4 rigid transforms [R | t] (N, 4, 4): per matrix the products of
    ``transform_matrix(..., inverse=True)`` (a 3x3 · 3 product per row)."""
    m = np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4)
    rt = m[:, :3, :3].transpose(0, 2, 1)
    out = np.zeros_like(m)
    out[:, :3, :3] = rt
    out[:, :3, 3] = -(rt @ m[:, :3, 3:4])[:, :, 0]
    out[:, 3, 3] = 1.0
    return out
