"""One sample's scene for the PDM Score (:class:`PdmsScene`) and its batched form (:class:`SceneBatch`).

Frame: everything is in the **ego frame of the current keyframe** — origin at the rear axle, x forward, y left,
z ignored — in metres, radians (counter-clockwise from +x) and seconds; t = 0 is the keyframe.

What a converter fills (docs/pdms.md, "What the shards need"):

* the current ego state: body-frame velocity and acceleration (CAN bus or finite differences) and yaw rate;
* every annotated object of the current and the next keyframes at 2 Hz, keyed by instance: box centre x, y
  and yaw per keyframe t = 0, 0.5, …, 0.5 (K − 1) s with a presence mask (K = 9 reaches 4.0 s, what TTC's
  0.9 s look-ahead at 3 s needs; fewer keyframes mean the log ends earlier), length and width (nuScenes stores
  (w, l, h): reorder), whether it is a static object (nuScenes ``movable_object.*`` and ``static_object.*``:
  NC multiplier 0.5) and its velocity at its first keyframe in the window (NaN where unknown);
* the drivable area (a shapely (Multi)Polygon: the shards store the union of the map-expansion layers
  ``drivable_area``, ``road_segment``, ``lane``, ``lane_connector`` and ``carpark_area``: every surface a car may
  drive on), the lane and lane-connector polygons with an on-route flag each,
  the union of the intersection polygons (``road_segment`` with ``is_intersection``), and the route
  centreline (a polyline through the lanes the logged ego path follows, starting behind the ego and reaching
  ≥ 75 m ahead, the reference planner's leader corridor of 15 m/s × 5 s; the shards' runs from 20 m behind to
  120 m ahead, fewer where the lanes end), the map clipped to the shards' ego-frame patch x ∈ [−30, 90] m,
  y ∈ [−60, 60] m (NAVSIM: a 100 m half-width square).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

#: nuScenes category prefixes of static objects (NAVSIM: traffic cone, barrier, construction sign, generic object)
STATIC_CATEGORY_PREFIXES: tuple[str, ...] = ("movable_object.", "static_object.")


def is_static_category(category: str) -> bool:
    """Whether a nuScenes category is a static object for NC's 0.5 multiplier (everything else is an agent)."""
    return category.startswith(STATIC_CATEGORY_PREFIXES)


def _arr(x, shape_tail: tuple[int, ...], dtype=np.float64) -> np.ndarray:
    a = np.asarray(x, dtype=dtype)
    if a.shape[a.ndim - len(shape_tail):] != shape_tail:
        raise ValueError(f"expected an array (..., {shape_tail}), got {a.shape}")
    return a


@dataclass(frozen=True)
class PdmsScene:
    """Everything one sample's PDMS needs, in the current keyframe's ego frame (see the module docstring).

    ``ego_yaw_rate_radps`` sets the initial steering angle, atan(wheelbase · yaw rate / speed) above 0.5 m/s
    (``TrackerParams.initial_steering_from_yaw_rate``; NAVSIM starts with a steering angle of 0).
    """

    token: str
    ego_velocity_mps: np.ndarray              # (2,) body frame: longitudinal, lateral
    ego_acceleration_mps2: np.ndarray         # (2,) body frame
    ego_yaw_rate_radps: float
    agent_poses: np.ndarray                   # (A, K, 3) box-centre x, y (m), yaw (rad) at t = 0, 0.5, … s
    agent_present: np.ndarray                 # (A, K) bool
    agent_size_lw: np.ndarray                 # (A, 2) length (along yaw), width (m)
    agent_is_static: np.ndarray               # (A,) bool
    agent_velocity_mps: np.ndarray            # (A, 2) ego frame, at the first keyframe present; NaN unknown
    drivable_area: BaseGeometry
    lanes: tuple[BaseGeometry, ...]           # lane and lane-connector polygons
    lane_on_route: np.ndarray                 # (L,) bool
    intersections: BaseGeometry               # union of intersection polygons (may be empty)
    centreline: np.ndarray                    # (P, 2) the route centreline, in driving order
    speed_limit_mps: float = float("nan")     # nuScenes has none: the reference uses the fallback
    #: (2,) where the logged ego (rear axle) comes to rest within the horizon, NaN if it does not: the
    #: reference planner stops there (ReferenceParams.stop_where_the_log_stops)
    log_stop_xy: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    #: s: the last keyframe time at which the log is still at rest there, inf if it stays to the horizon's end:
    #: the stop holds until then (ReferenceParams.release_when_the_log_leaves)
    log_stop_until_s: float = float("inf")

    def __post_init__(self) -> None:
        a, k = np.shape(self.agent_present)[:2] if np.ndim(self.agent_present) == 2 else (0, 0)
        checks = [
            (np.shape(self.ego_velocity_mps) == (2,), "ego_velocity_mps (2,)"),
            (np.shape(self.ego_acceleration_mps2) == (2,), "ego_acceleration_mps2 (2,)"),
            (np.shape(self.agent_poses) == (a, k, 3), "agent_poses (A, K, 3)"),
            (np.shape(self.agent_size_lw) == (a, 2), "agent_size_lw (A, 2)"),
            (np.shape(self.agent_is_static) == (a,), "agent_is_static (A,)"),
            (np.shape(self.agent_velocity_mps) == (a, 2), "agent_velocity_mps (A, 2)"),
            (np.shape(self.lane_on_route) == (len(self.lanes),), "lane_on_route (L,)"),
            (np.ndim(self.centreline) == 2 and np.shape(self.centreline)[1] == 2, "centreline (P, 2)"),
        ]
        bad = [name for ok, name in checks if not ok]
        if bad:
            raise ValueError(f"PdmsScene {self.token}: wrong shapes: {', '.join(bad)}")

    @property
    def num_keyframes(self) -> int:
        return int(np.shape(self.agent_present)[1])


@dataclass(frozen=True)
class SceneBatch:
    """S scenes stacked: agents padded to A_max (``agent_valid``) and K_max keyframes; maps as shapely arrays
    (prepared) with the lanes flattened (``lane_scene`` names each lane's sample)."""

    tokens: tuple[str, ...]
    ego_vx: np.ndarray                        # (S,) m/s
    ego_vy: np.ndarray
    ego_ax: np.ndarray                        # (S,) m/s²
    ego_ay: np.ndarray
    ego_yaw_rate: np.ndarray                  # (S,) rad/s
    agent_poses: np.ndarray                   # (S, A, K, 3)
    agent_present: np.ndarray                 # (S, A, K)
    agent_valid: np.ndarray                   # (S, A)
    agent_half_l: np.ndarray                  # (S, A) m
    agent_half_w: np.ndarray
    agent_is_static: np.ndarray               # (S, A)
    agent_velocity: np.ndarray                # (S, A, 2), NaN unknown
    num_keyframes: np.ndarray                 # (S,) keyframes the log provides
    drivable: np.ndarray                      # (S,) geometries
    intersections: np.ndarray                 # (S,) geometries
    lanes: np.ndarray                         # (L,) geometries
    lane_scene: np.ndarray                    # (L,) int
    lane_on_route: np.ndarray                 # (L,) bool
    lane_bounds: np.ndarray                   # (L, 4) xmin, ymin, xmax, ymax
    centrelines: np.ndarray                   # (S,) LineStrings (None where fewer than 2 distinct points)
    speed_limit: np.ndarray                   # (S,) m/s, NaN unknown
    log_stop_xy: np.ndarray                   # (S, 2) m, NaN where the log does not stop
    log_stop_until_s: np.ndarray              # (S,) s, inf where the log stays at rest
    route_lanes: np.ndarray                   # (S,) union of the on-route lanes

    @property
    def size(self) -> int:
        return len(self.tokens)

    @staticmethod
    def stack(scenes: Sequence[PdmsScene], min_keyframes: int = 1) -> "SceneBatch":
        """Stack scenes (a Python pass over scenes; every later stage is vectorised)."""
        s = len(scenes)
        a_max = max([len(sc.agent_is_static) for sc in scenes] + [1])
        k_max = max([sc.num_keyframes for sc in scenes] + [min_keyframes])
        poses = np.zeros((s, a_max, k_max, 3))
        present = np.zeros((s, a_max, k_max), bool)
        valid = np.zeros((s, a_max), bool)
        size = np.ones((s, a_max, 2))
        static = np.zeros((s, a_max), bool)
        vel = np.zeros((s, a_max, 2))
        for i, sc in enumerate(scenes):
            a, k = np.shape(sc.agent_present)
            poses[i, :a, :k] = sc.agent_poses
            present[i, :a, :k] = sc.agent_present
            valid[i, :a] = True
            size[i, :a] = sc.agent_size_lw
            static[i, :a] = sc.agent_is_static
            vel[i, :a] = sc.agent_velocity_mps
        lanes, lane_scene, on_route = [], [], []
        for i, sc in enumerate(scenes):
            lanes.extend(sc.lanes)
            lane_scene.extend([i] * len(sc.lanes))
            on_route.extend(np.asarray(sc.lane_on_route, bool).tolist())
        lanes_arr = np.array(lanes + [None], dtype=object)[:-1]
        drivable = np.array([sc.drivable_area for sc in scenes] + [None], dtype=object)[:-1]
        inter = np.array([sc.intersections for sc in scenes] + [None], dtype=object)[:-1]
        lane_scene_arr = np.asarray(lane_scene, dtype=np.int64)
        on_route_arr = np.asarray(on_route, dtype=bool)
        route = np.array([shapely.union_all(lanes_arr[(lane_scene_arr == i) & on_route_arr])
                          for i in range(s)] + [None], dtype=object)[:-1] if s else np.zeros(0, object)
        cl = []
        for sc in scenes:
            pts = np.asarray(sc.centreline, dtype=np.float64)
            if len(pts):
                keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0.0, axis=1)])
                pts = pts[keep]
            cl.append(shapely.linestrings(pts) if len(pts) >= 2 else None)
        cl_arr = np.array(cl + [None], dtype=object)[:-1]
        for g in (drivable, inter, lanes_arr, route):
            shapely.prepare(g)
        bounds = shapely.bounds(lanes_arr) if len(lanes_arr) else np.zeros((0, 4))
        return SceneBatch(
            tokens=tuple(sc.token for sc in scenes),
            ego_vx=np.array([sc.ego_velocity_mps[0] for sc in scenes], float),
            ego_vy=np.array([sc.ego_velocity_mps[1] for sc in scenes], float),
            ego_ax=np.array([sc.ego_acceleration_mps2[0] for sc in scenes], float),
            ego_ay=np.array([sc.ego_acceleration_mps2[1] for sc in scenes], float),
            ego_yaw_rate=np.array([sc.ego_yaw_rate_radps for sc in scenes], float),
            agent_poses=poses, agent_present=present, agent_valid=valid,
            agent_half_l=0.5 * size[..., 0], agent_half_w=0.5 * size[..., 1],
            agent_is_static=static, agent_velocity=vel,
            num_keyframes=np.array([sc.num_keyframes for sc in scenes], int),
            drivable=drivable, intersections=inter, lanes=lanes_arr, lane_scene=lane_scene_arr,
            lane_on_route=on_route_arr, lane_bounds=bounds, centrelines=cl_arr,
            speed_limit=np.array([sc.speed_limit_mps for sc in scenes], float), route_lanes=route,
            log_stop_xy=np.array([np.asarray(sc.log_stop_xy, float).reshape(2) for sc in scenes]).reshape(s, 2),
            log_stop_until_s=np.array([sc.log_stop_until_s for sc in scenes], float))
