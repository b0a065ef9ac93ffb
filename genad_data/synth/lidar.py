"""LIDAR_TOP simulation: ray casting a 32-beam spinning lidar against the ground plane and box solids.

Frames: rays are cast in the ``lidar`` frame (x right, y forward, z up; metres) given ``lidar2global``
(4x4, lidar → global). The ground is the global plane z = 0. Points come back in the lidar frame as
nuScenes ``.pcd.bin`` rows [x, y, z, intensity, ring] (float32); ring = beam index, 0 = lowest beam.
"""
from __future__ import annotations

from genad_data.atomic_io import write_bytes
from genad_data.frames import wrap_angle

from functools import lru_cache
from typing import Sequence

import numpy as np

from genad_data.boxes import box_corners_batch
from genad_data.synth.solids import Solid

#: HDL-32E-like beam elevations (degrees), lowest first.
HDL32_ELEVATIONS_DEG = np.linspace(-30.67, 10.67, 32)
GROUND_INTENSITY = 12.0
_FACE_INSET_M = 1e-3
RANGE_NOISE_M = 0.01
INTENSITY_NOISE = 3.0
_MIN_RANGE_M = 0.5


@lru_cache(maxsize=8)
def beam_elevations_rad(beams: int) -> np.ndarray:
    """Beam elevations (rad, ascending): the HDL-32E span resampled to ``beams`` beams."""
    return np.radians(np.linspace(HDL32_ELEVATIONS_DEG[0], HDL32_ELEVATIONS_DEG[-1], beams))


def azimuths_rad(azimuth_steps: int) -> np.ndarray:
    """Ray azimuths (rad) in the lidar frame, CCW from lidar +x: −π + k·2π/steps."""
    return -np.pi + np.arange(azimuth_steps) * (2.0 * np.pi / azimuth_steps)


@lru_cache(maxsize=8)
def ray_directions(beams: int, azimuth_steps: int) -> np.ndarray:
    """Unit ray directions (beams·steps, 3) in the lidar frame; ray index = beam · steps + azimuth index."""
    el = beam_elevations_rad(beams)[:, None]
    az = azimuths_rad(azimuth_steps)[None, :]
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.broadcast_to(np.sin(el), (beams, azimuth_steps))], -1)
    d = d.reshape(-1, 3)
    d.setflags(write=False)
    return d


def _stack_parts(solids: Sequence[Solid], origin: np.ndarray, max_range_m: float):
    """Parts of the solids whose enclosing box may lie within ``max_range_m`` (horizontally) of ``origin``."""
    keep = [s for s in solids
            if np.hypot(*(s.box_center[:2] - origin[:2])) - 0.5 * np.hypot(*s.box_size_wlh[:2]) <= max_range_m]
    if not keep:
        return None
    centers = np.concatenate([s.centers for s in keep])
    sizes = np.concatenate([s.sizes_wlh for s in keep])
    yaws = np.concatenate([s.yaws for s in keep])
    intensity = np.concatenate([s.intensities for s in keep])
    inst = np.concatenate([np.full(s.num_parts, s.instance_id, dtype=np.int64) for s in keep])
    return centers, sizes, yaws, intensity, inst


def _ray_windows(corners_l: np.ndarray, centers_l: np.ndarray, elevations: np.ndarray, steps: int):
    """Per part, the (first azimuth index, azimuth count, first beam, beam count) that may hit it."""
    delta = 2.0 * np.pi / steps
    rho_c = np.hypot(centers_l[:, 0], centers_l[:, 1])
    rho_corners = np.hypot(corners_l[..., 0], corners_l[..., 1])
    r_h = np.max(np.hypot(corners_l[..., 0] - centers_l[:, None, 0], corners_l[..., 1] - centers_l[:, None, 1]), axis=1)
    phi_c = np.arctan2(centers_l[:, 1], centers_l[:, 0])
    rel = wrap_angle(np.arctan2(corners_l[..., 1], corners_l[..., 0]) - phi_c[:, None])
    lo, hi = phi_c + rel.min(axis=1), phi_c + rel.max(axis=1)
    a0 = np.floor((lo + np.pi) / delta).astype(np.int64) - 1
    n_az = np.floor((hi + np.pi) / delta).astype(np.int64) + 2 - a0
    inside = rho_c <= r_h * 1.01 + 0.05
    a0[inside], n_az[inside] = 0, steps
    n_az = np.minimum(n_az, steps)
    a0 %= steps
    rho_min = np.maximum(np.minimum(rho_c - r_h, rho_corners.min(axis=1)), 0.05)
    rho_max = rho_corners.max(axis=1)
    zmin, zmax = corners_l[..., 2].min(axis=1), corners_l[..., 2].max(axis=1)
    el_max = np.arctan2(zmax, np.where(zmax > 0, rho_min, rho_max))
    el_min = np.arctan2(zmin, np.where(zmin < 0, rho_min, rho_max))
    margin = 1e-3
    b0 = np.searchsorted(elevations, el_min - margin)
    b1 = np.searchsorted(elevations, el_max + margin, side="right")
    b0[inside], b1[inside] = 0, len(elevations)
    return a0, n_az, b0, np.maximum(b1 - b0, 0)


def _pairs(a0, n_az, b0, n_b, steps: int):
    """Flattened (part index, ray index) candidate pairs from per-part ray windows."""
    counts = n_az * n_b
    total = int(counts.sum())
    part = np.repeat(np.arange(len(counts)), counts)
    offsets = np.cumsum(counts) - counts
    k = np.arange(total) - offsets[part]
    nb = n_b[part]
    az = (a0[part] + k // nb) % steps
    beam = b0[part] + k % nb
    return part, beam * steps + az


def _slab(origin_local: np.ndarray, dir_local: np.ndarray, half: np.ndarray):
    """Slab intersection of rays (M, 3) with centred boxes of half extents (M, 3): (t_near, t_far, hit)."""
    d = np.where(np.abs(dir_local) < 1e-12, 1e-12, dir_local)
    inv = 1.0 / d
    t1 = (-half - origin_local) * inv
    t2 = (half - origin_local) * inv
    t_near = np.minimum(t1, t2).max(axis=1)
    t_far = np.maximum(t1, t2).min(axis=1)
    return t_near, t_far, (t_near <= t_far) & (t_near > _MIN_RANGE_M)


def cast_lidar(lidar2global: np.ndarray, solids: Sequence[Solid], rng: np.random.Generator, beams: int = 32,
               azimuth_steps: int = 1084, max_range_m: float = 70.0) -> tuple[np.ndarray, np.ndarray]:
    """Cast one lidar sweep. Returns (points (N, 5) float32 in the lidar frame [x, y, z, intensity, ring],
    hit_instance (N,) int64: the ``instance_id`` of the solid hit, −1 for the ground and buildings).

    Rays without a hit within ``max_range_m`` give no point. Range noise σ = 1 cm (kept inside the part hit).
    """
    l2g = np.asarray(lidar2global, dtype=np.float64)
    rot, origin = l2g[:3, :3], l2g[:3, 3]
    dirs = ray_directions(beams, azimuth_steps)
    n_rays = len(dirs)
    best_t = np.full(n_rays, np.inf)
    best_far = np.full(n_rays, np.inf)
    best_inst = np.full(n_rays, -1, dtype=np.int64)
    best_int = np.full(n_rays, GROUND_INTENSITY)

    # ground plane z_global = 0: z(t) = origin_z + t · (up_in_lidar · d)
    vertical = dirs @ rot[2]
    with np.errstate(divide="ignore"):
        t_ground = np.where(vertical < -1e-9, -origin[2] / vertical, np.inf)
    best_t[:] = t_ground

    stacked = _stack_parts(solids, origin, max_range_m)
    if stacked is not None:
        centers, sizes, yaws, intensity, inst = stacked
        corners_l = (box_corners_batch(centers, sizes, yaws) - origin) @ rot       # (P, 8, 3) lidar frame
        centers_l = (centers - origin) @ rot
        c, s = np.cos(yaws), np.sin(yaws)
        rz = np.zeros((len(yaws), 3, 3))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
        part2lidar = np.einsum("ji,pjk->pik", rot, rz)                              # Rᵀ · Rz(yaw)
        origin_local = -np.einsum("pji,pj->pi", part2lidar, centers_l)              # sensor in part frame
        half = sizes[:, [1, 0, 2]] / 2.0
        part, ray = _pairs(*_ray_windows(corners_l, centers_l, beam_elevations_rad(beams), azimuth_steps), azimuth_steps)
        if len(part):
            dir_local = np.einsum("mji,mj->mi", part2lidar[part], dirs[ray])
            t_near, t_far, hit = _slab(origin_local[part], dir_local, half[part])
            hit &= t_near <= max_range_m
            part, ray, t_near, t_far = part[hit], ray[hit], t_near[hit], t_far[hit]
            np.minimum.at(best_t, ray, t_near)
            win = t_near == best_t[ray]
            best_inst[ray[win]] = inst[part[win]]
            best_far[ray[win]] = t_far[win]
            best_int[ray[win]] = intensity[part[win]]

    valid = np.flatnonzero(best_t <= max_range_m)
    t = best_t[valid]
    noisy = np.clip(t + rng.normal(0.0, RANGE_NOISE_M, len(t)), max(_MIN_RANGE_M, 0.0), None)
    is_solid = np.isfinite(best_far[valid])
    # Keep a solid's points strictly inside the part they hit (1 mm from its faces, also after float32
    # rounding), so that they count as inside the annotation box for any points-in-box test.
    far = best_far[valid]
    inset = np.minimum(_FACE_INSET_M, (far - t) / 2.0)
    t = np.where(is_solid, np.clip(noisy, t + inset, np.where(is_solid, far - inset, np.inf)), noisy)
    xyz = dirs[valid] * t[:, None]
    inten = np.clip(np.round(best_int[valid] + rng.normal(0.0, INTENSITY_NOISE, len(t))), 0, 255)
    ring = valid // azimuth_steps
    points = np.column_stack([xyz, inten, ring]).astype(np.float32)
    return points, best_inst[valid]


def points_in_box(points_xyz: np.ndarray, center, size_wlh, yaw_or_rotation, tolerance_m: float = 0.0) -> np.ndarray:
    """Mask (N,) of the points (N, 3) inside a box: geometric ``center`` (3,), size (w, l, h), and either a yaw
    (rad, about +z) or a (3, 3) box → frame rotation, all in the points' frame; faces grown by ``tolerance_m``."""
    rot = np.asarray(yaw_or_rotation, dtype=np.float64)
    if rot.ndim == 0:
        c, s = np.cos(rot), np.sin(rot)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    local = (np.asarray(points_xyz, dtype=np.float64)[:, :3] - np.asarray(center, dtype=np.float64)) @ rot
    w, l, h = np.asarray(size_wlh, dtype=np.float64)
    half = np.array([l, w, h]) / 2.0 + tolerance_m
    return np.all(np.abs(local) <= half, axis=1)


def write_pcd_bin(path, points: np.ndarray) -> None:
    """Write points as nuScenes ``.pcd.bin`` (float32 × 5 per point), atomically."""
    write_bytes(path, np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 5)).tobytes())
