"""Map AP's compiled kernels (genad_eval/map_kernels.c) give numpy's values bit for bit: nearest points (ties
included) and the interpolation of resampling (zero-length segments, one-vertex polylines, targets at the ends)."""
from __future__ import annotations

import numpy as np
import pytest

from genad_data.polylines import interpolate_at, resample_polylines
from genad_eval import map_ap, map_kernels

pytestmark = pytest.mark.skipif(map_kernels._library() is None, reason="no C compiler: the numpy code is used")


def _exact(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b) and \
        np.array_equal(np.signbit(a), np.signbit(b))


@pytest.mark.parametrize("plain", [False, True])
@pytest.mark.parametrize("k,n,m", [(40, 100, 100), (3, 20, 7), (1, 1, 1), (5, 2, 100), (0, 10, 10), (6, 9, 4),
                                   (4, 100, 99), (4, 5, 3), (2, 3, 13)])
def test_nearest_points_are_those_of_the_squared_distances(k, n, m, plain):
    """Both C routes (AVX2, 4 g points at a time, where the CPU has it; the scalar loop), m a multiple of 4 or
    not (the vector loop's tail), ties inside a vector lane and across lanes."""
    rng = np.random.default_rng(k * 1000 + n + m)
    p, g = np.round(rng.normal(0, 5, (k, n, 2)), 1), np.round(rng.normal(0, 5, (k, m, 2)), 1)  # many ties
    if k and n > 2 and m > 3:
        p[0, 2], g[0, 3] = p[0, 0], g[0, 1]
    if k and m > 8:
        g[-1, 8], g[-1, 5], g[-1, m - 1] = g[-1, 4], g[-1, 2], g[-1, 1]   # the same lane, other lanes, the tail
    d2 = map_kernels.squared_distances(p, g)
    expected = (d2.argmin(axis=2), d2.min(axis=2), d2.argmin(axis=1), d2.min(axis=1))
    for got, want in zip(map_kernels.nearest(p, g, plain=plain), expected):
        assert _exact(got, want)


def test_interpolation_is_genad_datas():
    rng = np.random.default_rng(3)
    lines = []
    for i in range(300):
        pts = np.cumsum(rng.normal(0, 3, (int(rng.integers(1, 30)), 2)), axis=0)
        if i % 7 == 0 and len(pts) > 2:
            pts[1] = pts[0]                                # a zero-length segment
        if i % 11 == 0:
            pts[:] = pts[0]                                # all points equal
        lines.append(pts)
    counts = np.array([len(x) for x in lines])
    pts = np.concatenate(lines)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    axis = np.concatenate([np.cumsum(np.abs(rng.normal(0, 1, c))) for c in counts])
    targets = axis[starts][:, None] + rng.uniform(-1, 40, (len(lines), 20))
    targets[:, 0], targets[:, -1] = axis[starts], axis[starts + counts - 1]
    idx = np.clip(np.searchsorted(axis, targets, side="right") - 1 + rng.integers(-2, 3, targets.shape), 0,
                  len(pts) - 1)
    assert _exact(map_kernels.interpolate_at(pts, axis, targets, idx, starts, counts),
                  interpolate_at(pts, axis, targets, idx, starts, counts))


def test_resampled_groups_are_still_resample_polylines():
    rng = np.random.default_rng(8)
    groups = [[np.cumsum(rng.normal(0, 2, (int(rng.integers(2, 15)), 2)), axis=0) for _ in range(int(rng.integers(1, 9)))]
              for _ in range(40)]
    got = map_ap.resample_groups(groups, 100)
    assert _exact(got, np.concatenate([resample_polylines(g, 100) for g in groups]))
