"""NAVSIM v1.1 sub-metrics (pdms.md §6–§8) on simulated ego states (S, J, T) — S samples, J trajectories each.

Every metric returns a value per trajectory and a validity mask (:class:`Metric`); reduction over samples is
the caller's (``score.py``). Frames: the current keyframe's ego frame; the ego box follows ``EgoModel``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.signal import savgol_filter

from genad_eval.pdms import areas
from genad_eval.pdms.constants import ComfortBounds, EgoModel, PdmsSettings, ScoringParams
from genad_eval.pdms.contacts import Contacts, ego_centres, find_contacts
from genad_eval.pdms.geometry import angle_from_heading, box_corners, segment_hits_box
from genad_eval.pdms.observation import Observation
from genad_eval.pdms.paths import Paths
from genad_eval.pdms.scene import SceneBatch
from genad_eval.pdms.tracker import SimStates


@dataclass(frozen=True)
class Metric:
    """A sub-metric per trajectory: ``value`` and ``valid`` (same shape), ``step`` the deciding step (−1: none)."""

    value: np.ndarray
    valid: np.ndarray
    step: np.ndarray | None = None


@dataclass(frozen=True)
class TrajectoryMetrics:
    """The sub-metrics of J trajectories per sample, each (S, J); ``progress_m`` is the raw progress (m)."""

    nc: Metric
    dac: Metric
    ttc: Metric
    comfort: Metric
    progress_m: Metric
    ddc: Metric | None = None

    @property
    def multiplier(self) -> np.ndarray:
        return self.nc.value * self.dac.value


def ego_corners(states: SimStates, ego: EgoModel) -> np.ndarray:
    """Ego box corners (…, T, 4, 2) in NAVSIM's order (FRONT_LEFT, REAR_LEFT, REAR_RIGHT, FRONT_RIGHT)."""
    cx, cy = ego_centres(states, ego)
    return box_corners(cx, cy, states.heading, ego.half_length_m, ego.half_width_m)


def drivable_area_compliance(batch: SceneBatch, corners: np.ndarray) -> tuple[Metric, np.ndarray]:
    """DAC (S, J) ∈ {0, 1}: every corner inside the drivable area at every step; and NON_DRIVABLE_AREA (S, J, T)."""
    s = np.arange(batch.size).reshape(-1, *([1] * (corners.ndim - 3)))
    inside = areas.corners_drivable(batch, s, corners)                       # (S, J, T, 4)
    off = ~inside.all(axis=-1)
    step = np.where(off.any(-1), off.argmax(-1), -1)
    return Metric(1.0 - off.any(-1), np.ones(off.shape[:2], bool), step), off


def _lane_flags(batch, corners, off, s, j, t) -> np.ndarray:
    """MULTIPLE_LANES or NON_DRIVABLE_AREA at the queried (sample, trajectory, step) triples."""
    return off[s, j, t] | areas.multiple_lanes(batch, s, corners[s, j, t])


def no_at_fault_collisions(batch: SceneBatch, states: SimStates, obs: Observation, contacts: Contacts,
                           corners: np.ndarray, off: np.ndarray, settings: PdmsSettings) -> Metric:
    """NC (S, J) ∈ {0, 0.5, 1} (pdms.md §7.1). A pair's first contact decides it: not at fault puts the object
    on the ignore list for good, at fault sets the multiplier (0 agents, 0.5 static objects)."""
    sc = settings.scoring
    shape = states.x.shape[:2]
    nc = np.ones(shape)
    step = np.full(shape, -1)
    hit = contacts.hit[:, :, 0]
    has = hit.any(axis=1)
    s, j, a = contacts.sample[has], contacts.traj[has], contacts.agent[has]
    t = hit[has].argmax(axis=1)
    if len(s):
        ego_speed = states.speed[s, j, t]
        stopped_ego = ego_speed <= sc.collision_stopped_speed_mps
        stopped_track = obs.is_static[s, a] | obs.stopped[s, a]
        ox, oy, oyaw = obs.x[s, a, t], obs.y[s, a, t], obs.yaw[s, a, t]
        behind = angle_from_heading(states.x[s, j, t], states.y[s, j, t], states.heading[s, j, t], ox, oy) \
            > sc.behind_angle_rad
        c = corners[s, j, t]
        front = segment_hits_box(c[:, 0, 0], c[:, 0, 1], c[:, 3, 0], c[:, 3, 1], ox, oy, oyaw,
                                 obs.half_l[s, a], obs.half_w[s, a])
        lateral = ~stopped_ego & ~stopped_track & ~behind & ~front
        lat_fault = np.zeros(len(s), bool)
        if lateral.any():
            lat_fault[lateral] = _lane_flags(batch, corners, off, s[lateral], j[lateral], t[lateral])
        fault = ~stopped_ego & (stopped_track | (~behind & (front | lat_fault)))
        mult = np.where(obs.is_static[s, a], sc.static_multiplier, sc.agent_multiplier)
        val = np.where(fault, mult, 1.0)
        np.minimum.at(nc, (s, j), val)
        first = np.full(shape, np.iinfo(np.int64).max)
        np.minimum.at(first, (s[fault], j[fault]), t[fault])
        step = np.where(first < np.iinfo(np.int64).max, first, -1)
    return Metric(nc, np.ones(shape, bool), step)


def time_to_collision(batch: SceneBatch, states: SimStates, obs: Observation, contacts: Contacts,
                      corners: np.ndarray, off: np.ndarray, settings: PdmsSettings) -> Metric:
    """TTC (S, J) ∈ {0, 1} (pdms.md §7.4): per pair, the first (step, offset) in time order where the projected
    ego meets the object while moving decides: a violation if the object is ahead (< 30°), or if the ego is
    across lanes, off-road or in an intersection and the object is not behind (≤ 150°); else the object is
    ignored from then on."""
    sc = settings.scoring
    shape = states.x.shape[:2]
    offs = np.asarray(contacts.offsets)
    moving = states.speed >= sc.ttc_stopped_speed_mps                         # (S, J, T)
    q = contacts.hit & moving[contacts.sample, contacts.traj][:, :, None]
    flat = q.reshape(len(q), q.shape[1] * q.shape[2])
    has = flat.any(axis=1)
    ttc = np.ones(shape)
    step = np.full(shape, -1)
    if has.any():
        first = flat[has].argmax(axis=1)
        t, ki = np.divmod(first, len(offs))
        s, j, a = contacts.sample[has], contacts.traj[has], contacts.agent[has]
        tk = t + offs[ki]
        ang = angle_from_heading(states.x[s, j, t], states.y[s, j, t], states.heading[s, j, t],
                                 obs.x[s, a, tk], obs.y[s, a, tk])
        ahead = ang < sc.ahead_angle_rad
        viol = ahead.copy()
        check = ~ahead & (ang <= sc.behind_angle_rad)
        if check.any():
            cs, cj, ct = s[check], j[check], t[check]
            flags = _lane_flags(batch, corners, off, cs, cj, ct)
            flags |= areas.in_intersection(batch, cs, states.x[cs, cj, ct], states.y[cs, cj, ct])
            viol[check] = flags
        ttc[s[viol], j[viol]] = 0.0
        big = np.iinfo(np.int64).max
        fs = np.full(shape, big)
        np.minimum.at(fs, (s[viol], j[viol]), t[viol])
        step = np.where(fs < big, fs, -1)
    return Metric(ttc, np.ones(shape, bool), step)


def _sg(x: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    window = min(window, x.shape[-1])
    return savgol_filter(x, window, order, deriv=deriv, delta=delta, axis=-1)


def comfort_signals(states: SimStates, dt: float, bounds: ComfortBounds = ComfortBounds()) -> dict[str, np.ndarray]:
    """NAVSIM's six comfort signals (…, T) (pdms.md §7.6; windows min(requested, T))."""
    n = states.x.shape[-1]
    ax, ay = states.ax, states.ay
    heading = states.heading
    dh = np.diff(heading, axis=-1)
    unwrapped = heading.copy()
    unwrapped[..., 1:] -= 2.0 * np.pi * np.cumsum(np.round(dh / (2.0 * np.pi)), axis=-1)
    amag = np.hypot(ax, ay)
    return {
        "lon_accel": _sg(ax, n, 2),
        "lat_accel": _sg(ay, n, 2),
        "jerk": _sg(_sg(amag, bounds.jerk_smoothing_window, 2), n, 2, deriv=1, delta=dt),
        "lon_jerk": _sg(_sg(ax, bounds.jerk_smoothing_window, 2), n, 2, deriv=1, delta=dt),
        "yaw_accel": _sg(unwrapped, bounds.yaw_window, 3, deriv=2, delta=dt),
        "yaw_rate": _sg(unwrapped, bounds.yaw_window, 2, deriv=1, delta=dt),
    }


def comfort(states: SimStates, dt: float, bounds: ComfortBounds = ComfortBounds()) -> Metric:
    """C ∈ {0, 1}: all six signals strictly within their bounds at every sample (values rounded to 8 decimals)."""
    sig = comfort_signals(states, dt, bounds)
    lim = {"lon_accel": bounds.lon_accel_mps2, "lat_accel": bounds.lat_accel_mps2, "jerk": bounds.jerk_mps3,
           "lon_jerk": bounds.lon_jerk_mps3, "yaw_accel": bounds.yaw_accel_radps2,
           "yaw_rate": bounds.yaw_rate_radps}
    bad = np.zeros(states.x.shape, bool)
    for k, (lo, hi) in lim.items():
        v = np.round(sig[k], 8)
        bad |= ~((lo < v) & (v < hi))
    step = np.where(bad.any(-1), bad.argmax(-1), -1)
    return Metric(1.0 - bad.any(-1), np.ones(bad.shape[:-1], bool), step)


def raw_progress(batch: SceneBatch, states: SimStates, ego: EgoModel, paths: Paths | None = None) -> Metric:
    """Progress (m, (S, J)) of the box centre along the route centreline from step 0 to the last step:
    max(0, s(c_T) − s(c_0)), s the arc length of the nearest centreline point (clamped to its ends);
    invalid where the sample has no centreline."""
    cx, cy = ego_centres(states, ego)
    s_n, j_n = cx.shape[:2]
    paths = Paths.from_batch(batch) if paths is None else paths
    ends = paths.project(np.concatenate([cx[..., 0], cx[..., -1]], 1), np.concatenate([cy[..., 0], cy[..., -1]], 1))
    prog = np.maximum(0.0, ends[:, j_n:] - ends[:, :j_n])
    ok = np.broadcast_to(paths.valid[:, None], (s_n, j_n)).copy()
    return Metric(np.where(ok, prog, 0.0), ok)


def ego_progress(progress_m: np.ndarray, multiplier: np.ndarray, normaliser_m: np.ndarray,
                 threshold_m: float) -> np.ndarray:
    """EP ∈ [0, 1] (pdms.md §7.5): q = progress · NC · DAC over Q, the best q of the compared trajectories;
    where Q ≤ threshold, 1 for a trajectory with NC · DAC > 0 and 0 otherwise."""
    q = progress_m * multiplier
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.clip(np.where(normaliser_m > 0, q / normaliser_m, 0.0), 0.0, 1.0)
    return np.where(normaliser_m > threshold_m, ratio, np.where(multiplier > 0, 1.0, 0.0))


def driving_direction_compliance(batch: SceneBatch, states: SimStates, settings: PdmsSettings) -> Metric:
    """DDC (S, J) ∈ {0, 0.5, 1} (weight 0, reported): the largest 1 s windowed sum of centre displacement
    outside the route lanes, against 2 m / 6 m. Invalid where the sample has no route lanes."""
    sc, grid = settings.scoring, settings.grid
    cx, cy = ego_centres(states, settings.ego)
    s_n, j_n, t_n = cx.shape
    s = np.broadcast_to(np.arange(s_n)[:, None, None], cx.shape)
    oncoming = ~areas.in_route_lanes(batch, s, cx, cy)
    d = np.zeros(cx.shape)
    d[..., 1:] = np.hypot(np.diff(cx, axis=-1), np.diff(cy, axis=-1)) * oncoming[..., 1:]
    h = int(round(sc.ddc_window_s / grid.dt_s))
    c = np.concatenate([np.zeros((s_n, j_n, 1)), np.cumsum(d, axis=-1)], axis=-1)
    lo = np.maximum(np.arange(t_n) - h, 0)
    window = c[..., np.arange(t_n) + 1] - c[..., lo]
    m = window.max(axis=-1)
    lo_t, hi_t = sc.ddc_thresholds_m
    val = np.where(m < lo_t, 1.0, np.where(m < hi_t, 0.5, 0.0))
    valid = np.broadcast_to(np.not_equal(batch.route_lanes, None)[:, None]
                            & ~shapely.is_empty(batch.route_lanes.astype(object))[:, None], (s_n, j_n))
    return Metric(val, valid.copy())


def evaluate_trajectories(batch: SceneBatch, states: SimStates, obs: Observation, settings: PdmsSettings,
                          with_ddc: bool = False, paths: Paths | None = None) -> TrajectoryMetrics:
    """NC, DAC, TTC, C and raw progress (and DDC) of states (S, J, T) against ``obs``."""
    sc, grid = settings.scoring, settings.grid
    corners = ego_corners(states, settings.ego)
    dac, off = drivable_area_compliance(batch, corners)
    offsets = tuple(sorted(set((0,) + tuple(sc.ttc_offsets_steps))))
    contacts = find_contacts(states, obs, settings.ego, grid.dt_s, offsets)
    nc = no_at_fault_collisions(batch, states, obs, contacts, corners, off, settings)
    ttc = time_to_collision(batch, states, obs, contacts, corners, off, settings)
    c = comfort(states, grid.dt_s, sc.comfort)
    prog = raw_progress(batch, states, settings.ego, paths)
    ddc = driving_direction_compliance(batch, states, settings) if with_ddc else None
    return TrajectoryMetrics(nc, dac, ttc, c, prog, ddc)


def pdm_score(nc, dac, ep, ttc, c, ddc, sc: ScoringParams) -> np.ndarray:
    """NC · DAC · (w_EP EP + w_TTC TTC + w_C C + w_DDC DDC) / Σw (NAVSIM v1.1: 5, 5, 2, 0)."""
    w = sc.ep_weight + sc.ttc_weight + sc.comfort_weight + sc.ddc_weight
    ddc_term = 0.0 if sc.ddc_weight == 0 else sc.ddc_weight * ddc
    return nc * dac * (sc.ep_weight * ep + sc.ttc_weight * ttc + sc.comfort_weight * c + ddc_term) / w
