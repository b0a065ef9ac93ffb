"""Agents and buildings as sets of shaded oriented boxes ("parts"), for the lidar and the cameras.

All geometry is in the ``global`` frame (metres, radians). Part sizes are **(w, l, h)** like nuScenes
annotation sizes (l along the part's heading axis, w across, h up; see ``genad_data.boxes``). Every
part of an agent lies inside the agent's annotation box and shares its yaw, so any lidar point that hits
an agent lies inside its box. Colours are RGB uint8 per part; ``intensities`` are lidar return
intensities (0–255) per part.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely

from genad_data.classes import CATEGORIES

BUILDING_INSTANCE_ID = -1

# A part spec in box-local fractions: (x0, x1, y0, y1, z0, z1) with x along length, y along width,
# z along height, each in [-0.5, 0.5]; plus a colour role and a lidar intensity.
_Spec = tuple[tuple[float, float, float, float, float, float], str, float]


@dataclass(frozen=True, eq=False)
class Solid:
    """A convex-part solid. ``centers`` (P, 3) global part centres, ``sizes_wlh`` (P, 3), ``yaws`` (P,),
    ``colors_rgb`` (P, 3) uint8, ``intensities`` (P,); ``instance_id`` ≥ 0 for agents, −1 for buildings.
    ``box_center`` / ``box_size_wlh`` / ``box_yaw`` are the enclosing (annotation) box."""

    category: str
    instance_id: int
    centers: np.ndarray
    sizes_wlh: np.ndarray
    yaws: np.ndarray
    colors_rgb: np.ndarray
    intensities: np.ndarray
    box_center: np.ndarray
    box_size_wlh: np.ndarray
    box_yaw: float

    @property
    def num_parts(self) -> int:
        return len(self.centers)


# ---------------------------------------------------------------------------------------------- colours

_CAR_COLORS = np.array([
    (235, 235, 235), (20, 20, 22), (170, 172, 175), (95, 98, 102), (150, 20, 25), (30, 60, 140),
    (20, 30, 70), (40, 80, 50), (200, 185, 150), (120, 30, 35), (230, 230, 225), (60, 60, 65),
], dtype=np.float64)

_BASE_COLORS: dict[str, tuple[int, int, int]] = {
    "glass": (40, 50, 60), "dark": (35, 35, 38), "tyre": (25, 25, 25), "skin": (200, 160, 130),
    "hair": (50, 35, 25), "white": (235, 235, 235), "red": (200, 30, 30), "orange": (240, 110, 20),
    "yellow": (235, 185, 20), "hivis": (240, 200, 30), "police": (25, 35, 80), "silver": (175, 178, 182),
    "brown": (120, 80, 45), "debris": (110, 95, 75), "blue": (40, 70, 160),
}


def _jitter(rng: np.random.Generator, rgb, amount: float = 12.0) -> np.ndarray:
    return np.clip(np.asarray(rgb, dtype=np.float64) + rng.uniform(-amount, amount, 3), 0, 255)


@lru_cache(maxsize=4096)
def _palette_of(category: str, color_seed: int) -> dict[str, np.ndarray]:
    """The palette of an instance (cached: an agent keeps its colours from keyframe to keyframe; read-only)."""
    return _palette(category, np.random.default_rng(color_seed))


def _palette(category: str, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Colour roles → RGB for one instance: category base colours plus a small per-instance variation."""
    pal = {k: _jitter(rng, v, 6.0) for k, v in _BASE_COLORS.items()}
    if category in ("vehicle.car", "vehicle.truck", "vehicle.trailer", "vehicle.bus.rigid", "vehicle.bus.bendy"):
        pal["body"] = _jitter(rng, _CAR_COLORS[rng.integers(len(_CAR_COLORS))])
    elif category == "vehicle.emergency.ambulance":
        pal["body"] = _jitter(rng, (240, 240, 235), 5)
    elif category == "vehicle.emergency.police":
        pal["body"] = _jitter(rng, (230, 230, 230) if rng.random() < 0.5 else (25, 30, 60), 5)
    elif category == "vehicle.construction":
        pal["body"] = _jitter(rng, (235, 175, 20), 10)
    elif category in ("vehicle.motorcycle", "vehicle.bicycle"):
        pal["body"] = _jitter(rng, _CAR_COLORS[rng.integers(len(_CAR_COLORS))], 20)
    elif category == "animal":
        pal["body"] = _jitter(rng, (120, 85, 50), 30)
    elif category == "movable_object.pushable_pullable":
        pal["body"] = _jitter(rng, [(40, 110, 50), (60, 60, 65), (30, 60, 140)][rng.integers(3)], 10)
    else:
        pal["body"] = _jitter(rng, (120, 120, 120), 20)
    pal["cargo"] = _jitter(rng, [(225, 225, 220), (180, 180, 185), (60, 90, 150)][rng.integers(3)], 8)
    pal["shirt"] = _jitter(rng, (rng.uniform(30, 220), rng.uniform(30, 200), rng.uniform(30, 200)), 0)
    pal["trousers"] = _jitter(rng, [(30, 35, 60), (40, 40, 40), (110, 100, 80)][rng.integers(3)], 10)
    pal["window"] = pal["body"] * 0.35 + np.array(_BASE_COLORS["glass"]) * 0.65
    return pal


# ------------------------------------------------------------------------------------------------ shapes

def _pedestrian(torso_role: str = "shirt") -> list[_Spec]:
    return [((-0.3, 0.3, -0.35, 0.35, -0.5, -0.05), "trousers", 25.0),
            ((-0.4, 0.4, -0.5, 0.5, -0.05, 0.32), torso_role, 30.0),
            ((-0.2, 0.2, -0.2, 0.2, 0.32, 0.5), "skin", 20.0)]


def _cycle(with_rider: bool) -> list[_Spec]:
    if not with_rider:
        return [((-0.5, 0.5, -0.12, 0.12, -0.5, 0.2), "body", 45.0),
                ((0.25, 0.4, -0.5, 0.5, 0.2, 0.5), "dark", 40.0)]
    return [((-0.5, 0.5, -0.12, 0.12, -0.5, -0.15), "body", 45.0),
            ((0.25, 0.4, -0.5, 0.5, -0.15, 0.05), "dark", 40.0),
            ((-0.3, 0.1, -0.35, 0.35, -0.15, 0.33), "shirt", 30.0),
            ((-0.2, 0.0, -0.15, 0.15, 0.33, 0.5), "skin", 20.0)]


def _barrier(length_axis_is_x: bool) -> list[_Spec]:
    specs = []
    for i in range(4):
        a0, a1 = -0.5 + i * 0.25, -0.25 + i * 0.25
        bounds = (a0, a1, -0.5, 0.5, -0.5, 0.5) if length_axis_is_x else (-0.5, 0.5, a0, a1, -0.5, 0.5)
        specs.append((bounds, "white" if i % 2 == 0 else "red", 120.0))
    return specs


_SHAPES: dict[str, list[_Spec]] = {
    "vehicle.car": [((-0.5, 0.5, -0.5, 0.5, -0.5, 0.05), "body", 45.0),
                    ((-0.32, 0.2, -0.44, 0.44, 0.05, 0.5), "window", 12.0)],
    "vehicle.emergency.police": [((-0.5, 0.5, -0.5, 0.5, -0.5, 0.0), "body", 45.0),
                                 ((-0.32, 0.2, -0.44, 0.44, 0.0, 0.38), "window", 12.0),
                                 ((-0.12, 0.02, -0.3, 0.3, 0.38, 0.5), "blue", 90.0)],
    "vehicle.emergency.ambulance": [((-0.5, 0.5, -0.5, 0.5, -0.5, -0.1), "body", 45.0),
                                    ((-0.5, 0.5, -0.5, 0.5, -0.1, 0.05), "red", 60.0),
                                    ((-0.5, 0.3, -0.5, 0.5, 0.05, 0.5), "body", 45.0),
                                    ((0.3, 0.45, -0.45, 0.45, 0.05, 0.35), "glass", 12.0)],
    "vehicle.truck": [((0.25, 0.5, -0.5, 0.5, -0.5, 0.25), "body", 45.0),
                      ((-0.5, 0.2, -0.5, 0.5, -0.35, 0.5), "cargo", 50.0),
                      ((-0.5, 0.25, -0.35, 0.35, -0.5, -0.35), "dark", 30.0)],
    "vehicle.bus.rigid": [((-0.5, 0.5, -0.5, 0.5, -0.5, 0.1), "body", 50.0),
                          ((-0.5, 0.5, -0.49, 0.49, 0.1, 0.4), "window", 12.0),
                          ((-0.5, 0.5, -0.5, 0.5, 0.4, 0.5), "body", 50.0)],
    "vehicle.trailer": [((-0.5, 0.5, -0.5, 0.5, -0.25, 0.5), "cargo", 50.0),
                        ((-0.5, 0.5, -0.35, 0.35, -0.5, -0.25), "dark", 30.0)],
    "vehicle.construction": [((-0.5, 0.15, -0.5, 0.5, -0.5, 0.0), "body", 55.0),
                             ((-0.4, -0.05, -0.45, 0.45, 0.0, 0.5), "window", 15.0),
                             ((0.15, 0.5, -0.12, 0.12, -0.2, 0.3), "body", 55.0)],
    "human.pedestrian.adult": _pedestrian(),
    "human.pedestrian.child": _pedestrian(),
    "human.pedestrian.police_officer": _pedestrian("police"),
    "human.pedestrian.construction_worker": _pedestrian("hivis"),
    "human.pedestrian.wheelchair": [((-0.5, 0.5, -0.5, 0.5, -0.5, -0.05), "dark", 35.0),
                                    ((-0.3, 0.2, -0.35, 0.35, -0.05, 0.3), "shirt", 30.0),
                                    ((-0.15, 0.1, -0.15, 0.15, 0.3, 0.5), "skin", 20.0)],
    "human.pedestrian.stroller": [((-0.5, 0.5, -0.45, 0.45, -0.5, 0.0), "dark", 35.0),
                                  ((-0.5, 0.2, -0.5, 0.5, 0.0, 0.5), "cargo", 30.0)],
    "human.pedestrian.personal_mobility": [((-0.5, 0.5, -0.3, 0.3, -0.5, -0.38), "dark", 40.0),
                                           ((-0.2, 0.2, -0.35, 0.35, -0.38, 0.0), "trousers", 25.0),
                                           ((-0.25, 0.25, -0.5, 0.5, 0.0, 0.33), "shirt", 30.0),
                                           ((-0.12, 0.12, -0.2, 0.2, 0.33, 0.5), "skin", 20.0)],
    "animal": [((-0.4, 0.3, -0.35, 0.35, -0.5, -0.1), "body", 20.0),
               ((-0.4, 0.3, -0.5, 0.5, -0.1, 0.3), "body", 20.0),
               ((0.3, 0.5, -0.3, 0.3, 0.0, 0.5), "body", 20.0)],
    "movable_object.trafficcone": [((-0.5, 0.5, -0.5, 0.5, -0.5, -0.4), "dark", 60.0),
                                   ((-0.35, 0.35, -0.35, 0.35, -0.4, 0.05), "orange", 180.0),
                                   ((-0.2, 0.2, -0.2, 0.2, 0.05, 0.5), "orange", 180.0)],
    "movable_object.pushable_pullable": [((-0.45, 0.45, -0.45, 0.45, -0.5, 0.35), "body", 35.0),
                                         ((-0.5, 0.5, -0.5, 0.5, 0.35, 0.5), "body", 35.0)],
    "movable_object.debris": [((-0.5, 0.5, -0.5, 0.5, -0.5, 0.5), "debris", 15.0)],
    "static_object.bicycle_rack": [((-0.5, -0.4, -0.5, 0.5, -0.5, 0.3), "silver", 70.0),
                                   ((0.4, 0.5, -0.5, 0.5, -0.5, 0.3), "silver", 70.0),
                                   ((-0.5, 0.5, -0.5, 0.5, 0.3, 0.5), "silver", 70.0)],
}
_SHAPES["vehicle.bus.bendy"] = _SHAPES["vehicle.bus.rigid"]


def part_specs(category: str, size_wlh_m, with_rider: bool = True) -> list[_Spec]:
    """The part layout of a category, in box-local fractions (see ``_Spec``)."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown nuScenes category {category!r}")
    if category in ("vehicle.motorcycle", "vehicle.bicycle"):
        return _cycle(with_rider)
    if category == "movable_object.barrier":
        return _barrier(length_axis_is_x=size_wlh_m[1] >= size_wlh_m[0])
    return _SHAPES[category]


def solid_for(category: str, center_m, size_wlh_m, yaw_rad: float, color_seed: int, instance_id: int,
              with_rider: bool = True) -> Solid:
    """The solid of an annotated agent: global geometric box centre (3,), size (w, l, h) m, yaw (rad).

    Shape depends on the nuScenes ``category``, colour on the category plus a per-instance variation
    drawn from ``color_seed``; ``with_rider`` adds a rider to bicycles and motorcycles.
    """
    center = np.asarray(center_m, dtype=np.float64)
    w, l, h = (float(v) for v in size_wlh_m)
    pal = _palette_of(category, int(color_seed))
    specs = part_specs(category, (w, l, h), with_rider)
    bounds = np.array([s[0] for s in specs])                       # (P, 6)
    local_center = np.stack([(bounds[:, 0] + bounds[:, 1]) / 2 * l, (bounds[:, 2] + bounds[:, 3]) / 2 * w,
                             (bounds[:, 4] + bounds[:, 5]) / 2 * h], axis=1)
    sizes = np.stack([(bounds[:, 3] - bounds[:, 2]) * w, (bounds[:, 1] - bounds[:, 0]) * l,
                      (bounds[:, 5] - bounds[:, 4]) * h], axis=1)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centers = local_center @ rot.T + center
    colors = np.array([pal[s[1]] for s in specs]).round().astype(np.uint8)
    return Solid(category, int(instance_id), centers, sizes, np.full(len(specs), float(yaw_rad)), colors,
                 np.array([s[2] for s in specs], dtype=np.float64), center, np.array([w, l, h]), float(yaw_rad))


_BUILDING_COLORS = np.array([(175, 170, 165), (200, 190, 170), (150, 150, 155), (185, 160, 135),
                             (210, 205, 195), (130, 125, 120)], dtype=np.float64)


def building_solid(footprint: shapely.Polygon, height_m: float, color_seed: int) -> Solid:
    """A building as one box: the footprint's minimum rotated rectangle extruded from z = 0 to ``height_m``."""
    rect = np.asarray(footprint.minimum_rotated_rectangle.exterior.coords)[:4]
    edge_a, edge_b = rect[1] - rect[0], rect[2] - rect[1]
    length, width = np.linalg.norm(edge_a), np.linalg.norm(edge_b)
    yaw = float(np.arctan2(edge_a[1], edge_a[0]))
    center = np.array([*rect.mean(axis=0), height_m / 2.0])
    rng = np.random.default_rng(color_seed)
    color = _jitter(rng, _BUILDING_COLORS[rng.integers(len(_BUILDING_COLORS))], 8).round().astype(np.uint8)
    size = np.array([width, length, height_m])
    return Solid("building", BUILDING_INSTANCE_ID, center[None], size[None], np.array([yaw]), color[None],
                 np.array([30.0]), center, size, yaw)


def building_solids(buildings, near_xy=None, radius_m: float = np.inf) -> list[Solid]:
    """Solids of ``town.buildings`` (sequence of ``Building``), optionally only those within ``radius_m`` of ``near_xy``."""
    out = []
    for i, b in enumerate(buildings):
        if near_xy is not None and b.footprint.distance(shapely.Point(near_xy)) > radius_m:
            continue
        out.append(building_solid(b.footprint, b.height_m, color_seed=i))
    return out
