"""CAN bus messages (``can_bus/scene-XXXX_<message>.json``) consistent with the ego's simulated motion.

Rates: pose 50 Hz, ms_imu, steeranglefeedback, zoe_veh_info and zoesensors 100 Hz (the release logs
zoesensors at ~794 Hz), vehicle_monitor 2 Hz; ``meta`` holds per-message statistics and ``route`` the
planned route polyline. Frames and units as in nuScenes: ``pos`` in the global frame (m), ``orientation``
and ``q`` ego→global [w, x, y, z], ``vel``/``accel``/``rotation_rate`` in the ego frame (m/s, m/s² with
gravity on z, rad/s), ``steeranglefeedback.value`` the steering-wheel angle (rad, positive to the left).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from genad_data.atomic_io import write_json
from genad_data.frames import yaw_to_quaternion

GRAVITY_MPS2 = 9.81
STEERING_RATIO = 14.8           # steering-wheel angle / road-wheel angle
WHEEL_RADIUS_M = 0.305
MESSAGES = ("ms_imu", "pose", "steeranglefeedback", "vehicle_monitor", "zoesensors", "zoe_veh_info")


def _times_us(start_us: int, end_us: int, hz: float) -> np.ndarray:
    step = int(round(1e6 / hz))
    return np.arange(start_us, end_us + 1, step, dtype=np.int64)


def can_messages(ego_track, scene_start_us: int, start_s: float, end_s: float, wheelbase_m: float,
                 route_xy: np.ndarray, turn_signal) -> dict[str, object]:
    """All CAN messages of a scene from ``start_s`` to ``end_s`` (scene-relative seconds).

    ``turn_signal(t_s) -> (left, right)`` says whether the indicator is on.
    """
    t0_us = scene_start_us + int(round(start_s * 1e6))
    t1_us = scene_start_us + int(round(end_s * 1e6))

    def motion(times_us):
        t = (times_us - scene_start_us) / 1e6
        pose = ego_track.pose_at(t)
        return t, pose, ego_track.motion_at(t)

    out: dict[str, object] = {}
    ut, pose, m = motion(_times_us(t0_us, t1_us, 50.0))
    out["pose"] = [{
        "accel": [float(a), float(b), GRAVITY_MPS2],
        "orientation": [float(x) for x in yaw_to_quaternion(p[2])],
        "pos": [float(p[0]), float(p[1]), 0.0],
        "rotation_rate": [0.0, 0.0, float(w)],
        "utime": int(u),
        "vel": [float(v), 0.0, 0.0],
    } for u, p, a, b, w, v in zip(_times_us(t0_us, t1_us, 50.0), pose, m["accel_long"], m["accel_lat"],
                                     m["yaw_rate"], m["speed"])]
    times = _times_us(t0_us, t1_us, 100.0)
    _, pose, m = motion(times)
    steer = STEERING_RATIO * np.arctan(wheelbase_m * m["curvature"])
    out["ms_imu"] = [{
        "linear_accel": [float(a), float(b), GRAVITY_MPS2],
        "q": [float(x) for x in yaw_to_quaternion(p[2])],
        "rotation_rate": [0.0, 0.0, float(w)],
        "utime": int(u),
    } for u, p, a, b, w in zip(times, pose, m["accel_long"], m["accel_lat"], m["yaw_rate"])]
    out["steeranglefeedback"] = [{"utime": int(u), "value": float(s)} for u, s in zip(times, steer)]
    wheel_rpm = m["speed"] / (2 * np.pi * WHEEL_RADIUS_M) * 60.0
    odom = np.concatenate([[0.0], np.cumsum(m["speed"][1:] * 0.01)])
    out["zoe_veh_info"] = [{
        "FL_wheel_speed": float(r), "FR_wheel_speed": float(r), "RL_wheel_speed": float(r),
        "RR_wheel_speed": float(r), "left_solar": 0.0, "longitudinal_accel": float(a),
        "meanEffTorque": float(max(a, 0.0) * 120.0), "odom": float(d), "odom_speed": float(v * 3.6),
        "pedal_cc": float(np.clip(a / 2.0, 0, 1) * 100.0), "regen": float(np.clip(-a / 3.0, 0, 1) * 100.0),
        "requestedTorqueAfterProc": float(max(a, 0.0) * 120.0), "right_solar": 0.0,
        "steer_corrected": float(np.degrees(s)), "steer_offset_can": 0.0, "steer_raw": float(np.degrees(s)),
        "transversal_accel": float(b), "utime": int(u),
    } for u, r, a, b, d, v, s in zip(times, wheel_rpm, m["accel_long"], m["accel_lat"], odom, m["speed"], steer)]
    out["zoesensors"] = [{
        "brake_sensor": float(np.clip(-a / 6.0, 0, 1)), "steering_sensor": float(s),
        "throttle_sensor": float(np.clip(a / 2.0, 0, 1)), "utime": int(u),
    } for u, a, s in zip(times, m["accel_long"], steer)]
    times = _times_us(t0_us, t1_us, 2.0)
    t, _, m = motion(times)
    monitor = []
    for u, tt, v, a, w, c in zip(times, t, m["speed"], m["accel_long"], m["yaw_rate"], m["curvature"]):
        left, right = turn_signal(float(tt))
        monitor.append({
            "available_distance": 150, "battery_level": 80, "brake": int(np.clip(-a / 6.0, 0, 1) * 126),
            "brake_switch": 3 if a < -0.3 else 1, "gear_position": 7 if v > 0.05 else 0,
            "left_signal": int(left), "rear_left_rpm": float(v / (2 * np.pi * WHEEL_RADIUS_M) * 60),
            "rear_right_rpm": float(v / (2 * np.pi * WHEEL_RADIUS_M) * 60), "right_signal": int(right),
            "steering": float(np.degrees(STEERING_RATIO * np.arctan(wheelbase_m * c))),
            "steering_speed": 0, "throttle": int(np.clip(a / 2.0, 0, 1) * 200), "utime": int(u),
            "vehicle_speed": float(v * 3.6), "yaw_rate": float(np.degrees(w)),
        })
    out["vehicle_monitor"] = monitor
    meta = {}
    for name in MESSAGES:
        msgs = out[name]
        meta[name] = {"message_count": len(msgs), "first_utime": msgs[0]["utime"] if msgs else None,
                      "last_utime": msgs[-1]["utime"] if msgs else None}
    out["meta"] = meta
    out["route"] = [[float(x), float(y)] for x, y in route_xy]
    return out


def write_can_bus(can_dir: Path, scene_name: str, messages: dict[str, object]) -> None:
    """Write ``<can_dir>/<scene_name>_<message>.json`` for every message, each atomically."""
    for name, payload in messages.items():
        write_json(can_dir / f"{scene_name}_{name}.json", payload)
