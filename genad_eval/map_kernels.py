"""Map AP's inner loops: in C where the library builds (``genad_eval/map_kernels.c``, ``genad_eval.c_build``), else
with numpy; the same values, bit for bit (the C code performs numpy's IEEE operations in numpy's order).

* ``nearest(p, g)``: for k pairs of polylines (k, N, 2) × (k, M, 2), each point's nearest point of the other
  polyline and its squared distance, without the (k, N, M) array of squared distances (≈ 3× faster);
* ``interpolate_at(...)``: ``genad_data.polylines.interpolate_at``, the linear interpolation at arc lengths that
  resampling ends with, in one pass instead of a dozen (L, n) temporaries.
"""
from __future__ import annotations

import ctypes

import numpy as np

from genad_data.polylines import interpolate_at as _interpolate_at_numpy

_LIBRARY: list = []


def _library():
    """The ctypes library of genad_eval/map_kernels.c, or None (built or loaded once per process)."""
    if not _LIBRARY:
        from genad_eval import c_build

        lib = c_build.library("map_kernels")
        if lib is not None:
            i64, ptr = ctypes.c_int64, ctypes.c_void_p
            lib.nearest_points.restype = lib.nearest_points_plain.restype = lib.interpolate_at.restype = None
            lib.nearest_points.argtypes = [ptr, ptr, i64, i64, i64, ptr, ptr, ptr, ptr]
            lib.nearest_points_plain.argtypes = lib.nearest_points.argtypes
            lib.interpolate_at.argtypes = [ptr, ptr, ptr, ptr, ptr, ptr, i64, i64, ptr]
        _LIBRARY.append(lib)
    return _LIBRARY[0]


def squared_distances(p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(k, N, M) squared distances (px − gx)² + (py − gy)² of pairs (k, N, 2) × (k, M, 2)."""
    d2 = p[:, :, None, 0] - g[:, None, :, 0]
    d2 *= d2
    dy = p[:, :, None, 1] - g[:, None, :, 1]
    dy *= dy
    d2 += dy
    return d2


def nearest(p: np.ndarray, g: np.ndarray, plain: bool = False
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For pairs (k, N, 2) × (k, M, 2) of float64 polylines: each p point's nearest g point (k, N) (the first at
    the minimum, as argmin) and its squared distance (k, N), then each g point's nearest p point (k, M) and its
    squared distance (k, M); squared distances as ``squared_distances``. The C code takes 4 g points at a time
    (AVX2) where the CPU has it; ``plain`` forces its scalar loop (the same values: tests compare them)."""
    lib = _library()
    k, n, m = p.shape[0], p.shape[1], g.shape[1]
    if lib is None or k == 0 or n == 0 or m == 0:
        d2 = squared_distances(p, g)
        near_g, near_p = d2.argmin(axis=2), d2.argmin(axis=1)
        return (near_g, np.take_along_axis(d2, near_g[..., None], axis=2)[..., 0], near_p,
                np.take_along_axis(d2, near_p[:, None, :], axis=1)[:, 0])
    p, g = np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64)
    near_g, to_g = np.empty((k, n), np.int64), np.empty((k, n))
    near_p, to_p = np.empty((k, m), np.int64), np.empty((k, m))
    kernel = lib.nearest_points_plain if plain else lib.nearest_points
    kernel(p.ctypes.data, g.ctypes.data, k, n, m, near_g.ctypes.data, to_g.ctypes.data, near_p.ctypes.data,
           to_p.ctypes.data)
    return near_g, to_g, near_p, to_p


def interpolate_at(pts: np.ndarray, axis: np.ndarray, targets: np.ndarray, idx: np.ndarray, starts: np.ndarray,
                   counts: np.ndarray) -> np.ndarray:
    """``genad_data.polylines.interpolate_at``: (L, n, 2) points at arc lengths ``targets`` (L, n) of L polylines
    stored one after another in ``pts`` (P, 2) with cumulative arc lengths ``axis`` (P,), each starting at
    ``starts`` with ``counts`` vertices; ``idx`` (L, n): the vertex at or before each target."""
    lib = _library()
    lines, n = targets.shape
    if lib is None or lines == 0 or n == 0:
        return _interpolate_at_numpy(pts, axis, targets, idx, starts, counts)
    pts, axis, targets = (np.ascontiguousarray(a, dtype=np.float64) for a in (pts, axis, targets))
    idx, starts, counts = (np.ascontiguousarray(a, dtype=np.int64) for a in (idx, starts, counts))
    out = np.empty((lines, n, 2))
    lib.interpolate_at(pts.ctypes.data, axis.ctypes.data, targets.ctypes.data, idx.ctypes.data, starts.ctypes.data,
                       counts.ctypes.data, lines, n, out.ctypes.data)
    return out
