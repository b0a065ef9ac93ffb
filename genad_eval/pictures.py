"""Pictures of a predictions file against the shards' ground truth, one keyframe at a time (OpenCV, BGR).

The bird's-eye view (ego frame, x forward pointing up) shows the ground truth as ``genad-data show`` draws it
(map in class colours, boxes with their futures, the true ego path in magenta) and the predictions on top in
white-edged class colours: map elements and boxes whose score reaches ``score_threshold``, each kept agent's most
likely trajectory, and the plan in cyan. The cameras show the predicted boxes projected through ``ego2img``.
Only ego-frame files can be drawn this way (a LiDAR-frame file would need its own transform first).
"""
from __future__ import annotations

import cv2
import numpy as np

from genad_data.boxes import box_corners_batch
from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_data.drawing import CLASS_COLORS, MAP_COLORS, draw_wireframe, label
from genad_data.shards.reader import Keyframe
from genad_data.shards.show import BEV_X_M, BEV_Y_M, CAMERA_GRID, PX_PER_M, bev_image, camera_image
from genad_eval.predictions import SamplePrediction

PLAN_COLOR = (255, 255, 0)
#: The part of ``genad-data show``'s bird's-eye view drawn here (ego frame, m): the perception range and a margin.
VIEW_X_M = (-22.0, 42.0)
VIEW_Y_M = (-24.0, 24.0)
OUTLINE = (255, 255, 255)


def _px(xy) -> np.ndarray:
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    return np.round(np.stack([(BEV_Y_M[1] - xy[:, 1]) * PX_PER_M, (BEV_X_M[1] - xy[:, 0]) * PX_PER_M], 1)).astype(np.int32)


def _kept_agents(prediction: SamplePrediction, score_threshold: float) -> np.ndarray:
    agents = prediction.agents
    if agents is None:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(agents.score >= score_threshold)


def prediction_bev(kf: Keyframe, prediction: SamplePrediction, score_threshold: float = 0.3) -> np.ndarray:
    """The bird's-eye view of ground truth and predictions (see the module docstring)."""
    image = bev_image(kf)
    if prediction.map is not None:
        for lab, score, points in zip(prediction.map.label, prediction.map.score, prediction.map.points):
            if score >= score_threshold:
                q = _px(points)
                cv2.polylines(image, [q], False, MAP_COLORS[MAP_CLASSES[int(lab)]], 1, cv2.LINE_AA)
                for point in q:
                    cv2.circle(image, tuple(int(v) for v in point), 2, OUTLINE, -1, cv2.LINE_AA)
    agents = prediction.agents
    keep = _kept_agents(prediction, score_threshold)
    if len(keep):
        corners = box_corners_batch(agents.center[keep], agents.size_wlh[keep], agents.yaw[keep])[:, [0, 1, 5, 4], :2]
        for n, c in zip(keep, corners):
            color = CLASS_COLORS[DETECTION_CLASSES[int(agents.label[n])]]
            modes, scores = agents.trajectories[n], agents.trajectory_scores[n]
            if len(modes):
                best = modes[int(np.argmax(scores))]
                cv2.polylines(image, [_px(np.vstack([agents.center[n][:2], best]))], False, color, 1, cv2.LINE_AA)
            q = _px(c)
            cv2.polylines(image, [q], True, OUTLINE, 4, cv2.LINE_AA)
            cv2.polylines(image, [q], True, color, 2, cv2.LINE_AA)
    if prediction.plan is not None:
        plan = _px(np.vstack([[0.0, 0.0], prediction.plan]))
        cv2.polylines(image, [plan], False, PLAN_COLOR, 3, cv2.LINE_AA)
        for point in plan[1:]:
            cv2.circle(image, tuple(int(v) for v in point), 4, PLAN_COLOR, -1, cv2.LINE_AA)
    (r0, c0), (r1, c1) = _px([[VIEW_X_M[1], VIEW_Y_M[1]]])[0][::-1], _px([[VIEW_X_M[0], VIEW_Y_M[0]]])[0][::-1]
    image = np.ascontiguousarray(image[r0:r1, c0:c1])
    label(image, f"predicted (>= {score_threshold:.2f}): white-edged boxes,", (6, image.shape[0] - 28), 0.42)
    label(image, "dotted map, plan cyan; true path magenta", (6, image.shape[0] - 10), 0.42)
    return image


def prediction_camera(kf: Keyframe, prediction: SamplePrediction, i: int, width: int = 480,
                      score_threshold: float = 0.3) -> np.ndarray:
    """Camera ``i`` with the ground-truth boxes (thin) and the predicted boxes (thick) projected, BGR."""
    image = camera_image(kf, i, width=int(kf.cam_width[i]))
    agents = prediction.agents
    keep = _kept_agents(prediction, score_threshold)
    if len(keep):
        corners = box_corners_batch(agents.center[keep], agents.size_wlh[keep], agents.yaw[keep])
        hom = np.concatenate([corners, np.ones(corners.shape[:2] + (1,))], axis=2) @ np.asarray(kf.ego2img[i]).T
        for n, h in zip(keep, hom):
            if (h[:, 2] < 0.5).any():
                continue
            uv = h[:, :2] / h[:, 2:3]
            if uv[:, 0].max() < 0 or uv[:, 0].min() > image.shape[1] or uv[:, 1].max() < 0 or uv[:, 1].min() > image.shape[0]:
                continue
            draw_wireframe(image, uv, CLASS_COLORS[DETECTION_CLASSES[int(agents.label[n])]], 3)
    return cv2.resize(image, (width, width * image.shape[0] // image.shape[1]), interpolation=cv2.INTER_AREA)


def prediction_picture(kf: Keyframe, prediction: SamplePrediction, score_threshold: float = 0.3) -> np.ndarray:
    """The 6 cameras (3 × 2) beside the bird's-eye view, with predictions and ground truth, BGR."""
    order = [list(kf.cam_channel).index(ch) for ch in CAMERA_GRID]
    cams = [prediction_camera(kf, prediction, i, score_threshold=score_threshold) for i in order]
    grid = np.vstack([np.hstack(cams[:3]), np.hstack(cams[3:])])
    bev = prediction_bev(kf, prediction, score_threshold)
    bev = cv2.resize(bev, (grid.shape[0] * bev.shape[1] // bev.shape[0], grid.shape[0]), interpolation=cv2.INTER_AREA)
    return np.hstack([grid, bev])
