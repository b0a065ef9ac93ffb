"""A picture of one keyframe of a nuScenes-format dataset: the 6 cameras with the boxes projected, and a
bird's-eye view (ego frame, x forward pointing up) with the map, the boxes with headings and the ego path.

Reads only what is on disk (the JSON tables, the map expansion, the JPEGs), so it shows what a user gets.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import shapely

from genad_data.atomic_io import write_bytes
from genad_data.boxes import box_corners_batch
from genad_data.classes import detection_class
from genad_data.drawing import CLASS_COLORS, EGO_FUTURE_COLOR, draw_wireframe, encode_png, label
from genad_data.frames import transform_matrix
from genad_data.nuscenes.map_expansion import MapExpansion
from genad_data.nuscenes.tables import NuScenesTables
from genad_data.synth.scenario import EGO_CENTER_AHEAD_OF_REAR_AXLE_M, EGO_SIZE_WLH_M

BEV_RANGE_M = (-30.0, 50.0, -40.0, 40.0)   # x_min, x_max (forward), y_min, y_max (left), ego frame
BEV_PX_PER_M = 8.0


def keyframe_preview(dataroot: Path | str, version: str, sample_token: str | None = None,
                     tables: NuScenesTables | None = None, camera_width: int = 480) -> np.ndarray:
    """BGR image (H, W, 3): a 3 × 2 grid of the cameras beside the bird's-eye view of the keyframe."""
    root = Path(dataroot)
    tables = tables or NuScenesTables.load(root, version)
    if sample_token is None:
        samples = tables.records["sample"]
        sample_token = samples[len(samples) // 2]["token"]
    sample = tables.get("sample", sample_token)
    anns = [tables.get("sample_annotation", t) for t in tables.annotation_tokens(sample_token)]
    sd = tables.sample_data_by_channel[sample_token]
    cams = [_camera_panel(root, tables, sd[ch], anns, camera_width) for ch in
            ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT")]
    grid = np.vstack([np.hstack(cams[:3]), np.hstack(cams[3:])])
    bev = _bev_panel(root, tables, sample, sd["LIDAR_TOP"], anns)
    bev = cv2.resize(bev, (grid.shape[0] * bev.shape[1] // bev.shape[0], grid.shape[0]), interpolation=cv2.INTER_AREA)
    return np.hstack([grid, bev])


def _camera_panel(root: Path, tables: NuScenesTables, sd_token: str, anns: list[dict], width: int) -> np.ndarray:
    sd = tables.get("sample_data", sd_token)
    channel = tables.channel_of[sd_token]
    path = root / sd["filename"]
    image = cv2.imread(str(path)) if path.exists() else None
    if image is None:
        image = np.full((max(sd["height"], 9), max(sd["width"], 16), 3), 40, np.uint8)
        cv2.putText(image, "no image", (10, image.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (200, 200, 200), 2)
    calib = tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = tables.get("ego_pose", sd["ego_pose_token"])
    global2cam = (transform_matrix(calib["translation"], calib["rotation"], inverse=True)
                  @ transform_matrix(pose["translation"], pose["rotation"], inverse=True))
    k = np.asarray(calib["camera_intrinsic"])
    scale = image.shape[1] / max(sd["width"], 1) if sd["width"] else 1.0
    if anns:
        corners = _corners(anns)                                     # (N, 8, 3) global
        cam = corners @ global2cam[:3, :3].T + global2cam[:3, 3]
        for ann, c in zip(anns, cam):
            if (c[:, 2] < 0.5).any():
                continue
            uv = (c @ k.T)[:, :2] / c[:, 2:3] * scale
            if uv[:, 0].max() < 0 or uv[:, 0].min() > image.shape[1] or uv[:, 1].max() < 0 or uv[:, 1].min() > image.shape[0]:
                continue
            color = CLASS_COLORS[detection_class(tables.category_of(ann))]
            draw_wireframe(image, uv, color)
    image = cv2.resize(image, (width, width * image.shape[0] // image.shape[1]), interpolation=cv2.INTER_AREA)
    label(image, channel)
    return image


def _corners(anns: list[dict]) -> np.ndarray:
    from genad_data.frames import quaternion_yaw
    centers = np.array([a["translation"] for a in anns])
    sizes = np.array([a["size"] for a in anns])
    yaws = np.array([quaternion_yaw(a["rotation"]) for a in anns])
    return box_corners_batch(centers, sizes, yaws)


def _bev_panel(root: Path, tables: NuScenesTables, sample: dict, lidar_sd: str, anns: list[dict]) -> np.ndarray:
    x0, x1, y0, y1 = BEV_RANGE_M
    h, w = int((x1 - x0) * BEV_PX_PER_M), int((y1 - y0) * BEV_PX_PER_M)
    img = np.full((h, w, 3), 30, np.uint8)
    pose = tables.get("ego_pose", tables.get("sample_data", lidar_sd)["ego_pose_token"])
    global2ego = transform_matrix(pose["translation"], pose["rotation"], inverse=True)

    def px(xy_global: np.ndarray) -> np.ndarray:
        p = np.asarray(xy_global, np.float64).reshape(-1, 2)
        e = p @ global2ego[:2, :2].T + global2ego[:2, 3]
        return np.stack([(y1 - e[:, 1]) * BEV_PX_PER_M, (x1 - e[:, 0]) * BEV_PX_PER_M], axis=1)

    location = tables.location_of_sample(sample)
    emap = MapExpansion(root / "maps" / "expansion" / f"{location}.json")
    window = shapely.box(pose["translation"][0] - 80, pose["translation"][1] - 80,
                         pose["translation"][0] + 80, pose["translation"][1] + 80)

    def fill(layer: str, color) -> None:
        for g in emap.layer_geometries(layer):
            if not g.intersects(window):
                continue
            for poly in getattr(g, "geoms", [g]):
                cv2.fillPoly(img, [np.round(px(np.asarray(poly.exterior.coords))).astype(np.int32)], color)
                for hole in poly.interiors:
                    cv2.fillPoly(img, [np.round(px(np.asarray(hole.coords))).astype(np.int32)], (30, 30, 30))

    def lines(layer: str, color, thickness: int = 1) -> None:
        for g in emap.layer_geometries(layer):
            if g.intersects(window):
                cv2.polylines(img, [np.round(px(np.asarray(g.coords))).astype(np.int32)], False, color, thickness, cv2.LINE_AA)

    fill("walkway", (70, 70, 70))
    fill("carpark_area", (60, 60, 80))
    fill("road_segment", (95, 95, 95))
    fill("lane", (95, 95, 95))
    fill("ped_crossing", (150, 150, 150))
    lines("lane_divider", (230, 230, 230))
    lines("road_divider", (0, 200, 255), 2)

    if anns:
        corners = _corners(anns)[:, [0, 1, 5, 4], :2]  # footprint: front-left, front-right, rear-right, rear-left
        for ann, c in zip(anns, corners):
            color = CLASS_COLORS[detection_class(tables.category_of(ann))]
            q = np.round(px(c)).astype(np.int32)
            cv2.polylines(img, [q], True, color, 2, cv2.LINE_AA)
            front = (q[0] + q[1]) // 2
            centre = q.mean(axis=0).astype(np.int32)
            cv2.line(img, tuple(centre), tuple(front), color, 1, cv2.LINE_AA)

    # ego path: the ego positions of the scene's keyframes, past in grey, future in magenta
    scene_samples = [s for s in tables.records["sample"] if s["scene_token"] == sample["scene_token"]]
    now = next(i for i, s in enumerate(scene_samples) if s["token"] == sample["token"])
    path = []
    for s in scene_samples:
        sd = tables.get("sample_data", tables.sample_data_by_channel[s["token"]]["LIDAR_TOP"])
        path.append(tables.get("ego_pose", sd["ego_pose_token"])["translation"][:2])
    path_px = np.round(px(np.array(path))).astype(np.int32)
    cv2.polylines(img, [path_px[: now + 1]], False, (160, 160, 160), 2, cv2.LINE_AA)
    cv2.polylines(img, [path_px[now: now + 7]], False, EGO_FUTURE_COLOR, 3, cv2.LINE_AA)
    half_l, half_w = EGO_SIZE_WLH_M[1] / 2, EGO_SIZE_WLH_M[0] / 2
    c = EGO_CENTER_AHEAD_OF_REAR_AXLE_M  # the ego frame's origin is the rear axle
    ego = np.array([[c + half_l, half_w], [c + half_l, -half_w], [c - half_l, -half_w], [c - half_l, half_w]])
    ego_px = np.stack([(y1 - ego[:, 1]) * BEV_PX_PER_M, (x1 - ego[:, 0]) * BEV_PX_PER_M], axis=1)
    cv2.fillPoly(img, [np.round(ego_px).astype(np.int32)], (255, 255, 255))
    label(img, "BEV (ego frame, 8 px/m)")
    return img


def write_preview(path: Path | str, image: np.ndarray) -> None:
    """Write a PNG (atomically)."""
    write_bytes(path, encode_png(image))
