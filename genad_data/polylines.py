"""Polylines resampled to a fixed number of points at equal arc-length spacing (VAD's resampling).

The ground floor of every part that compares or learns polylines: the converter's VAD vectors, the evaluator's map
AP and boundary checks, and the training targets. Points are (x, y) in metres in whatever frame the caller uses.
"""
from __future__ import annotations

import numpy as np

#: VAD's fixed number of points per map element.
VAD_NUM_POINTS = 20


def resample_polyline(points: np.ndarray, n: int = VAD_NUM_POINTS) -> np.ndarray:
    """``n`` points (n, 2) at equal arc-length spacing along a polyline (N, 2), both ends included.

    The same points as shapely's ``interpolate`` at ``linspace(0, length, n)`` (VAD's resampling); a closed
    polyline (first == last vertex) repeats its first point at the end. A polyline of zero length gives ``n``
    copies of its first point.
    """
    return resample_polylines([points], n)[0]


def resample_polylines(polylines, n: int = VAD_NUM_POINTS) -> np.ndarray:
    """:func:`resample_polyline` for many polylines at once: (L, n, 2)."""
    if len(polylines) == 0:
        return np.zeros((0, n, 2))
    arrays = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polylines]
    if any(len(a) == 0 for a in arrays):
        raise ValueError("resample_polyline: empty polyline")
    counts = np.array([len(a) for a in arrays])
    pts = np.concatenate(arrays)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    seg[starts[1:] - 1] = 0.0                       # no segment joins two polylines
    poly_of_seg = np.repeat(np.arange(len(arrays)), counts)[:-1]
    lengths = np.bincount(poly_of_seg, weights=seg, minlength=len(arrays))
    # One increasing arc-length axis for all polylines, each shifted past the previous one.
    base = np.concatenate([[0.0], np.cumsum(lengths + 1.0)[:-1]])
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    axis = cum - cum[starts][np.repeat(np.arange(len(arrays)), counts)] + np.repeat(base, counts)
    targets = base[:, None] + np.linspace(0.0, 1.0, n)[None, :] * lengths[:, None]       # (L, n)
    idx = np.searchsorted(axis, targets, side="right") - 1
    return interpolate_at(pts, axis, targets, idx, starts, counts)


def interpolate_at(pts: np.ndarray, axis: np.ndarray, targets: np.ndarray, idx: np.ndarray, starts: np.ndarray,
                   counts: np.ndarray) -> np.ndarray:
    """(L, n, 2) points at arc lengths ``targets`` (L, n) of L polylines stored one after another in ``pts``
    (P, 2) with cumulative arc lengths ``axis`` (P,), each starting at ``starts`` with ``counts`` vertices;
    ``idx`` (L, n): the vertex at or before each target (clipped here to the polyline's own segments).
    Linear interpolation between a vertex and the next (zero-length segments give the vertex)."""
    lo = starts[:, None]
    hi = (starts + counts - 2)[:, None]
    idx = np.clip(idx, lo, np.maximum(hi, lo))
    nxt = np.minimum(idx + 1, (starts + counts - 1)[:, None])
    span = axis[nxt] - axis[idx]
    frac = np.where(span > 0.0, (targets - axis[idx]) / np.where(span > 0.0, span, 1.0), 0.0)
    return pts[idx] + (pts[nxt] - pts[idx]) * np.clip(frac, 0.0, 1.0)[..., None]
