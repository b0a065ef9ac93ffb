"""Ground truth for scoring, read from the shards (never the image bytes).

Everything is in the keyframe's **ego** frame (metres, radians), as the shards store it; protocols that
work in the LiDAR frame convert with ``lidar2ego`` (see ``genad_eval.frames``). Arrays per sample:

* ``ego_future_poses`` (6, 3) x, y, yaw of the ego origin at t+0.5 … t+3.0 s, ``ego_future_mask`` (6,);
* boxes of the keyframe: ``box_center`` (N, 3), ``box_size_wlh`` (N, 3), ``box_yaw`` (N,),
  ``box_velocity`` (N, 2) (NaN where unknown), ``box_label`` (N,) detection class id or −1,
  ``box_category`` (N,) nuScenes category names, ``box_attribute`` (N,) ('' none), ``box_visibility`` (N,)
  1..4, ``box_num_lidar_pts`` / ``box_num_radar_pts`` (N,), ``box_future_poses`` (N, 6, 3) x, y, yaw in the
  current ego frame, ``box_future_mask`` (N, 6);
* ``future_boxes``: for each of the 6 future keyframes the annotated boxes of *that* keyframe re-framed
  into the current ego frame (``FutureBoxes``), or None where the scene has no such keyframe;
* ``future_ego2ego`` (6, 4, 4): the future ego poses as full SE(3) transforms into the current ego frame
  (what the exact LiDAR-frame path needs, ``genad_eval.frames.gt_plan_path``); ``box_future_z`` (N, 6) the
  future box centres' heights in the current ego frame;
* the vector map: ``map_class`` (M,) 0 divider / 1 ped_crossing / 2 boundary and ``map_points`` (list of
  (P_i, 2) polylines), clipped to the shards' ego-frame patch (x ∈ [−35, 36], y ∈ [−20, 20] m); the same map
  vectorised on the evaluation patches themselves: ``map_lidar_class`` / ``map_lidar_points`` on VAD's 30 m × 60 m
  patch in the lidar ground-plane frame, ``map_bevplanner_class`` / ``map_bevplanner_points`` on BEV-Planner's
  60 m × 30 m patch about the ego origin (ego frame).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from genad_data.frames import wrap_angle


@dataclass(frozen=True)
class FutureBoxes:
    """The boxes annotated at one future keyframe, in the *current* keyframe's ego frame."""

    center: np.ndarray         # (M, 3) m
    size_wlh: np.ndarray       # (M, 3) m
    yaw: np.ndarray            # (M,) rad
    label: np.ndarray          # (M,) detection class id, -1 outside the 10 classes
    category: tuple[str, ...]  # (M,) nuScenes category names
    visibility: np.ndarray     # (M,) 1..4
    num_lidar_pts: np.ndarray  # (M,)
    num_radar_pts: np.ndarray  # (M,)
    instance: tuple[str, ...]  # (M,) instance tokens


@dataclass(frozen=True)
class SampleGT:
    """Ground truth of one keyframe (ego frame; see the module docstring)."""

    token: str
    scene_name: str
    index_in_scene: int
    timestamp_us: int
    ego2global: np.ndarray            # (4, 4)
    lidar2ego: np.ndarray             # (4, 4)
    ego_velocity: np.ndarray          # (2,) m/s, ego frame
    ego_acceleration: np.ndarray      # (2,) m/s^2
    ego_yaw_rate: float               # rad/s
    can_bus: np.ndarray               # (18,)
    command: int                      # 0 right, 1 left, 2 straight
    ego_history_poses: np.ndarray     # (4, 3)
    ego_history_mask: np.ndarray      # (4,)
    ego_future_poses: np.ndarray      # (6, 3)
    ego_future_mask: np.ndarray       # (6,)
    future_ego2ego: np.ndarray        # (6, 4, 4) future ego -> current ego, identity where the mask is False
    box_center: np.ndarray            # (N, 3)
    box_size_wlh: np.ndarray          # (N, 3)
    box_yaw: np.ndarray               # (N,)
    box_velocity: np.ndarray          # (N, 2)
    box_label: np.ndarray             # (N,)
    box_category: tuple[str, ...]
    box_attribute: tuple[str, ...]
    box_visibility: np.ndarray        # (N,)
    box_num_lidar_pts: np.ndarray     # (N,)
    box_num_radar_pts: np.ndarray     # (N,)
    box_instance: tuple[str, ...]
    box_future_poses: np.ndarray      # (N, 6, 3)
    box_future_mask: np.ndarray       # (N, 6)
    box_future_z: np.ndarray          # (N, 6) m, current ego frame
    future_boxes: tuple[FutureBoxes | None, ...]   # 6 entries
    map_class: np.ndarray             # (M,)
    map_points: tuple[np.ndarray, ...]  # M polylines (P_i, 2)
    map_lidar_class: np.ndarray                 # (M_l,) VAD's patch
    map_lidar_points: tuple[np.ndarray, ...]    # M_l polylines (P_i, 2), lidar ground-plane frame
    map_bevplanner_class: np.ndarray            # (M_b,) BEV-Planner's patch
    map_bevplanner_points: tuple[np.ndarray, ...]  # M_b polylines (P_i, 2), ego frame


# ---------------------------------------------------------------------------------------------- loading

def load_ground_truth(shards_path, split: str | None = "val") -> dict[str, SampleGT]:
    """Ground truth of every keyframe of ``split`` ('train' | 'val' | 'test' | 'all'/None) from the shards.

    Reads only the ground-truth columns (no image bytes). Future keyframes' boxes come from the rows that
    follow in the same scene (the shards hold whole scenes in time order) and are re-framed into the
    current keyframe's ego frame with the two ego poses.
    """
    from genad_data.shards.reader import Shards

    columns = ["sample_token", "scene_name", "index_in_scene", "timestamp_us", "next_sample_token", "split",
               "ego2global", "lidar2ego", "ego_velocity_mps", "ego_acceleration_mps2", "ego_yaw_rate_radps",
               "can_bus", "driving_command", "ego_history_poses", "ego_history_mask", "ego_future_poses",
               "ego_future_mask", "future_ego2ego", "box_center_m", "box_size_wlh_m", "box_yaw_rad", "box_velocity_mps", "box_label",
               "box_category", "box_attribute", "box_visibility", "box_num_lidar_pts", "box_num_radar_pts",
               "box_instance_token", "box_future_poses", "box_future_mask", "box_future_z_m", "map_class", "map_points_m",
               "map_lidar_class", "map_lidar_points_m", "map_bevplanner_class", "map_bevplanner_points_m"]
    shards = Shards.open(shards_path)
    # A scene belongs to one split, so the future keyframes of a row are rows of the same split.
    rows = {kf.sample_token: kf for kf in shards.records(columns=columns, split=split, batch_size=512)}
    # every inverse at once: the same LAPACK solve per matrix as one np.linalg.inv each, without its overhead
    inverses = np.linalg.inv(np.array([kf.ego2global for kf in rows.values()], dtype=np.float64).reshape(-1, 4, 4))
    strings: dict[str, tuple] = {}
    return {token: _sample_gt(kf, rows, g2e, strings) for (token, kf), g2e in zip(rows.items(), inverses)}


def _sample_gt(kf, rows, global2ego: np.ndarray, strings: dict) -> SampleGT:
    futures: list[FutureBoxes | None] = []
    nxt = kf.next_sample_token
    for _ in range(6):
        row = rows.get(nxt) if nxt else None
        if row is None:
            futures.append(None)
            nxt = ""
            continue
        futures.append(_reframed_boxes(row, global2ego @ row.ego2global, strings))
        nxt = row.next_sample_token
    return SampleGT(
        token=kf.sample_token, scene_name=kf.scene_name, index_in_scene=int(kf.index_in_scene),
        timestamp_us=int(kf.timestamp_us), ego2global=kf.ego2global, lidar2ego=kf.lidar2ego,
        ego_velocity=kf.ego_velocity_mps, ego_acceleration=kf.ego_acceleration_mps2,
        ego_yaw_rate=float(kf.ego_yaw_rate_radps), can_bus=kf.can_bus, command=int(kf.driving_command),
        ego_history_poses=kf.ego_history_poses, ego_history_mask=kf.ego_history_mask,
        ego_future_poses=kf.ego_future_poses, ego_future_mask=kf.ego_future_mask, future_ego2ego=kf.future_ego2ego,
        box_center=kf.box_center_m, box_size_wlh=kf.box_size_wlh_m, box_yaw=np.asarray(kf.box_yaw_rad, np.float64),
        box_velocity=kf.box_velocity_mps, box_label=kf.box_label, box_category=tuple(kf.box_category),
        box_attribute=tuple(kf.box_attribute), box_visibility=kf.box_visibility,
        box_num_lidar_pts=kf.box_num_lidar_pts, box_num_radar_pts=kf.box_num_radar_pts,
        box_instance=tuple(kf.box_instance_token), box_future_poses=kf.box_future_poses,
        box_future_mask=kf.box_future_mask, box_future_z=kf.box_future_z_m, future_boxes=tuple(futures),
        map_class=kf.map_class, map_points=tuple(kf.map_points_m), map_lidar_class=kf.map_lidar_class,
        map_lidar_points=tuple(kf.map_lidar_points_m), map_bevplanner_class=kf.map_bevplanner_class,
        map_bevplanner_points=tuple(kf.map_bevplanner_points_m))


def _reframed_boxes(row, current_from_future: np.ndarray, strings: dict | None = None) -> FutureBoxes:
    """The boxes of a future row in the current keyframe's ego frame. ``strings``: sample token → the row's
    (categories, instance tokens) tuples, shared by the (up to 6) keyframes that see the row as a future."""
    r, t = current_from_future[:3, :3], current_from_future[:3, 3]
    center = np.asarray(row.box_center_m, np.float64).reshape(-1, 3) @ r.T + t
    yaw = np.asarray(row.box_yaw_rad, np.float64) + np.arctan2(r[1, 0], r[0, 0])
    names = strings.get(row.sample_token) if strings is not None else None
    if names is None:
        names = (tuple(row.box_category), tuple(row.box_instance_token))
        if strings is not None:
            strings[row.sample_token] = names
    return FutureBoxes(center=center, size_wlh=row.box_size_wlh_m, yaw=wrap_angle(yaw),
                       label=row.box_label, category=names[0], visibility=row.box_visibility,
                       num_lidar_pts=row.box_num_lidar_pts, num_radar_pts=row.box_num_radar_pts,
                       instance=names[1])
