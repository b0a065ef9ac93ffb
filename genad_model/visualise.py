"""Bird's-eye pictures of what the network predicts for one sample, against its targets (OpenCV, BGR).

Ego frame, x forward pointing up, y left pointing left; the drawn extent is the perception range. Targets are
drawn thin and grey-white, predictions in their class colours: map elements and boxes whose class probability
reaches ``score_threshold``, each agent's most likely mode, the planned path for the sample's command (cyan)
against the ground-truth ego future (magenta).
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from genad_data.boxes import box_corners_batch
from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_data.drawing import CLASS_COLORS, EGO_FUTURE_COLOR, MAP_COLORS, label
from genad_model.batch import Batch
from genad_model.box_coding import decode_boxes
from genad_model.config import GenADConfig
from genad_model.model import GenADOutput

TARGET_COLOR = (200, 200, 200)
PLAN_COLOR = (255, 255, 0)
MARGIN_M = 2.0


def prediction_bev_image(config: GenADConfig, batch: Batch, output: GenADOutput, index: int = 0,
                         px_per_m: float = 10.0, score_threshold: float = 0.3, title: str = "") -> np.ndarray:
    """A (H, W, 3) uint8 BGR picture of sample ``index``: targets (if the batch has them) and predictions."""
    geo = config.geometry
    x0, x1 = geo.x_range_m[0] - MARGIN_M, geo.x_range_m[1] + MARGIN_M
    y0, y1 = geo.y_range_m[0] - MARGIN_M, geo.y_range_m[1] + MARGIN_M
    image = np.full((int((x1 - x0) * px_per_m), int((y1 - y0) * px_per_m), 3), 25, np.uint8)

    def px(xy) -> np.ndarray:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return np.round(np.stack([(y1 - xy[:, 1]) * px_per_m, (x1 - xy[:, 0]) * px_per_m], 1)).astype(np.int32)

    def boxes(box9: np.ndarray, colors: list, thickness: int) -> None:
        if not len(box9):
            return
        corners = box_corners_batch(box9[:, :3], box9[:, 3:6], box9[:, 6])[:, [0, 1, 5, 4], :2]
        for c, color in zip(corners, colors):
            q = px(c)
            cv2.polylines(image, [q], True, color, thickness, cv2.LINE_AA)
            cv2.line(image, tuple(q.mean(axis=0).astype(int)), tuple((q[0] + q[1]) // 2), color, 1, cv2.LINE_AA)

    cv2.rectangle(image, tuple(px([[geo.x_range_m[1], geo.y_range_m[1]]])[0]),
                  tuple(px([[geo.x_range_m[0], geo.y_range_m[0]]])[0]), (70, 70, 70), 1)
    targets = batch.targets
    if targets is not None:
        for points in targets.map_points[index].detach().cpu().numpy():
            cv2.polylines(image, [px(points)], False, TARGET_COLOR, 1, cv2.LINE_AA)
        boxes(targets.boxes[index].detach().cpu().numpy(), [TARGET_COLOR] * len(targets.boxes[index]), 1)
        mask = targets.ego_future_mask[index].cpu().numpy()
        future = targets.ego_future_xy[index].detach().cpu().numpy()[mask]
        cv2.polylines(image, [px(np.vstack([[0.0, 0.0], future]))], False, EGO_FUTURE_COLOR, 3, cv2.LINE_AA)

    with torch.no_grad():
        map_scores, map_labels = output.map.cls_logits[-1, index].sigmoid().max(dim=-1)
        for score, cls, points in zip(map_scores.tolist(), map_labels.tolist(), output.map.points[-1, index].cpu().numpy()):
            if score >= score_threshold:
                cv2.polylines(image, [px(points)], False, MAP_COLORS[MAP_CLASSES[cls]], 2, cv2.LINE_AA)
        det_scores, det_labels = output.detection.cls_logits[-1, index].sigmoid().max(dim=-1)
        keep = (det_scores >= score_threshold).cpu().numpy()
        box9 = decode_boxes(output.detection.box_codes[-1, index]).cpu().numpy()[keep]
        colors = [CLASS_COLORS[DETECTION_CLASSES[c]] for c in det_labels.cpu().numpy()[keep]]
        best = output.trajectory.agent_mode_logits[index].argmax(dim=-1)
        trajectories = output.agent_trajectories_xy[index][torch.arange(best.numel()), best].cpu().numpy()[keep]
        for start, path, color in zip(box9[:, :2], trajectories, colors):
            cv2.polylines(image, [px(np.vstack([start, path]))], False, color, 1, cv2.LINE_AA)
        boxes(box9, colors, 2)
        plan = output.plan_xy[index].cpu().numpy()
    cv2.polylines(image, [px(np.vstack([[0.0, 0.0], plan]))], False, PLAN_COLOR, 2, cv2.LINE_AA)
    ego = np.array([[3.34, 0.925], [3.34, -0.925], [-0.74, -0.925], [-0.74, 0.925]])  # rear-axle origin
    cv2.fillPoly(image, [px(ego)], (255, 255, 255))
    label(image, title or "targets grey, predictions coloured; plan cyan, GT ego future magenta", (6, 18), 0.45)
    return image
