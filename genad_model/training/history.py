"""The frames of a sample: which previous keyframes, and the ego motion and previous-BEV flags between them.

A window has F = history_frames + 1 rows, oldest first, the current keyframe last. Upstream (VAD / GenAD
``prepare_train_data``) takes, in training, a random ``history_frames`` of the ``history_pool`` (3) previous
keyframes and sorts them in time; at test time the immediately previous ones. Keyframes before the start of the
scene are missing.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from genad_model.training.data_config import HistoryPad


def select_history(previous: Sequence[int], history_frames: int, history_pool: int,
                   rng: np.random.Generator | None) -> list[int | None]:
    """The history rows, oldest first (``history_frames`` entries; None = before the start of the scene).

    ``previous``: the earlier keyframes of the scene, most recent first (``ShardIndex.previous``). With ``rng``
    (training), ``history_frames`` of the slots 1 … ``history_pool`` keyframes back are drawn without replacement
    (slots before the scene start are missing, as upstream); without it, slots 1 … ``history_frames``."""
    if rng is None:
        slots = np.arange(1, history_frames + 1)
    else:
        slots = np.sort(rng.choice(np.arange(1, history_pool + 1), size=history_frames, replace=False))
    return [int(previous[k - 1]) if k <= len(previous) else None for k in slots[::-1]]


def pad_history(window: Sequence[int | None], current: int, pad: HistoryPad) -> tuple[list[int], np.ndarray]:
    """(source keyframe of each of the F rows, present (F,) bool) for ``window`` (history, oldest first) plus the
    ``current`` keyframe. Missing rows (always the oldest) take the current keyframe with ``present`` False
    (``"invalid"``) or the oldest keyframe present with ``present`` True (``"duplicate"``, upstream)."""
    rows = [*window, current]
    present = np.array([r is not None for r in rows])
    if pad == "duplicate":
        oldest = next(r for r in rows if r is not None)
        return [oldest if r is None else r for r in rows], np.ones(len(rows), dtype=bool)
    return [current if r is None else r for r in rows], present


def relative_motion(ego2global_prev: np.ndarray, ego2global: np.ndarray) -> np.ndarray:
    """(3,) (x m, y m, yaw rad) of a frame's ego pose in the previous frame's ego frame: T = inv(E_prev) @ E,
    (T[0, 3], T[1, 3], atan2(T[1, 0], T[0, 0]))."""
    t = np.linalg.solve(np.asarray(ego2global_prev, dtype=np.float64), np.asarray(ego2global, dtype=np.float64))
    return np.array([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])


def window_motion(ego2global: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ego_motion (F, 3) float32, prev_valid (F,) bool) of a window with poses ``ego2global`` (F, 4, 4).

    prev_valid[f] is True iff f > 0 and rows f − 1 and f are both present (every present row is a keyframe of the
    current scene, in time order); ego_motion[f] is row f's pose in row f − 1's ego frame there, zeros elsewhere
    (row 0 included)."""
    present = np.asarray(present, dtype=bool)
    frames = len(present)
    prev_valid = np.zeros(frames, dtype=bool)
    prev_valid[1:] = present[1:] & present[:-1]
    motion = np.zeros((frames, 3))
    for f in np.flatnonzero(prev_valid):
        motion[f] = relative_motion(ego2global[f - 1], ego2global[f])
    return motion.astype(np.float32), prev_valid
