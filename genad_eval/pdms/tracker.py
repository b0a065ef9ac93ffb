"""LQR tracker + kinematic bicycle model (pdms.md §4), vectorised over trajectories.

All poses are rear-axle poses in one planar frame (genad: the current keyframe's ego frame); velocities and
accelerations are in the body frame (longitudinal, lateral). A reference is (B, T, 3) = x, y, heading on the
0.1 s grid; the simulation returns T states, state 0 being the initial (logged) state.

The two regularised least-squares fits of NAVSIM's ``batch_lqr_utils`` are solved exactly, in equivalent
variables: the speed fit's residual ‖Δp − dt·v·(cos θ, sin θ)‖² equals (Δp·(cos θ, sin θ) − dt·v)² plus a
term free of v, so its solution is one fixed linear map of the projected displacements; the curvature fit in
the curvatures κ_k themselves (κ̇_i = (κ_{i+1} − κ_i)/dt) is a tridiagonal system, solved by the Thomas
algorithm.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from genad_eval.pdms.constants import EgoModel, TimeGrid, TrackerParams
from genad_eval.pdms.geometry import wrap_angle


@dataclass(frozen=True)
class InitialState:
    """The current ego state (B,) per trajectory: rear-axle pose, body-frame velocity (m/s) and acceleration
    (m/s²), and optionally the real yaw rate (rad/s). Without it (or with
    ``TrackerParams.initial_steering_from_yaw_rate`` off) the steering angle and yaw rate start at 0, as in
    NAVSIM; with it the steering starts at atan(wheelbase · yaw rate / speed) above 0.5 m/s (clipped to the
    steering limit). Steering rate and yaw acceleration start at 0."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    yaw_rate: np.ndarray | None = None      # (B,) rad/s, the real current one; None: start straight (NAVSIM)

    @staticmethod
    def at_origin(vx, vy=0.0, ax=0.0, ay=0.0, yaw_rate=None) -> "InitialState":
        """States at the origin of the ego frame (heading 0) with the given velocity / acceleration (and yaw
        rate)."""
        vx = np.atleast_1d(np.asarray(vx, dtype=np.float64))
        z = np.zeros_like(vx)
        b = lambda v: np.broadcast_to(np.asarray(v, dtype=np.float64), vx.shape).copy()  # noqa: E731
        return InitialState(z, z.copy(), z.copy(), vx, b(vy), b(ax), b(ay), None if yaw_rate is None else b(yaw_rate))

    def repeat(self, k: int) -> "InitialState":
        """Each state repeated ``k`` times (sample-major), for k trajectories per sample."""
        return InitialState(*(None if getattr(self, f.name) is None else np.repeat(getattr(self, f.name), k)
                              for f in fields(self)))


@dataclass(frozen=True)
class SimStates:
    """Simulated ego states, each (B, T): NAVSIM's ``StateIndex`` fields (rear axle, body-frame velocity and
    acceleration; m, rad, m/s, m/s², rad/s, rad/s²)."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    steering: np.ndarray
    steering_rate: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray

    @property
    def speed(self) -> np.ndarray:
        """√(vx² + vy²) (m/s), (B, T)."""
        return np.hypot(self.vx, self.vy)

    def reshape(self, *shape: int) -> "SimStates":
        """Every field reshaped to ``shape`` + (T,)."""
        return SimStates(**{k: v.reshape(*shape, v.shape[-1]) for k, v in self.__dict__.items()})

    def take(self, index) -> "SimStates":
        """Every field indexed along its leading axes."""
        return SimStates(**{k: v[index] for k, v in self.__dict__.items()})


@lru_cache(maxsize=8)
def _speed_fit_operator(m: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """K (m, m): speed profile v = K·d from the m projected displacements d (m)."""
    lv = np.zeros((m, m))
    lv[:, 0] = 1.0
    for k in range(m):
        lv[k, 1:k + 1] = dt                      # v_k = v0 + dt Σ_{i<k} a_i
    a = dt * lv
    r = np.zeros((max(m - 2, 0), m))
    for i in range(m - 2):
        r[i, 1 + i], r[i, 2 + i] = -1.0, 1.0
    normal = a.T @ a + jerk_penalty * r.T @ r
    return lv @ np.linalg.pinv(normal) @ a.T


def _curvature_fit(dtheta: np.ndarray, v: np.ndarray, dt: float, rate_penalty: float,
                   initial_penalty: float) -> np.ndarray:
    """κ (B, m) minimising Σ(Δθ_k − dt v_k κ_k)² + rate_penalty Σ((κ_{i+1} − κ_i)/dt)² + initial_penalty κ_0²."""
    b, m = dtheta.shape
    lam = rate_penalty / dt ** 2
    w = (dt * v) ** 2
    diag = w + 2.0 * lam
    diag[:, 0] -= lam
    diag[:, -1] -= lam
    diag[:, 0] += initial_penalty
    off = -lam                                   # sub- and super-diagonal
    rhs = dt * v * dtheta
    c = np.empty((b, m))
    d = np.empty((b, m))
    c[:, 0] = off / diag[:, 0]
    d[:, 0] = rhs[:, 0] / diag[:, 0]
    for k in range(1, m):                        # Thomas algorithm (SPD tridiagonal), vectorised over B
        den = diag[:, k] - off * c[:, k - 1]
        c[:, k] = off / den
        d[:, k] = (rhs[:, k] - off * d[:, k - 1]) / den
    kappa = np.empty((b, m))
    kappa[:, -1] = d[:, -1]
    for k in range(m - 2, -1, -1):
        kappa[:, k] = d[:, k] - c[:, k] * kappa[:, k + 1]
    return kappa


def reference_profiles(reference: np.ndarray, dt: float, params: TrackerParams = TrackerParams()
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and curvature (1/m) profiles, each (B, T − 1), fitted to a reference (B, T, 3) (§4.2 a)."""
    d = np.diff(reference[..., :2], axis=1)
    th = reference[:, :-1, 2]
    proj = d[..., 0] * np.cos(th) + d[..., 1] * np.sin(th)
    k = _speed_fit_operator(proj.shape[1], float(dt), float(params.jerk_penalty))
    v = proj @ k.T
    dtheta = wrap_angle(np.diff(reference[..., 2], axis=1))
    kappa = _curvature_fit(dtheta, v, dt, params.curvature_rate_penalty, params.initial_curvature_penalty)
    return v, kappa


def simulate(reference: np.ndarray, init: InitialState, ego: EgoModel = EgoModel(), grid: TimeGrid = TimeGrid(),
             params: TrackerParams = TrackerParams()) -> SimStates:
    """Track ``reference`` (B, T, 3) from ``init`` for T − 1 steps of ``grid.dt_s``; returns (B, T) states."""
    reference = np.asarray(reference, dtype=np.float64)
    b, t_len = reference.shape[:2]
    dt, L, n_h = grid.dt_s, ego.wheelbase_m, params.horizon_steps
    v_prof, k_prof = reference_profiles(reference, dt, params)
    m = v_prof.shape[1]
    k_pad = np.concatenate([k_prof, np.repeat(k_prof[:, -1:], n_h, axis=1)], axis=1)
    q_e, q_psi, q_d = params.q_lateral
    b_lon = n_h * dt
    gain_a = dt / (dt + params.accel_time_constant_s)
    gain_d = dt / (dt + params.steering_time_constant_s)

    out = {k: np.zeros((b, t_len)) for k in ("x", "y", "heading", "vx", "vy", "ax", "ay", "steering",
                                            "steering_rate", "yaw_rate", "yaw_accel")}
    x, y, th = init.x.astype(float).copy(), init.y.astype(float).copy(), init.heading.astype(float).copy()
    v, acc = init.vx.astype(float).copy(), init.ax.astype(float).copy()
    delta, omega = np.zeros(b), np.zeros(b)
    if init.yaw_rate is not None and params.initial_steering_from_yaw_rate:
        moving = v > 0.5
        delta = np.where(moving, np.arctan(L * init.yaw_rate / np.where(moving, v, 1.0)), 0.0)
        delta = np.clip(delta, -params.max_steering_rad, params.max_steering_rad)
        omega = v * np.tan(delta) / L
    out["x"][:, 0], out["y"][:, 0], out["heading"][:, 0] = x, y, th
    out["vx"][:, 0], out["vy"][:, 0], out["ax"][:, 0], out["ay"][:, 0] = v, init.vy, acc, init.ay
    for i in range(t_len - 1):
        ri = min(i, m - 1)
        rx, ry, rth = reference[:, ri, 0], reference[:, ri, 1], reference[:, ri, 2]
        # tracking errors against reference index i
        e = -(x - rx) * np.sin(rth) + (y - ry) * np.cos(rth)
        psi = wrap_angle(th - rth)
        v_ref = v_prof[:, min(i + n_h, m - 1)]
        # longitudinal one-step LQR, or the stopping controller
        a_lqr = -b_lon * params.q_longitudinal * (v - v_ref) / (b_lon ** 2 * params.q_longitudinal
                                                                + params.r_longitudinal)
        stop = (v_ref <= params.stopping_velocity_mps) & (v <= params.stopping_velocity_mps)
        a_cmd = np.where(stop, -params.stopping_gain * (v - v_ref), a_lqr)
        # lateral one-step LQR over the horizon: w = A x0 + g, bu = B (u held constant)
        we, wpsi, wd = e.copy(), psi.copy(), delta.copy()
        be, bpsi, bd = np.zeros(b), np.zeros(b), np.zeros(b)
        for j in range(n_h):
            vh = v + j * dt * a_cmd
            kap = k_pad[:, min(i, m - 1) + j]
            we, wpsi = we + dt * vh * wpsi, wpsi + dt * vh * (wd / L - kap)
            be, bpsi, bd = be + dt * vh * bpsi, bpsi + dt * vh * bd / L, bd + dt
        wpsi, wd = wrap_angle(wpsi), wrap_angle(wd)
        num = q_e * be * we + q_psi * bpsi * wpsi + q_d * bd * wd
        den = q_e * be * be + q_psi * bpsi * bpsi + q_d * bd * bd + params.r_lateral
        u_cmd = np.where(stop, 0.0, -num / den)
        # kinematic bicycle model with first-order command delays, explicit Euler
        acc_new = acc + gain_a * (a_cmd - acc)
        d_ideal = delta + dt * u_cmd
        d_filt = delta + gain_d * (d_ideal - delta)
        d_rate = (d_filt - delta) / dt
        x = x + dt * v * np.cos(th)
        y = y + dt * v * np.sin(th)
        th = wrap_angle(th + dt * v * np.tan(delta) / L)
        v = v + dt * acc_new
        delta = np.clip(delta + dt * d_rate, -params.max_steering_rad, params.max_steering_rad)
        omega_new = v * np.tan(delta) / L
        acc = acc_new
        o = out
        o["x"][:, i + 1], o["y"][:, i + 1], o["heading"][:, i + 1] = x, y, th
        o["vx"][:, i + 1], o["ax"][:, i + 1] = v, acc
        o["steering"][:, i + 1], o["steering_rate"][:, i + 1] = delta, d_rate
        o["yaw_rate"][:, i + 1], o["yaw_accel"][:, i + 1] = omega_new, (omega_new - omega) / dt
        omega = omega_new
    return SimStates(**out)
