"""The evaluation frame of a predictions file and how the ground truth (ego frame) is expressed in it.

``frame == "ego"``: the keyframe's ego frame (x forward, y left; the planned path is the ego origin's).
``frame == "lidar"``: the keyframe's LIDAR_TOP frame (x right, y forward; the planned path is the LiDAR
origin's, as VAD, GenAD and UniAD plan). Metres, radians.
"""
from __future__ import annotations

import math

import numpy as np

from genad_data.frames import wrap_angle
from genad_eval.ground_truth import SampleGT


def eval_from_ego(gt: SampleGT, frame: str) -> np.ndarray:
    """4x4 transform from the keyframe's ego frame to the evaluation frame."""
    if frame == "ego":
        return np.eye(4)
    if frame == "lidar":
        return np.linalg.inv(gt.lidar2ego)
    raise ValueError(f"unknown frame {frame!r}")


def points_to(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (..., 2) or (..., 3) of the ego frame in the evaluation frame (2-D points are taken at z = 0)."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] == 2:
        return p @ transform[:2, :2].T + transform[:2, 3]
    return p @ transform[:3, :3].T + transform[:3, 3]


def yaws_to(transform: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """Headings (rad) of the ego frame in the evaluation frame (rotation about z only), wrapped to [-π, π)."""
    offset = math.atan2(transform[1, 0], transform[0, 0])
    return wrap_angle(np.asarray(yaws, dtype=np.float64) + offset)


def reference_point_ego(gt: SampleGT, frame: str) -> np.ndarray:
    """The point whose path is planned, in the ego frame (2,): the ego origin, or the LiDAR origin."""
    return np.zeros(2) if frame == "ego" else gt.lidar2ego[:2, 3].copy()


def gt_plan_path(gt: SampleGT, frame: str) -> np.ndarray:
    """(6, 2) ground-truth path of the reference point at t+0.5 … t+3.0 s in the evaluation frame
    (zeros where ``gt.ego_future_mask`` is False)."""
    r = reference_point_ego(gt, frame)
    x, y, yaw = gt.ego_future_poses[:, 0], gt.ego_future_poses[:, 1], gt.ego_future_poses[:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    path_ego = np.stack([x + c * r[0] - s * r[1], y + s * r[0] + c * r[1]], axis=1)
    path = points_to(eval_from_ego(gt, frame), path_ego)
    return np.where(gt.ego_future_mask[:, None], path, 0.0)
