"""``PdmsScene`` s from the shards: ``load_pdms_scenes(shards_path, split)``.

Everything is put in the ego frame of each sample's keyframe (metres, radians; the ego ground plane: 3-D
transforms, then x, y and the yaw of the image of the x axis):

* the ego state: ``ego_velocity_mps``, ``ego_acceleration_mps2``, ``ego_yaw_rate_radps`` (CAN bus or poses);
* the agents: every box annotated at the keyframe or at one of the next ``NUM_OBSERVED_KEYFRAMES − 1`` keyframes
  of its scene (the rows that follow in the shards), keyed by instance, with their centre and yaw at each of
  those keyframes (presence mask), length and width (nuScenes' (w, l, h) reordered), static for
  ``movable_object.*`` / ``static_object.*``, and the velocity at their first keyframe (the devkit's
  ``box_velocity``, rotated into this ego frame; NaN where unknown);
* the map (``pdms_*`` columns, ``genad_data.convert.route_map``): drivable area, lanes with their on-route flag,
  intersections, the route centreline.
"""
from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np
import shapely

from genad_data.frames import wrap_angle
from genad_data.shards.schema import KEYFRAME_DT_S
from genad_eval.pdms.constants import DEFAULT_SETTINGS
from genad_eval.pdms.scene import PdmsScene, is_static_category

#: Keyframes of agent observation: t = 0, 0.5, …, 4.0 s (TTC looks 0.9 s past the 3 s horizon).
NUM_OBSERVED_KEYFRAMES: Final[int] = DEFAULT_SETTINGS.observation_keyframes

COLUMNS: Final[tuple[str, ...]] = (
    "sample_token", "next_sample_token", "ego2global", "ego_velocity_mps", "ego_acceleration_mps2",
    "ego_yaw_rate_radps", "box_center_m", "box_size_wlh_m", "box_yaw_rad", "box_velocity_mps", "box_category",
    "box_instance_token", "pdms_drivable_wkb", "pdms_intersection_wkb", "pdms_lane_wkb", "pdms_lane_on_route",
    "pdms_route_m", "ego_future_poses", "ego_future_mask")


def load_pdms_scenes(shards_path: Path | str, split: str | None = "val") -> dict[str, PdmsScene]:
    """The ``PdmsScene`` of every keyframe of ``split`` ('train' | 'val' | 'test' | 'all'/None)."""
    from genad_data.shards.reader import Shards

    shards = Shards.open(shards_path)
    rows = {kf.sample_token: kf for kf in shards.records(columns=list(COLUMNS), split=split, batch_size=512)}
    return {token: scene_of(kf, rows) for token, kf in rows.items()}


def scene_of(kf, rows: dict) -> PdmsScene:
    """The scene of keyframe ``kf`` (a ``Keyframe`` with ``COLUMNS``); ``rows``: token → keyframe of its scene."""
    global2ego = np.linalg.inv(np.asarray(kf.ego2global, dtype=np.float64))
    frames, row = [], kf
    while row is not None and len(frames) < NUM_OBSERVED_KEYFRAMES:
        frames.append(row)
        row = rows.get(row.next_sample_token) if row.next_sample_token else None
    instances: dict[str, int] = {}
    for frame in frames:
        for token in frame.box_instance_token:
            instances.setdefault(token, len(instances))
    n, k = len(instances), len(frames)     # fewer keyframes where the scene ends earlier
    poses = np.zeros((n, k, 3))
    present = np.zeros((n, k), bool)
    size_lw = np.ones((n, 2))
    static = np.zeros(n, bool)
    velocity = np.full((n, 2), np.nan)
    seen = np.zeros(n, bool)
    for j, frame in enumerate(frames):
        rel = global2ego @ np.asarray(frame.ego2global, dtype=np.float64)     # that keyframe's ego → this one
        rot, yaw_offset = rel[:3, :3], float(np.arctan2(rel[1, 0], rel[0, 0]))
        centers = np.asarray(frame.box_center_m, dtype=np.float64).reshape(-1, 3) @ rot.T + rel[:3, 3]
        yaws = np.asarray(frame.box_yaw_rad, dtype=np.float64).reshape(-1) + yaw_offset
        vel = np.asarray(frame.box_velocity_mps, dtype=np.float64).reshape(-1, 2) @ rot[:2, :2].T
        sizes = np.asarray(frame.box_size_wlh_m, dtype=np.float64).reshape(-1, 3)
        index = np.fromiter((instances[t] for t in frame.box_instance_token), np.int64,
                            len(frame.box_instance_token))
        if not len(index):
            continue
        poses[index, j] = np.stack([centers[:, 0], centers[:, 1], wrap_angle(yaws)], axis=1)
        present[index, j] = True
        first = ~seen[index]          # box size, class and velocity as first seen (NAVSIM's unique objects)
        if first.any():
            new = index[first]
            seen[new] = True
            size_lw[new] = sizes[first][:, [1, 0]]
            static[new] = [is_static_category(c) for c, f in zip(frame.box_category, first) if f]
            velocity[new] = vel[first]
    lanes = tuple(shapely.from_wkb(np.asarray(kf.pdms_lane_wkb, dtype=object))) if len(kf.pdms_lane_wkb) else ()
    stop_xy, stop_until_s = log_stop(kf.ego_future_poses, kf.ego_future_mask)
    return PdmsScene(
        token=kf.sample_token,
        ego_velocity_mps=np.asarray(kf.ego_velocity_mps, dtype=np.float64).reshape(2),
        ego_acceleration_mps2=np.asarray(kf.ego_acceleration_mps2, dtype=np.float64).reshape(2),
        ego_yaw_rate_radps=float(kf.ego_yaw_rate_radps),
        agent_poses=poses, agent_present=present, agent_size_lw=size_lw, agent_is_static=static,
        agent_velocity_mps=velocity,
        drivable_area=shapely.from_wkb(kf.pdms_drivable_wkb), lanes=lanes,
        lane_on_route=np.asarray(kf.pdms_lane_on_route, dtype=bool).reshape(len(lanes)),
        intersections=shapely.from_wkb(kf.pdms_intersection_wkb),
        centreline=np.asarray(kf.pdms_route_m, dtype=np.float64).reshape(-1, 2),
        log_stop_xy=stop_xy, log_stop_until_s=stop_until_s)


def log_stop(future_poses: np.ndarray, future_mask: np.ndarray,
             speed_mps: float = DEFAULT_SETTINGS.reference.log_stop_speed_mps,
             dt_s: float = KEYFRAME_DT_S) -> tuple[np.ndarray, float]:
    """Where and until when the logged ego rests within its future: ``(xy, until_s)``.

    ``xy`` (2,): the first logged future position (ego frame, m) reached by a keyframe step slower than
    ``speed_mps`` — where the log comes to rest — or NaN if it keeps moving (or has no future). ``until_s``: the
    last keyframe time (s) at which the log is still at rest, the one before its first later step at least
    ``speed_mps`` fast (it leaves the rest); inf where it does not leave (or does not stop)."""
    poses = np.asarray(future_poses, dtype=np.float64).reshape(-1, 3)[:, :2]
    mask = np.asarray(future_mask, dtype=bool).reshape(-1)
    known = len(mask) if mask.all() else int(np.argmin(mask))          # the future up to its first gap
    knots = np.concatenate([np.zeros((1, 2)), poses[:known]])          # t = 0 (the origin), dt_s, …
    slow = np.hypot(*np.diff(knots, axis=0).T) / dt_s < speed_mps       # step k: keyframe k → k + 1
    if not slow.any():
        return np.full(2, np.nan), np.inf
    rest = int(np.argmax(slow)) + 1                                      # the keyframe it comes to rest at
    leaves = np.flatnonzero(~slow[rest:])
    return knots[rest].copy(), (rest + int(leaves[0])) * dt_s if len(leaves) else np.inf
