"""Every constant of genad's PDM Score, as frozen settings (docs/pdms.md has the table with NAVSIM's values).

NAVSIM v1.1 values are kept unchanged except where a line says "genad:". Units: metres, seconds, radians,
m/s, m/s², m/s³. Time grid: ``dt_s`` = 0.1 s, ``num_steps`` = 30 → 31 samples, t = 0.0 … 3.0 s (NAVSIM: 40 steps,
4.0 s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from genad_data.shards.schema import KEYFRAME_DT_S


@dataclass(frozen=True)
class EgoModel:
    """The ego footprint and kinematics (rear-axle reference point, ego frame: x forward, y left).

    genad: nuScenes' Renault Zoe replaces NAVSIM's Chrysler Pacifica (2.297 × 5.176 m, wheelbase 3.089 m). The
    box is the 4.084 m × 1.85 m box of the VAD/UniAD evaluators, whose centre lies 0.5 m ahead of the LiDAR
    origin; the LiDAR sits ≈ 0.94 m ahead of the rear axle on nuScenes' calibration, so the box centre is
    1.44 m ahead of the rear axle. Wheelbase: the Zoe's 2.588 m.
    """

    length_m: float = 4.084
    width_m: float = 1.85
    rear_axle_to_center_m: float = 1.44
    wheelbase_m: float = 2.588

    @property
    def half_length_m(self) -> float:
        return 0.5 * self.length_m

    @property
    def half_width_m(self) -> float:
        return 0.5 * self.width_m

    @property
    def front_length_m(self) -> float:
        """Rear axle → front bumper (m)."""
        return self.rear_axle_to_center_m + self.half_length_m

    @property
    def rear_length_m(self) -> float:
        """Rear axle → rear bumper (m)."""
        return self.half_length_m - self.rear_axle_to_center_m


@dataclass(frozen=True)
class TimeGrid:
    """Simulation / scoring grid: ``num_steps`` steps of ``dt_s`` (genad: 30 × 0.1 s = 3 s; NAVSIM 40 × 0.1 s)."""

    dt_s: float = 0.1
    num_steps: int = 30
    #: interval of the plan's waypoints and of the logged agent keyframes (2 Hz)
    keyframe_dt_s: float = KEYFRAME_DT_S

    @property
    def num_samples(self) -> int:
        return self.num_steps + 1

    @property
    def horizon_s(self) -> float:
        return self.num_steps * self.dt_s

    @property
    def times_s(self) -> np.ndarray:
        """Sample times (s), (num_samples,)."""
        return np.arange(self.num_samples) * self.dt_s


@dataclass(frozen=True)
class TrackerParams:
    """LQR tracker and kinematic bicycle model (NAVSIM ``batch_lqr.py`` / ``batch_kinematic_bicycle.py``)."""

    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)   # lateral error, heading error, steering angle
    r_lateral: float = 1.0
    horizon_steps: int = 10                                     # 1.0 s lookahead
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    initial_curvature_penalty: float = 1e-10
    stopping_gain: float = 0.5
    stopping_velocity_mps: float = 0.2
    max_steering_rad: float = math.pi / 3
    accel_time_constant_s: float = 0.2
    steering_time_constant_s: float = 0.05
    #: start with the steering angle of the real current yaw rate, atan(wheelbase · ω / v) (above 0.5 m/s),
    #: instead of NAVSIM's 0: in a turn a straight-wheeled start lags the logged path and cuts the road edge
    #: (the logged path left the drivable area in 5 of 60 synthetic samples that way)
    initial_steering_from_yaw_rate: bool = True


@dataclass(frozen=True)
class ComfortBounds:
    """nuPlan's comfort bounds (strict: lower < value < upper, values rounded to 8 decimals)."""

    lon_accel_mps2: tuple[float, float] = (-4.05, 2.40)
    lat_accel_mps2: tuple[float, float] = (-4.89, 4.89)
    jerk_mps3: tuple[float, float] = (-8.37, 8.37)
    lon_jerk_mps3: tuple[float, float] = (-4.13, 4.13)
    yaw_accel_radps2: tuple[float, float] = (-1.93, 1.93)
    yaw_rate_radps: tuple[float, float] = (-0.95, 0.95)
    #: SG smoothing window of the acceleration inside the jerk metrics (NAVSIM: 8, even)
    jerk_smoothing_window: int = 8
    #: SG window of the yaw derivatives (NAVSIM: 5; polyorder 2 for the rate, 3 for the acceleration)
    yaw_window: int = 5


@dataclass(frozen=True)
class ScoringParams:
    """Sub-metric thresholds and the PDMS weights (NAVSIM v1.1 ``pdm_scorer.py``)."""

    ep_weight: float = 5.0
    ttc_weight: float = 5.0
    comfort_weight: float = 2.0
    ddc_weight: float = 0.0
    #: genad: NAVSIM's 5.0 m over 4 s, rescaled by 3/4 for the 3 s horizon
    progress_threshold_m: float = 3.75
    ttc_offsets_steps: tuple[int, ...] = (0, 3, 6, 9)           # 0, 0.3, 0.6, 0.9 s
    ttc_stopped_speed_mps: float = 0.005
    collision_stopped_speed_mps: float = 0.05                   # ego and track
    ahead_angle_rad: float = math.radians(30.0)
    behind_angle_rad: float = math.radians(150.0)
    static_multiplier: float = 0.5
    agent_multiplier: float = 0.0
    ddc_window_s: float = 1.0
    ddc_thresholds_m: tuple[float, float] = (2.0, 6.0)
    comfort: ComfortBounds = field(default_factory=ComfortBounds)


@dataclass(frozen=True)
class ReferenceParams:
    """The PDM-Closed equivalent (NAVSIM ``metric_cache_processor.py`` / ``batch_idm_policy.py``)."""

    speed_limit_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    #: nuScenes has no lane speed limits: NAVSIM's fallback target velocity is used everywhere
    fallback_speed_mps: float = 15.0
    lateral_offsets_m: tuple[float, ...] = (-1.0, 0.0, 1.0)
    min_gap_m: float = 1.0
    headway_s: float = 1.5
    accel_max_mps2: float = 1.5
    decel_max_mps2: float = 3.0
    accel_exponent: float = 10.0
    leader_update_steps: int = 2
    #: the leader corridor covers (max target speed × this) metres of path ahead of the ego
    corridor_horizon_s: float = 5.0
    #: nuScenes has no traffic-light states: where the logged ego comes to rest within the horizon (a keyframe
    #: step slower than ``log_stop_speed_mps``), the reference stops there too, as PDM-Closed stops at a red
    #: light (a static virtual leader; ``PdmsScene.log_stop_xy``). False: never stop (NAVSIM without lights)
    stop_where_the_log_stops: bool = True
    #: m/s: a keyframe step (0.5 s) slower than this is the log at rest; a later step at least this fast is
    #: the log leaving the rest
    log_stop_speed_mps: float = 0.5
    #: the virtual light turns green where the log leaves its rest within the horizon: the stop holds until
    #: ``PdmsScene.log_stop_until_s`` (the last keyframe still at rest, s) and the reference may drive on from
    #: the next leader update (≤ leader_update_steps × dt later). False: it holds for the whole horizon
    release_when_the_log_leaves: bool = True


@dataclass(frozen=True)
class PdmsSettings:
    """All settings of one PDMS evaluation."""

    ego: EgoModel = field(default_factory=EgoModel)
    grid: TimeGrid = field(default_factory=TimeGrid)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    scoring: ScoringParams = field(default_factory=ScoringParams)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    #: NAVSIM: a track seen in exactly one keyframe is present, at that pose, at every step ("hold"); "keyframe"
    #: keeps it only at its own step
    single_keyframe_tracks: str = "hold"

    @property
    def observation_steps(self) -> int:
        """Steps of agent boxes the scorer reads: 0 … num_steps + max TTC offset (v1: TTC at every step)."""
        return self.grid.num_steps + max(self.scoring.ttc_offsets_steps) + 1

    @property
    def observation_keyframes(self) -> int:
        """Logged keyframes (t = 0, keyframe_dt_s, …) that cover ``observation_steps`` (genad: 9, to 4.0 s)."""
        span_s = (self.observation_steps - 1) * self.grid.dt_s
        return int(math.ceil(round(span_s / self.grid.keyframe_dt_s, 9))) + 1


DEFAULT_SETTINGS = PdmsSettings()
