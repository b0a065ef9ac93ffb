"""The EP normaliser: a PDM-Closed equivalent (pdms.md §9), vectorised over samples and proposals.

Per sample: 3 paths (the route centreline and copies shifted ±1 m along its normal) × 5 IDM policies (target
speeds 0.2 … 1.0 × the speed limit; nuScenes has no speed limits, so NAVSIM's fallback 15 m/s is used) = 15
proposals of 31 poses (0 … 3 s). Each is tracked by the same LQR + bicycle simulation as the plan, scored by
the same scorer against PDM-Closed's constant-velocity forecast of the *current* agents (not the logged
future), with EP normalised among the 15; the best PDMS wins (first on ties). Its simulated states are the
reference trajectory that ``score.py`` scores against the logged future beside the plan. nuScenes has no
traffic-light states; instead, where the logged ego comes to rest within the horizon the proposals stop at the
same place (a static virtual leader), as PDM-Closed stops at a red light: the log shows where the road was
closed (``ReferenceParams.stop_where_the_log_stops``; NAVSIM has the light states instead). Where the log
leaves that rest again within the horizon, the light turns green then: the leader is there up to the last
keyframe at which the log is still at rest and gone from the next leader update on
(``ReferenceParams.release_when_the_log_leaves``, ``PdmsScene.log_stop_until_s``): the log's departure is the
only evidence of when the road opened, and the reference never passes the rest before the log could have.

genad's simplifications, stated:

* all three paths are parameterised by the **centreline's** arc length s (an offset path's point at s is the
  centreline point at s shifted along the centreline normal); NAVSIM re-measures the shifted polyline, which
  differs by a factor 1 ± 1/R on a curve of radius R;
* the IDM leader is found in the centreline's Frenet frame instead of by polygon tests: an object is in the
  proposal's corridor when its lateral distance to the path is within half the ego width plus the box's
  half extent across the path, and ahead when its centre projects ahead of the ego's rear axle; its gap is
  s_obj − (its half extent along the path) − (s_ego + ego front length), its speed the forecast velocity
  along the path tangent. The objects' Frenet coordinates move linearly (exact on straight roads);
* speed is clipped at 0 (the IDM never reverses).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from genad_eval.pdms.constants import PdmsSettings
from genad_eval.pdms.metrics import TrajectoryMetrics, ego_progress, evaluate_trajectories, pdm_score
from genad_eval.pdms.observation import Observation, constant_velocity_forecast
from genad_eval.pdms.paths import Paths
from genad_eval.pdms.scene import SceneBatch
from genad_eval.pdms.tracker import InitialState, SimStates, simulate


@dataclass(frozen=True)
class Reference:
    """The chosen reference per sample: its IDM rollout (the planner's output, poses (S, T, 3) before
    tracking), its simulated states (S, T), the winning proposal (S,) (index path · 5 + policy), every
    proposal's PDMS (S, 15) and metrics; ``valid`` (S,) where a centreline exists; the centrelines."""

    poses: np.ndarray
    states: SimStates
    choice: np.ndarray
    proposal_scores: np.ndarray
    proposal_metrics: TrajectoryMetrics
    valid: np.ndarray
    paths: Paths


def _frenet(paths: Paths, batch: SceneBatch, cv: Observation, dt: float) -> tuple[np.ndarray, ...]:
    """Agents' centreline coordinates at t = 0 and rates: s, d (m), v_s, v_d (m/s), half extents along /
    across the path (m), each (S, A)."""
    s_n, a_n = cv.x.shape[:2]
    s_a = paths.project(cv.x[:, :, 0], cv.y[:, :, 0])
    pose = paths.at(s_a)
    phi = pose[..., 2]
    tx, ty = np.cos(phi), np.sin(phi)
    d_a = -(cv.x[:, :, 0] - pose[..., 0]) * ty + (cv.y[:, :, 0] - pose[..., 1]) * tx
    vx = (cv.x[:, :, 1] - cv.x[:, :, 0]) / dt if cv.num_steps > 1 else np.zeros((s_n, a_n))
    vy = (cv.y[:, :, 1] - cv.y[:, :, 0]) / dt if cv.num_steps > 1 else np.zeros((s_n, a_n))
    v_s, v_d = vx * tx + vy * ty, -vx * ty + vy * tx
    rel = cv.yaw[:, :, 0] - phi
    along = cv.half_l * np.abs(np.cos(rel)) + cv.half_w * np.abs(np.sin(rel))
    across = cv.half_l * np.abs(np.sin(rel)) + cv.half_w * np.abs(np.cos(rel))
    return s_a, d_a, v_s, v_d, along, across


def reference_planner(batch: SceneBatch, settings: PdmsSettings = PdmsSettings()) -> Reference:
    """Run the PDM-Closed equivalent on every sample (module docstring)."""
    rp, grid, ego = settings.reference, settings.grid, settings.ego
    dt, n_t = grid.dt_s, grid.num_samples
    s_n = batch.size
    paths = Paths.from_batch(batch)
    limit = np.where(np.isfinite(batch.speed_limit), batch.speed_limit, rp.fallback_speed_mps)
    fr = np.asarray(rp.speed_limit_fractions)
    offs = np.asarray(rp.lateral_offsets_m)
    n_p = len(offs) * len(fr)
    offset = np.repeat(offs, len(fr))[None].repeat(s_n, 0)                      # (S, 15)
    target = limit[:, None] * np.tile(fr, len(offs))[None]                       # (S, 15)
    s0 = paths.project(np.zeros((s_n, 1)), np.zeros((s_n, 1)))[:, 0]
    cv = constant_velocity_forecast(batch, settings)
    keep = cv.present[:, :, 0]
    s_a, d_a, v_s, v_d, along, across = _frenet(paths, batch, cv, dt)
    # keep only agents that can enter some corridor within the horizon (compress the agent axis)
    horizon = grid.horizon_s
    d_end = d_a + v_d * horizon
    lat_lo, lat_hi = np.minimum(d_a, d_end) - across, np.maximum(d_a, d_end) + across
    near = keep & (lat_lo <= offs.max() + ego.half_width_m) & (lat_hi >= offs.min() - ego.half_width_m)
    a_max = max(int(near.sum(1).max()) if near.size else 0, 1)
    order = np.argsort(~near, axis=1, kind="stable")[:, :a_max]
    take = lambda z: np.take_along_axis(z, order, 1)  # noqa: E731
    ok_a = take(near)
    s_a, d_a, v_s, v_d, along, across = (take(z) for z in (s_a, d_a, v_s, v_d, along, across))
    static = take(batch.agent_is_static)
    v_lead_a = np.where(static, 0.0, v_s)
    corridor_end = s0[:, None] + target.max(1, keepdims=True) * rp.corridor_horizon_s     # (S, 1)
    # the virtual leader where the log stops: its rear min_gap ahead of the ego's front at the log's rest,
    # there up to the last step at rest (the light turns green where the log leaves)
    stop_lead = np.full(s_n, np.inf)
    hold_steps = np.full(s_n, np.inf)
    if rp.stop_where_the_log_stops:
        stops = np.isfinite(batch.log_stop_xy).all(axis=1) & paths.valid
        if stops.any():
            xy = np.where(stops[:, None], batch.log_stop_xy, 0.0)
            s_rest = paths.project(xy[:, :1], xy[:, 1:])[:, 0]
            stop_lead = np.where(stops, s_rest + ego.front_length_m + rp.min_gap_m, np.inf)
        if rp.release_when_the_log_leaves:
            hold_steps = np.floor(batch.log_stop_until_s / dt + 1e-9)       # inf: the log stays at rest
    # IDM rollouts, (S, 15)
    s = np.repeat(s0[:, None], n_p, 1)
    v = np.repeat(np.maximum(batch.ego_vx, 0.0)[:, None], n_p, 1)
    traj_s = np.zeros((s_n, n_p, n_t))
    traj_s[..., 0] = s
    lead_s = lead_v = lead_rear = None
    sqrt_ab = 2.0 * np.sqrt(rp.accel_max_mps2 * rp.decel_max_mps2)
    length = paths.length[:, None]
    for n in range(n_t - 1):
        if n % rp.leader_update_steps == 0:
            t = n * dt
            sa_t = s_a + v_s * t                                                  # (S, A)
            da_t = d_a + v_d * t
            inside = (ok_a[:, None] & (np.abs(da_t[:, None] - offset[..., None]) <= ego.half_width_m + across[:, None])
                      & (sa_t[:, None] > s[..., None])
                      & (sa_t[:, None] - along[:, None] <= corridor_end[..., None]))   # (S, 15, A)
            gap = np.maximum(sa_t[:, None] - along[:, None] - (s[..., None] + ego.front_length_m), 0.0)
            gap = np.where(inside, gap, np.inf)
            best = gap.argmin(-1)
            g = np.take_along_axis(gap, best[..., None], -1)[..., 0]
            lv = np.take_along_axis(np.broadcast_to(v_lead_a[:, None], gap.shape), best[..., None], -1)[..., 0]
            g_stop = np.maximum(stop_lead[:, None] - (s + ego.front_length_m), 0.0)        # (S, 15), inf: none
            g_stop = np.where((n <= hold_steps)[:, None], g_stop, np.inf)
            by_stop = g_stop < g
            g, lv = np.where(by_stop, g_stop, g), np.where(by_stop, 0.0, lv)
            has = np.isfinite(g)
            lead_s = np.where(has, s + np.where(has, g, 0.0), length)
            lead_v = np.where(has, lv, 0.0)
            lead_rear = np.where(has, 0.0, ego.half_length_m)
        s_star = rp.min_gap_m + v * rp.headway_s + v * (v - lead_v) / sqrt_ab
        s_alpha = np.maximum(lead_s - s - lead_rear, rp.min_gap_m)
        acc = rp.accel_max_mps2 * (1.0 - (v / target) ** rp.accel_exponent - (s_star / s_alpha) ** 2)
        acc = np.clip(acc, -rp.decel_max_mps2, rp.accel_max_mps2)
        s = np.clip(s + dt * v, 1e-5, length)
        v = np.maximum(v + dt * acc, 0.0)
        traj_s[..., n + 1] = s
    poses = paths.at(traj_s, offset[..., None])                                   # (S, 15, T, 3)
    init = InitialState.at_origin(batch.ego_vx, batch.ego_vy, batch.ego_ax, batch.ego_ay,
                                  batch.ego_yaw_rate).repeat(n_p)
    states = simulate(poses.reshape(s_n * n_p, n_t, 3), init, ego, grid, settings.tracker).reshape(s_n, n_p)
    m = evaluate_trajectories(batch, states, cv, settings, paths=paths)
    mult = m.multiplier
    q = m.progress_m.value * mult
    ep = ego_progress(m.progress_m.value, mult, q.max(1, keepdims=True), settings.scoring.progress_threshold_m)
    score = pdm_score(m.nc.value, m.dac.value, ep, m.ttc.value, m.comfort.value, 0.0, settings.scoring)
    choice = score.argmax(1)
    chosen = states.take((np.arange(s_n), choice))
    return Reference(poses[np.arange(s_n), choice], chosen, choice, score, m, paths.valid, paths)
