"""Non-keyframe sweeps (``genad-data synth --sweeps``): the sensors' clocks and what a sweep record points to.

nuScenes records every sensor continuously — the 6 cameras at ≈ 12 Hz, LIDAR_TOP at 20 Hz, the 5 radars at
≈ 13 Hz — and marks one frame per channel and sample as the keyframe (``is_key_frame``); the others are
sweeps (files under ``sweeps/``). Here every channel is a free-running clock of its nominal rate:

* LIDAR_TOP and the cameras are anchored on their keyframes, which keep exactly the timestamps a set
  without sweeps has (the sample time, and each camera's few ms before or after it); 0.5 s between
  keyframes is 10 LIDAR_TOP periods and 6 camera periods, so 9 and 5 sweeps lie between two keyframes.
* A radar runs on its own phase; its keyframe for a sample is its frame nearest to the sample timestamp
  (0.5 s is 6.5 radar periods: 5 or 6 sweeps between two keyframes).
* A channel's chain starts at its first keyframe (as in nuScenes, whose first keyframe of a scene has
  ``prev == ""``) and runs on for ``SWEEP_TAIL_S`` after the scene's last sample.
* A sweep's ``sample_token`` is the sample of the next keyframe of its channel (nuScenes: "the sample that
  follows it in time"); the sweeps after the last keyframe point to the last sample.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace

import numpy as np

from genad_data.classes import CAMERA_CHANNELS, LIDAR_CHANNEL, RADAR_CHANNELS

#: Nominal sensor rates of nuScenes (Hz).
CAMERA_RATE_HZ = 12
LIDAR_RATE_HZ = 20
RADAR_RATE_HZ = 13
#: How long every channel keeps recording after the scene's last sample (s): one sweep or two after it (our
#: choice; it puts a trainval-sized set's sample_data count within 1 % of nuScenes').
SWEEP_TAIL_S = 0.1
#: The channels of a set with sweeps, in the order records of equal timestamps are written.
SWEEP_CHANNELS = (LIDAR_CHANNEL, *CAMERA_CHANNELS, *RADAR_CHANNELS)


def rate_hz(channel: str) -> int:
    """The nominal rate of a nuScenes channel."""
    if channel == LIDAR_CHANNEL:
        return LIDAR_RATE_HZ
    if channel in CAMERA_CHANNELS:
        return CAMERA_RATE_HZ
    if channel in RADAR_CHANNELS:
        return RADAR_RATE_HZ
    raise ValueError(f"unknown channel {channel!r}")


def radar_phase_us(channel: str) -> int:
    """Offset of a radar's clock from the scene's first sample: the five radars spread over one period."""
    period = 1e6 / RADAR_RATE_HZ
    i = RADAR_CHANNELS.index(channel)
    return int(round(((i + 0.5) / len(RADAR_CHANNELS) - 0.5) * period))


def frame_times_us(anchor_us: int, n: np.ndarray, rate: int) -> np.ndarray:
    """Timestamps (µs, int64) of frames ``n`` of a clock of ``rate`` Hz whose frame 0 is at ``anchor_us``."""
    n = np.asarray(n, dtype=np.int64)
    return anchor_us + (2 * n * 1_000_000 + rate) // (2 * rate)   # n·10⁶/rate rounded to the µs


@dataclass(frozen=True)
class ChannelClock:
    """The frames of one channel in one scene: ``times_us`` (F,) strictly increasing, and ``key_index`` (K,),
    the position in ``times_us`` of the channel's keyframe of sample k."""

    times_us: np.ndarray
    key_index: np.ndarray

    def sample_index(self) -> np.ndarray:
        """(F,) the sample each frame belongs to: its own for a keyframe, the next keyframe's for a sweep, the
        last sample for the sweeps after the last keyframe."""
        following = np.searchsorted(self.key_index, np.arange(len(self.times_us)), side="left")
        return np.minimum(following, len(self.key_index) - 1)

    def is_key_frame(self) -> np.ndarray:
        out = np.zeros(len(self.times_us), dtype=bool)
        out[self.key_index] = True
        return out


def channel_clock(key_targets_us, rate: int, anchor_us: int, end_us: int, snap: bool) -> ChannelClock:
    """The frames of a ``rate`` Hz clock with frame 0 at ``anchor_us``, from the one nearest the first keyframe
    target to the last one at or before ``end_us`` (at least to the last keyframe).

    ``key_targets_us`` (K,) are the times the keyframes should have; the keyframe of sample k is the frame
    nearest its target. ``snap`` gives the keyframes exactly their targets (LIDAR_TOP and cameras, whose
    targets lie on the clock); otherwise they keep the clock's time (radars)."""
    targets = np.asarray(key_targets_us, dtype=np.int64)
    period_us = 1e6 / rate
    n_key = np.rint((targets - anchor_us) / period_us).astype(np.int64)
    if len(n_key) > 1 and np.any(np.diff(n_key) <= 0):
        raise ValueError(f"keyframes less than one {rate} Hz frame apart")
    n_last = max(int(n_key[-1]), int(math.floor((end_us - anchor_us) / period_us)) + 1)
    while n_last > n_key[-1] and frame_times_us(anchor_us, n_last, rate) > end_us:
        n_last -= 1
    n = np.arange(n_key[0], n_last + 1)
    times = frame_times_us(anchor_us, n, rate)
    key_index = n_key - n_key[0]
    if snap:
        times[key_index] = targets
    if np.any(np.diff(times) <= 0):
        raise ValueError("keyframe targets do not lie on the channel's clock")
    return ChannelClock(times, key_index)


# ---------------------------------------------------------------------------------------------- sweep blobs

def agents_at(keyframe_times_s: np.ndarray, keyframe_agents: list, t_s: float) -> list:
    """Agent states (``scenario.AgentState``) at ``t_s`` from the keyframe snapshots around it: an agent in both
    neighbouring keyframes is interpolated (position and speed linearly, yaw the short way round); one in only
    one of them (spawned or despawned in between, far from the ego) and every agent outside the keyframes'
    span moves on from its nearest snapshot at its speed along its heading."""
    times = np.asarray(keyframe_times_s, dtype=np.float64)
    k1 = min(int(np.searchsorted(times, t_s, side="left")), len(times) - 1)
    if times[k1] == t_s:
        return list(keyframe_agents[k1])
    if k1 == 0 or times[k1] < t_s:
        return [_moved(a, t_s - times[k1]) for a in keyframe_agents[k1]]
    k0 = k1 - 1
    w = (t_s - times[k0]) / (times[k1] - times[k0])
    after = {a.agent_id: a for a in keyframe_agents[k1]}
    out = []
    for a in keyframe_agents[k0]:
        b = after.pop(a.agent_id, None)
        out.append(_moved(a, t_s - times[k0]) if b is None else _between(a, b, w))
    out.extend(_moved(b, t_s - times[k1]) for b in after.values())
    return out


def _moved(a, dt_s: float):
    if a.speed_mps == 0.0 or dt_s == 0.0:
        return a
    x, y, z = a.center_m
    d = a.speed_mps * dt_s
    return replace(a, center_m=(x + d * math.cos(a.yaw_rad), y + d * math.sin(a.yaw_rad), z))


def _between(a, b, w: float):
    center = tuple(float(p + w * (q - p)) for p, q in zip(a.center_m, b.center_m))
    dyaw = (b.yaw_rad - a.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    return replace(a, center_m=center, yaw_rad=float(a.yaw_rad + w * dyaw),
                   speed_mps=float(a.speed_mps + w * (b.speed_mps - a.speed_mps)))


#: nuScenes' radar point fields (name, size in bytes, type) as the devkit's ``RadarPointCloud`` reads them.
_RADAR_FIELDS = (("x", 4, "F"), ("y", 4, "F"), ("z", 4, "F"), ("dyn_prop", 1, "I"), ("id", 2, "I"), ("rcs", 4, "F"),
                 ("vx", 4, "F"), ("vy", 4, "F"), ("vx_comp", 4, "F"), ("vy_comp", 4, "F"),
                 ("is_quality_valid", 1, "I"), ("ambig_state", 1, "I"), ("x_rms", 1, "I"), ("y_rms", 1, "I"),
                 ("invalid_state", 1, "I"), ("pdh0", 1, "I"), ("vx_rms", 1, "I"), ("vy_rms", 1, "I"))


def empty_radar_pcd() -> bytes:
    """A radar ``.pcd`` (PCD v0.7, binary) with no returns, written the way nuScenes marks an empty cloud: one
    point whose coordinates are NaN. Radar is not simulated, so every radar file is this one."""
    names, sizes, types = zip(*_RADAR_FIELDS)
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
              f"FIELDS {' '.join(names)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
              f"COUNT {' '.join('1' for _ in names)}\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA binary\n")
    codes = {("F", 4): "f", ("I", 1): "b", ("I", 2): "h"}
    fmt = "<" + "".join(codes[(t, s)] for s, t in zip(sizes, types))
    values = [math.nan if t == "F" else 0 for t in types]
    return header.encode("ascii") + struct.pack(fmt, *values) + b"\n"
