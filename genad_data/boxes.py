"""Oriented 3D boxes in the nuScenes convention.

Size order is **(w, l, h)** as in ``sample_annotation.size`` / devkit ``Box.wlh``: the length ``l`` lies
along the box's heading (local x) axis, the width ``w`` along local y, the height ``h`` along z.
``yaw_rad`` rotates the box about +z (CCW) in whatever frame ``center`` is given (global, ego, lidar).
Corner order matches the devkit's ``Box.corners`` (which returns them as columns, (3, 8)); here they are
rows, (8, 3): the first four corners face forward (+x), the last four backward; within each group the
order is (+y,+z), (−y,+z), (−y,−z), (+y,−z).
"""
from __future__ import annotations

import numpy as np

#: Unit-box corner signs (8, 3) along (x=length, y=width, z=height), in the devkit's order.
CORNER_SIGNS = np.array([
    [1, 1, 1], [1, -1, 1], [1, -1, -1], [1, 1, -1],
    [-1, 1, 1], [-1, -1, 1], [-1, -1, -1], [-1, 1, -1],
], dtype=np.float64)


def box_corners(center, size_wlh, yaw_rad: float) -> np.ndarray:
    """The 8 corners (8, 3) of a box with geometric centre ``center`` (3,), size (w, l, h) and yaw (rad)."""
    return box_corners_batch(np.asarray(center, dtype=np.float64)[None],
                             np.asarray(size_wlh, dtype=np.float64)[None],
                             np.asarray([yaw_rad], dtype=np.float64))[0]


def box_corners_batch(centers: np.ndarray, sizes_wlh: np.ndarray, yaws_rad: np.ndarray) -> np.ndarray:
    """Vectorised :func:`box_corners`: centres (N, 3), sizes (N, 3) as (w, l, h), yaws (N,) → (N, 8, 3)."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    sizes = np.asarray(sizes_wlh, dtype=np.float64).reshape(-1, 3)
    yaws = np.asarray(yaws_rad, dtype=np.float64).reshape(-1)
    half_lwh = sizes[:, [1, 0, 2]] / 2.0                      # local x, y, z half extents
    local = CORNER_SIGNS[None] * half_lwh[:, None, :]          # (N, 8, 3)
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    out = np.empty_like(local)
    out[..., 0] = c * local[..., 0] - s * local[..., 1]
    out[..., 1] = s * local[..., 0] + c * local[..., 1]
    out[..., 2] = local[..., 2]
    return out + centers[:, None, :]
