"""``genad-data show``: one keyframe from the shards — the bird's-eye view (ego frame: the vector map, boxes with
headings, agent futures, the ego future) beside the 6 camera images with the boxes projected through ``ego2img``."""
from __future__ import annotations

import cv2
import numpy as np

from genad_data.boxes import box_corners_batch
from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_data.drawing import CLASS_COLORS, EGO_FUTURE_COLOR, MAP_COLORS, draw_wireframe, label
from genad_data.shards.reader import Keyframe

BEV_X_M = (-30.0, 50.0)   # forward extent shown (ego x), metres
BEV_Y_M = (-40.0, 40.0)   # lateral extent shown (ego y, left positive)
PX_PER_M = 8.0
CAMERA_GRID = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT")


def _class_name(label_id: int) -> str | None:
    return DETECTION_CLASSES[label_id] if 0 <= label_id < len(DETECTION_CLASSES) else None


def bev_image(kf: Keyframe) -> np.ndarray:
    """The bird's-eye view of a keyframe (x forward pointing up), BGR."""
    h = int((BEV_X_M[1] - BEV_X_M[0]) * PX_PER_M)
    w = int((BEV_Y_M[1] - BEV_Y_M[0]) * PX_PER_M)
    img = np.full((h, w, 3), 25, np.uint8)

    def px(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return np.round(np.stack([(BEV_Y_M[1] - xy[:, 1]) * PX_PER_M, (BEV_X_M[1] - xy[:, 0]) * PX_PER_M], 1)).astype(np.int32)

    for cls, pts in zip(kf.map_class, kf.map_points_m):
        cv2.polylines(img, [px(pts)], False, MAP_COLORS[MAP_CLASSES[int(cls)]], 2, cv2.LINE_AA)
    if len(kf.box_center_m):
        corners = box_corners_batch(kf.box_center_m, kf.box_size_wlh_m, kf.box_yaw_rad)[:, [0, 1, 5, 4], :2]
        for i, c in enumerate(corners):
            color = CLASS_COLORS[_class_name(int(kf.box_label[i]))]
            future = kf.box_future_poses[i][kf.box_future_mask[i]][:, :2]
            if len(future):
                cv2.polylines(img, [px(np.vstack([kf.box_center_m[i][:2], future]))], False, color, 1, cv2.LINE_AA)
            q = px(c)
            cv2.polylines(img, [q], True, color, 2, cv2.LINE_AA)
            cv2.line(img, tuple(q.mean(axis=0).astype(int)), tuple(((q[0] + q[1]) // 2)), color, 1, cv2.LINE_AA)
    future = kf.ego_future_poses[kf.ego_future_mask][:, :2]
    cv2.polylines(img, [px(np.vstack([[0.0, 0.0], future]))], False, EGO_FUTURE_COLOR, 3, cv2.LINE_AA)
    ego = np.array([[3.34, 0.925], [3.34, -0.925], [-0.74, -0.925], [-0.74, 0.925]])  # Zoe-sized, rear-axle origin
    cv2.fillPoly(img, [px(ego)], (255, 255, 255))
    label(img, f"BEV ego frame  command: {('right', 'left', 'straight')[int(kf.driving_command)]}")
    return img


def camera_image(kf: Keyframe, i: int, width: int = 480) -> np.ndarray:
    """Camera ``i`` of the keyframe with its boxes projected, resized to ``width``, BGR."""
    jpeg = kf.cam_jpeg[i]
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR) if jpeg else None
    if image is None:
        image = np.full((int(kf.cam_height[i]), int(kf.cam_width[i]), 3), 40, np.uint8)
        label(image, "no image", (10, image.shape[0] // 2), 1.0)
    if len(kf.box_center_m):
        corners = box_corners_batch(kf.box_center_m, kf.box_size_wlh_m, kf.box_yaw_rad)   # (N, 8, 3) ego
        hom = np.concatenate([corners, np.ones(corners.shape[:2] + (1,))], axis=2) @ kf.ego2img[i].T
        for n in range(len(corners)):
            d = hom[n, :, 2]
            if (d < 0.5).any():
                continue
            uv = hom[n, :, :2] / d[:, None]
            if uv[:, 0].max() < 0 or uv[:, 0].min() > image.shape[1] or uv[:, 1].max() < 0 or uv[:, 1].min() > image.shape[0]:
                continue
            draw_wireframe(image, uv, CLASS_COLORS[_class_name(int(kf.box_label[n]))])
    image = cv2.resize(image, (width, width * image.shape[0] // image.shape[1]), interpolation=cv2.INTER_AREA)
    label(image, kf.cam_channel[i])
    return image


def keyframe_image(kf: Keyframe) -> np.ndarray:
    """The 6 cameras (3 × 2) beside the bird's-eye view, BGR."""
    order = [list(kf.cam_channel).index(ch) for ch in CAMERA_GRID]
    cams = [camera_image(kf, i) for i in order]
    grid = np.vstack([np.hstack(cams[:3]), np.hstack(cams[3:])])
    bev = bev_image(kf)
    bev = cv2.resize(bev, (grid.shape[0] * bev.shape[1] // bev.shape[0], grid.shape[0]), interpolation=cv2.INTER_AREA)
    return np.hstack([grid, bev])
