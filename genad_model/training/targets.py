"""Training targets of one keyframe from its shard row, in numpy (``genad_model.batch.Targets`` per sample).

A *row* is a mapping of shard column names to values shaped as ``genad_data.shards.reader.Keyframe`` gives them
(e.g. ``box_center_m`` (N, 3) float64, ``map_points_m`` a list of (P_i, 2) arrays). Everything is in the current
keyframe's ego frame (rear axle, x forward, y left, z up), metres, radians, m/s; T = 6 future steps, 0.5 s apart.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from genad_data.classes import MAP_CLASSES
from genad_data.map_cut import cut_map
from genad_data.polylines import resample_polyline
from genad_data.shards.schema import NUM_FUTURE
from genad_model.training.data_config import DataConfig

#: Box columns the targets read.
BOX_COLUMNS = ("box_label", "box_center_m", "box_size_wlh_m", "box_yaw_rad", "box_velocity_mps", "box_num_lidar_pts",
               "box_num_radar_pts", "box_future_poses", "box_future_mask")
#: Every column :func:`keyframe_targets` reads.
TARGET_COLUMNS = BOX_COLUMNS + ("map_class", "map_points_m", "ego_future_poses", "ego_future_mask", "driving_command")


@dataclass(frozen=True)
class KeyframeTargets:
    """Targets of one keyframe (N boxes kept, V map elements, T future steps, P map points).

    - ``boxes`` (N, 9) float32: centre x, y, z (m, geometric centre), size w, l, h (m), yaw (rad), velocity vx, vy
      (m/s; NaN → 0, as upstream);
    - ``labels`` (N,) int64: ``DETECTION_CLASSES`` index;
    - ``agent_future_xy`` (N, T, 2) float32: future centre minus the current centre (m), 0 where not annotated;
    - ``agent_future_mask`` (N, T) bool;
    - ``map_points`` (V, P, 2) float32, ``map_labels`` (V,) int64 (``MAP_CLASSES``), ``map_closed`` (V,) bool:
      the map cut to the BEV patch; a closed ring is P distinct points (no repeated first point);
    - ``ego_future_xy`` (T, 2) float32: the ego origin's future positions (m), 0 where not annotated;
      ``ego_future_mask`` (T,) bool;
    - ``command``: 0 right, 1 left, 2 straight.
    """

    boxes: np.ndarray
    labels: np.ndarray
    agent_future_xy: np.ndarray
    agent_future_mask: np.ndarray
    map_points: np.ndarray
    map_labels: np.ndarray
    map_closed: np.ndarray
    ego_future_xy: np.ndarray
    ego_future_mask: np.ndarray
    command: int


def box_targets(row: Mapping[str, Any], x_range_m: tuple[float, float], y_range_m: tuple[float, float],
                num_classes: int, steps: int = NUM_FUTURE) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (N, 9), labels (N,), agent_future_xy (N, T, 2), agent_future_mask (N, T)) of the boxes kept: a
    detection class (0 ≤ label < ``num_classes``), at least one LiDAR or radar point (upstream ``valid_flag``) and
    the centre strictly inside ``x_range_m`` × ``y_range_m`` (upstream's range filter)."""
    label = np.asarray(row["box_label"], dtype=np.int64).reshape(-1)
    centre = np.asarray(row["box_center_m"], dtype=np.float64).reshape(-1, 3)
    points = (np.asarray(row["box_num_lidar_pts"], dtype=np.int64).reshape(-1)
              + np.asarray(row["box_num_radar_pts"], dtype=np.int64).reshape(-1))
    keep = ((label >= 0) & (label < num_classes) & (points > 0)
            & (centre[:, 0] > x_range_m[0]) & (centre[:, 0] < x_range_m[1])
            & (centre[:, 1] > y_range_m[0]) & (centre[:, 1] < y_range_m[1]))
    centre = centre[keep]
    size = np.asarray(row["box_size_wlh_m"], dtype=np.float64).reshape(-1, 3)[keep]
    yaw = np.asarray(row["box_yaw_rad"], dtype=np.float64).reshape(-1)[keep]
    velocity = np.asarray(row["box_velocity_mps"], dtype=np.float64).reshape(-1, 2)[keep]
    velocity = np.where(np.isfinite(velocity), velocity, 0.0)
    future = np.asarray(row["box_future_poses"], dtype=np.float64).reshape(-1, steps, 3)[keep]
    mask = np.asarray(row["box_future_mask"], dtype=bool).reshape(-1, steps)[keep]
    offsets = np.where(mask[..., None], future[..., :2] - centre[:, None, :2], 0.0)
    boxes = np.concatenate([centre, size, yaw[:, None], velocity], axis=1)
    return boxes.astype(np.float32), label[keep], offsets.astype(np.float32), mask


def map_targets(classes: np.ndarray | Sequence[int], polylines: Sequence[np.ndarray],
                bounds: tuple[float, float, float, float], points: int,
                num_classes: int = len(MAP_CLASSES)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(map_points (V, P, 2), map_labels (V,), map_closed (V,)) of the polylines cut to the patch ``bounds`` =
    (x0, y0, x1, y1) with VAD's per-class rules (``genad_data.map_cut.cut_map``). Parts of fewer than 2 points or
    zero length are dropped; closed := first == last vertex; an open part is resampled to P points at equal arc
    length, a closed ring to P + 1 with the repeated last point dropped (P distinct points, so that the model's
    cyclic orderings of a ring are the same set of points)."""
    out_points, out_labels, out_closed = [], [], []
    for cls, line in cut_map(classes, polylines, bounds):
        if cls >= num_classes or len(line) < 2 or not np.any(np.linalg.norm(np.diff(line, axis=0), axis=1) > 0):
            continue
        closed = bool(np.array_equal(line[0], line[-1]))
        out_points.append(resample_polyline(line, points + 1)[:-1] if closed else resample_polyline(line, points))
        out_labels.append(cls)
        out_closed.append(closed)
    if not out_points:
        return np.zeros((0, points, 2), np.float32), np.zeros(0, np.int64), np.zeros(0, bool)
    return (np.stack(out_points).astype(np.float32), np.asarray(out_labels, dtype=np.int64),
            np.asarray(out_closed, dtype=bool))


def ego_state(row: Mapping[str, Any]) -> np.ndarray:
    """(5,) float32: (vx, vy) m/s, (ax, ay) m/s² (gravity removed), yaw rate rad/s of the row, in its own ego
    frame."""
    return np.concatenate([np.asarray(row["ego_velocity_mps"], dtype=np.float64).reshape(2),
                           np.asarray(row["ego_acceleration_mps2"], dtype=np.float64).reshape(2),
                           [float(row["ego_yaw_rate_radps"])]]).astype(np.float32)


def keyframe_targets(row: Mapping[str, Any], data: DataConfig) -> KeyframeTargets:
    """All targets of the keyframe ``row`` for the BEV patch and map points of ``data``."""
    boxes, labels, fut, fut_mask = box_targets(row, data.x_range_m, data.y_range_m, data.num_detection_classes,
                                               data.future_steps)
    map_points, map_labels, map_closed = map_targets(row["map_class"], row["map_points_m"], data.bounds,
                                                     data.map_points, data.num_map_classes)
    ego_mask = np.asarray(row["ego_future_mask"], dtype=bool).reshape(data.future_steps)
    ego_xy = np.asarray(row["ego_future_poses"], dtype=np.float64).reshape(data.future_steps, 3)[:, :2]
    return KeyframeTargets(boxes=boxes, labels=labels, agent_future_xy=fut, agent_future_mask=fut_mask,
                           map_points=map_points, map_labels=map_labels, map_closed=map_closed,
                           ego_future_xy=np.where(ego_mask[:, None], ego_xy, 0.0).astype(np.float32),
                           ego_future_mask=ego_mask, command=int(row["driving_command"]))
