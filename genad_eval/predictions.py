"""``predictions.json``: the one definition of the format the evaluator reads (see docs/predictions.md).

    {"meta": {"format": "genad.predictions", "version": 1, "method": "...", "frame": "ego" | "lidar",
              "uses_ego_status": false, "uses_gt_command": true},
     "results": {"<sample_token>": {"plan": [[x, y] × 6],
                                    "agents": [{"center": [x, y, z], "size": [w, l, h], "yaw": ..., "velocity": [vx, vy],
                                                "label": "car", "score": 0.9, "attribute": "vehicle.moving" (optional),
                                                "trajectories": [[[x, y] × 6] × K], "trajectory_scores": [K]}],
                                    "map": [{"label": "divider", "score": 0.8, "points": [[x, y], ...]}]}}}

``frame`` ``"ego"``: positions of the ego origin's path and everything else in the keyframe's ego frame;
``"lidar"``: the LiDAR origin's path and everything in the keyframe's LIDAR_TOP frame (as VAD/GenAD/UniAD
output). Positions are absolute in that frame; yaw counter-clockwise from the frame's +x; ``plan``,
``agents`` and ``map`` are each optional (the evaluator scores what is present).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FORMAT = "genad.predictions"
VERSION = 1
FRAMES = ("ego", "lidar")
NUM_STEPS = 6
SECTIONS = ("plan", "agents", "map")


class PredictionError(ValueError):
    """An invalid predictions file; the message names the file, the sample token and the field."""


@dataclass(frozen=True)
class AgentPredictions:
    """The agents predicted for one sample (K agents) in the file's frame."""

    center: np.ndarray                   # (K, 3) m
    size_wlh: np.ndarray                 # (K, 3) m
    yaw: np.ndarray                      # (K,) rad
    velocity: np.ndarray                 # (K, 2) m/s
    label: np.ndarray                    # (K,) detection class id (genad_data.classes.DETECTION_CLASSES)
    score: np.ndarray                    # (K,)
    attribute: tuple[str | None, ...]    # (K,) nuScenes attribute name or None (assigned by the evaluator)
    trajectories: tuple[np.ndarray, ...]  # K arrays (modes, 6, 2): absolute positions
    trajectory_scores: tuple[np.ndarray, ...]  # K arrays (modes,)


@dataclass(frozen=True)
class MapPredictions:
    """The map elements predicted for one sample (L elements) in the file's frame."""

    label: np.ndarray                    # (L,) map class id (genad_data.classes.MAP_CLASSES)
    score: np.ndarray                    # (L,)
    points: tuple[np.ndarray, ...]       # L arrays (P_i, 2)


@dataclass(frozen=True)
class SamplePrediction:
    """What was predicted for one sample; a section that was not submitted is None."""

    plan: np.ndarray | None              # (6, 2) absolute positions
    agents: AgentPredictions | None
    map: MapPredictions | None


@dataclass(frozen=True)
class Predictions:
    """A validated predictions file."""

    meta: dict
    frame: str
    results: dict[str, SamplePrediction]
    sections: tuple[str, ...]            # the sections present in every sample
