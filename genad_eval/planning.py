"""Planning metrics: L2 and collision rate of the planned ego path, in every published convention.

Written from the specification in ``../shared/reference/metrics.md`` (beside the repository) (§0–§2, §6, §7); no upstream code.

Time base: 6 future steps at t = 0.5 … 3.0 s; the horizon T ∈ {1, 2, 3} s ends at step 2T (0-based index 2T − 1).
Per horizon every protocol reports

* ``l2_at_Ts`` — L2 error at step 2T; ``l2_upto_Ts`` — mean L2 over steps 1..2T;
* ``collision_at_Ts`` — (masked) collision indicator at step 2T; ``collision_upto_Ts`` — mean of the per-step
  indicators over steps 1..2T; ``collision_any_Ts`` — collided at any step up to 2T;
* with ``settings.boundary``: ``boundary_at_Ts``, ``boundary_upto_Ts``, ``boundary_any_Ts`` (ego footprint
  intersecting a GT road-boundary polyline, same conventions);

each averaged over the scored samples, ``*_avg`` = arithmetic mean of the 1/2/3 s values, ``samples`` = the
number of samples scored. Rates are fractions in [0, 1].

Geometry
--------
Everything is evaluated in the predictions' frame (``"lidar"``: the LiDAR origin's path in the LIDAR_TOP
frame, as VAD/GenAD/UniAD plan; ``"ego"``: the ego (rear-axle) origin's path in the ego frame). The ego box
is placed physically the same way in both: its centre ``box_offset_m`` (0.5 m) ahead of the *LiDAR* origin
along the box heading, i.e. 0.5 m + the LiDAR's x offset (``lidar2ego[0, 3]``, ≈ 0.986 m) ahead of the ego
origin. The BEV grid (``grid_half_m``, ``grid_res_m``) is centred on the evaluation frame's origin.

Each grid rasteriser works in its *native* axes, a 90°-rotation of the evaluation frame: ``vad`` and
``uniad`` use (right, forward) — the LiDAR frame's (x, y) —, ``bevplanner`` uses (forward, left) — the ego
frame's (x, y). Cells along a native axis are indexed ``i = floor((p + half) / res)`` (``N = 2·half/res``).

* **Ego footprint** (§2.1): the integer cells whose centres lie inside the unrotated box placed at the origin
  (32 = 8 × 4 cells for VAD in the LiDAR frame; 738 = 41 × 18 at 0.1 m for BEV-Planner in the ego frame).
  Per step they are rotated by the box heading about the reference point (grid units), translated by
  ``point / res`` and truncated (``astype(int32)``); ``clamp_to_grid`` clips out-of-grid cells onto the
  border (VAD/UniAD, quirk Q4), otherwise they are dropped. ``raster='exact'`` uses the box polygon.
* **Box heading** (Q2): ``fixed`` — the current heading at every step (VAD/UniAD/ST-P3); ``displacement``
  (BEV-Planner) — atan2 of the step's displacement (step 1 from the current position), reset to 0 where the
  displacement is below ``heading_min_step_m`` (1 m); ``path_yaw`` (strict) — for the prediction the
  direction of the chord p[k+1] − p[k−1] (p[−1] = current position; the last step uses p[5] − p[4]), the
  previous heading kept where that chord is shorter than ``heading_min_step_m``; for the GT the future ego yaw.
* **Obstacles** (§2.2): ``vad_current_propagated`` — boxes annotated *now* (≥ ``min_points`` LiDAR points,
  centre strictly inside the LiDAR-frame window ``agent_window_lidar`` = x ∈ (−15, 15), y ∈ (−30, 30), the
  window applied to centres transformed into the LiDAR frame whatever the evaluation frame), moved along their
  own future poses (``box_future_poses``), present while their future mask is 1 (prefix-contiguous);
  ``future_annotations`` — the boxes annotated at each future keyframe (``SampleGT.future_boxes``). Both keep
  only ``obstacle_categories`` (nuScenes category names).
* **Rasterisation** (``raster``), obstacle corners → pixel vertices → ``cv2.fillPoly`` (edges included):
  ``vad`` — image (col, row) = (round((x − bx + res/2)/res), round((−y − bx + res/2)/res)) in native (x, y),
  i.e. ``round((x + 50)/0.5)``, ``round((−y + 50)/0.5)``; ``uniad`` — (round((x + 50)/0.5), round((y + 50)/0.5));
  ``bevplanner`` — (int((x − bx)/0.1), int((y − bx)/0.1)) (truncation) on a 1000 × 1000 grid; ``exact`` —
  no grid: polygon intersection of the true footprint with the true boxes (nothing clamped, obstacles at any
  distance). ``bx = −half + res/2`` is the first cell centre.
* **Road boundary** (BEV-Planner "plus", strict): the GT map polylines of class boundary (``map_class == 2``),
  resampled to ``boundary_resample_pts`` points by arc length (BEV-Planner: 20; strict: the raw polylines),
  vertices clipped to the grid and drawn as 1-pixel ``cv2.line``s (grid rasters) or intersected exactly.
* **Masks and denominators** (Q6, Q7): with ``mask_gt_collisions`` the prediction's indicator is forced to 0
  at steps where the GT path's footprint already hits (the step stays in the denominator). ``valid_samples``
  ``full_future`` scores only samples with all 6 future steps (VAD/GenAD/BEV-Planner ``fut_valid_flag``);
  ``all`` scores every sample (UniAD): L2 is masked (0 at missing steps) and missing steps count as GT-collided
  (UniAD's 255-filled grid), i.e. 0, both still in the denominators.

Implementation
--------------
:func:`evaluate_planning` → metric dict; :func:`score_planning` → :class:`PlanningScores`, the per-sample,
per-step breakdown (raw and masked indicators). Pure helpers: :func:`l2_errors`, :func:`l2_at`,
:func:`l2_upto`, :func:`masked_indicators`, :func:`aggregate`, :func:`displacement_headings`,
:func:`path_yaw_headings`, :func:`ego_footprint_cells`, :func:`obstacle_raster`, :func:`boundary_raster`
(full-grid reference rasters). The evaluator never fills whole grids: candidate
(footprint, shape) pairs come from bounding boxes and a separating-axis test with a 3-cell margin, and per
sample-step only the candidate shapes are drawn (cv2) into a patch = the union of their bounding boxes clipped
to the grid, which gives the same pixels as the full grid (tested against :func:`obstacle_raster`). The
``exact`` raster uses separating axes (exact for rectangles and segments), each hit confirmed by shapely's
``intersects``. 6019 synthetic samples with 40 boxes now and per future keyframe: ≈ 5–6 s for the five
presets together on one core.

Presets and the keys their paper tables use
-------------------------------------------
* ``GENAD`` = ``VAD`` (GenAD's code keeps VAD's metric): GenAD Table 1 upper block = ``l2_at_*`` /
  ``collision_at_*`` (GenAD's ``*_stp3`` keys); its † rows = ``l2_upto_*`` / ``collision_upto_*``.
* ``VAD``: README / paper = ``l2_upto_*`` / ``collision_upto_*`` (box collision, valid samples).
* ``UNIAD``: default strategy = ``l2_at_*`` / ``collision_at_*`` over all samples; its "stp3" strategy =
  ``*_upto_*``.
* ``BEVPLANNER``: ``l2_upto_*``, ``collision_any_*``, ``boundary_any_*``.
* ``STRICT`` (ours): report ``l2_at_*``, ``collision_any_*`` and ``boundary_any_*``; every key is computed.

Choices where the specification is silent (documented here, stated in the report)
-------------------------------------------------------------------------------
* The specification does not say how the footprint's index axes relate to the raster's image axes (signs,
  transposition); the footprint and the obstacle raster are made physically consistent (the same cells are
  compared). The per-method rounding of the obstacle vertices (VAD's half-cell shift to the right and
  backwards, UniAD's to the right and forwards, BEV-Planner's truncation) is reproduced as stated, and the
  footprint's translation is truncated along the native axes (towards −right/−forward for VAD/UniAD,
  −forward/−left for BEV-Planner). Whether the upstream code mirrors one of the two against the other is
  worth a check by running it on synthetic inputs. Arithmetic is float64 (upstream: float32 trajectories).
* cv2 fill of integer vertices includes the polygon's edges (checked); the ego footprint lattice is the set of
  cell centres in the closed box.
* BEV-Planner keeps VAD's clamping of footprint cells; its raster is indexed (col, row) = (forward, left).
* With ``future_annotations`` obstacles a step whose keyframe has no annotations (``future_boxes[k] is None``)
  is invalid like a step without ego future: the sample is not ``full_future``; under ``all`` it is masked.
* ``strict`` uses the same box size and placement (4.084 m × 1.85 m, centre 0.5 m ahead of the LiDAR origin)
  and masks GT collisions; its boundary map is the shards' patch (x ∈ [−35, 36], y ∈ [−20, 20] m, ego).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Final, Sequence

import cv2
import numpy as np
import shapely

from genad_data.classes import CATEGORIES, CATEGORY_TO_DETECTION
from genad_data.frames import wrap_angle
from genad_data.polylines import resample_polylines
from genad_eval.ground_truth import SampleGT

NUM_STEPS: Final = 6
HORIZONS: Final = (1, 2, 3)

#: VAD's category-table indices of obstacles (quirk Q1): ``human`` [2..8] ∪ ``vehicle`` [14..23].
VAD_CATEGORY_INDICES: Final[tuple[int, ...]] = tuple(range(2, 9)) + tuple(range(14, 24))
#: UniAD's ``only_vehicle`` classes and BEV-Planner's obstacle classes (detection-class names).
VEHICLE_CLASSES: Final[tuple[str, ...]] = (
    "car", "truck", "construction_vehicle", "bus", "trailer", "motorcycle", "bicycle")


def vad_obstacle_categories() -> tuple[str, ...]:
    """VAD/GenAD obstacles: positions 2..8 and 14..23 of ``category.json`` that survive the 10-class name filter
    (police officer, construction worker, car, construction vehicle, trailer, barrier, traffic cone)."""
    return tuple(sorted(CATEGORIES[i] for i in VAD_CATEGORY_INDICES
                        if i < len(CATEGORIES) and CATEGORIES[i] in CATEGORY_TO_DETECTION))


def categories_of_classes(classes: Sequence[str]) -> tuple[str, ...]:
    """The nuScenes categories whose detection class is in ``classes``."""
    return tuple(sorted(c for c, d in CATEGORY_TO_DETECTION.items() if d in classes))


#: Every human.* and vehicle.* category (strict, ST-P3).
ALL_AGENT_CATEGORIES: Final[tuple[str, ...]] = tuple(
    sorted(c for c in CATEGORIES if c.startswith("human.") or c.startswith("vehicle.")))

_VALID_SAMPLES = ("full_future", "all")
_HEADINGS = ("fixed", "displacement", "path_yaw")
_OBSTACLES = ("vad_current_propagated", "future_annotations")
_RASTERS = ("vad", "uniad", "bevplanner", "exact")


@dataclass(frozen=True)
class PlanningSettings:
    """Every choice of a planning protocol (see the module docstring for the geometry)."""

    #: protocol name (informative)
    name: str = "custom"
    #: ``full_future`` — score only samples with all 6 future steps; ``all`` — every sample, masked L2,
    #: missing steps counted as GT-collided (i.e. 0) and kept in the denominators (UniAD)
    valid_samples: str = "full_future"
    #: BEV grid half-size (m) and resolution (m); the grid is centred on the evaluation frame's origin
    grid_half_m: float = 50.0
    grid_res_m: float = 0.5
    #: clip footprint cells outside the grid onto its border (VAD/UniAD) instead of dropping them
    clamp_to_grid: bool = True
    #: ego box length (along the heading), width, and its centre's offset ahead of the LiDAR origin (m)
    box_length_m: float = 4.084
    box_width_m: float = 1.85
    box_offset_m: float = 0.5
    #: ``fixed`` | ``displacement`` (BEV-Planner) | ``path_yaw`` (strict)
    box_heading: str = "fixed"
    #: below this displacement (``displacement``) / chord (``path_yaw``) length (m) the heading is undefined:
    #: reset to 0 (``displacement``) or kept from the previous step (``path_yaw``)
    heading_min_step_m: float = 1.0
    #: ``vad_current_propagated`` | ``future_annotations``
    obstacles: str = "vad_current_propagated"
    #: nuScenes category names counted as obstacles
    obstacle_categories: tuple[str, ...] = field(default_factory=vad_obstacle_categories)
    #: minimum number of points on an obstacle annotation (LiDAR, plus radar when ``points_include_radar``)
    min_points: int = 1
    points_include_radar: bool = False
    #: (x_min, x_max, y_min, y_max) strict window on the current centres in the LiDAR frame
    #: (``vad_current_propagated`` only); None = no window
    agent_window_lidar: tuple[float, float, float, float] | None = (-15.0, 15.0, -30.0, 30.0)
    #: skip annotations with visibility token 1 (0–40 %), as ST-P3
    skip_low_visibility: bool = False
    #: score the road-boundary intersection (``boundary_*`` keys)
    boundary: bool = False
    #: resample each boundary polyline to this many points by arc length (None = raw polyline)
    boundary_resample_pts: int | None = None
    #: ``vad`` | ``uniad`` | ``bevplanner`` | ``exact`` (see the module docstring)
    raster: str = "vad"
    #: force the prediction's indicator to 0 where the GT path itself collides (Q7)
    mask_gt_collisions: bool = True

    def __post_init__(self):
        for value, allowed, what in ((self.valid_samples, _VALID_SAMPLES, "valid_samples"),
                                     (self.box_heading, _HEADINGS, "box_heading"),
                                     (self.obstacles, _OBSTACLES, "obstacles"),
                                     (self.raster, _RASTERS, "raster")):
            if value not in allowed:
                raise ValueError(f"PlanningSettings.{what} must be one of {allowed}, got {value!r}")
        if self.raster != "exact":
            n = 2 * self.grid_half_m / self.grid_res_m
            if abs(n - round(n)) > 1e-9:
                raise ValueError("grid_half_m must be a multiple of grid_res_m / 2")
        unknown = set(self.obstacle_categories) - set(CATEGORIES)
        if unknown:
            raise ValueError(f"unknown obstacle categories {sorted(unknown)}")

    @property
    def grid_cells(self) -> int:
        """Cells per grid side."""
        return int(round(2 * self.grid_half_m / self.grid_res_m))


VAD: Final = PlanningSettings(
    name="vad", valid_samples="full_future", grid_half_m=50.0, grid_res_m=0.5, clamp_to_grid=True,
    box_heading="fixed", obstacles="vad_current_propagated", obstacle_categories=vad_obstacle_categories(),
    min_points=1, points_include_radar=False, agent_window_lidar=(-15.0, 15.0, -30.0, 30.0),
    boundary=False, raster="vad", mask_gt_collisions=True)
GENAD: Final = replace(VAD, name="genad")
UNIAD: Final = PlanningSettings(
    name="uniad", valid_samples="all", grid_half_m=50.0, grid_res_m=0.5, clamp_to_grid=True,
    box_heading="fixed", obstacles="future_annotations", obstacle_categories=categories_of_classes(VEHICLE_CLASSES),
    min_points=0, agent_window_lidar=None, boundary=False, raster="uniad", mask_gt_collisions=True)
BEVPLANNER: Final = PlanningSettings(
    name="bevplanner", valid_samples="full_future", grid_half_m=50.0, grid_res_m=0.1, clamp_to_grid=True,
    box_heading="displacement", heading_min_step_m=1.0, obstacles="future_annotations",
    obstacle_categories=categories_of_classes(VEHICLE_CLASSES), min_points=1, points_include_radar=True,
    agent_window_lidar=None, boundary=True, boundary_resample_pts=20, raster="bevplanner", mask_gt_collisions=True)
STRICT: Final = PlanningSettings(
    name="strict", valid_samples="full_future", clamp_to_grid=False, box_heading="path_yaw",
    heading_min_step_m=0.5, obstacles="future_annotations", obstacle_categories=ALL_AGENT_CATEGORIES,
    min_points=0, agent_window_lidar=None, boundary=True, boundary_resample_pts=None, raster="exact",
    mask_gt_collisions=True)
PRESETS: Final[dict[str, PlanningSettings]] = {p.name: p for p in (GENAD, VAD, UNIAD, BEVPLANNER, STRICT)}


# ----------------------------------------------------------------------------------------------------------
# L2 and aggregation helpers
# ----------------------------------------------------------------------------------------------------------

def l2_errors(pred: np.ndarray, gt: np.ndarray, step_mask: np.ndarray | None = None) -> np.ndarray:
    """Per-step L2 errors (S, 6) of paths (S, 6, 2); with ``step_mask`` (S, 6) UniAD's masked form
    √(Σ_c (p − g)²_c · mask) — 0 at masked steps."""
    err = np.linalg.norm(np.asarray(pred, float) - np.asarray(gt, float), axis=-1)
    return err if step_mask is None else np.where(step_mask, err, 0.0)


def l2_at(err: np.ndarray, horizon_s: int) -> np.ndarray:
    """Per-sample error at step 2T (S,)."""
    return np.asarray(err)[..., 2 * horizon_s - 1]


def l2_upto(err: np.ndarray, horizon_s: int) -> np.ndarray:
    """Per-sample mean error over steps 1..2T (S,) (masked steps count as 0 in the mean)."""
    return np.asarray(err)[..., : 2 * horizon_s].mean(axis=-1)


def at_step(ind: np.ndarray, horizon_s: int) -> np.ndarray:
    """Per-sample indicator at step 2T (S,)."""
    return np.asarray(ind, float)[..., 2 * horizon_s - 1]


def upto_steps(ind: np.ndarray, horizon_s: int) -> np.ndarray:
    """Per-sample mean of the per-step indicators over steps 1..2T (S,)."""
    return np.asarray(ind, float)[..., : 2 * horizon_s].mean(axis=-1)


def any_step(ind: np.ndarray, horizon_s: int) -> np.ndarray:
    """Per-sample 'happened at any step up to 2T' (S,)."""
    return np.asarray(ind, float)[..., : 2 * horizon_s].max(axis=-1)


def masked_indicators(pred_hits: np.ndarray, gt_hits: np.ndarray, step_valid: np.ndarray,
                      mask_gt: bool = True) -> np.ndarray:
    """Per-step indicators (S, 6) as floats: the prediction's hit, 0 where the GT path hits too (``mask_gt``)
    and 0 at invalid steps; masked steps stay in every denominator."""
    hit = np.asarray(pred_hits, bool) & np.asarray(step_valid, bool)
    if mask_gt:
        hit &= ~np.asarray(gt_hits, bool)
    return hit.astype(float)


def aggregate(l2: np.ndarray, collision: np.ndarray, boundary: np.ndarray | None = None) -> dict[str, float]:
    """The metric dict from per-sample per-step arrays (S, 6) of the scored samples (denominator S)."""
    s = int(np.asarray(l2).shape[0])
    out: dict[str, float] = {}

    def mean(v):
        return float(np.mean(v)) if s else float("nan")

    groups = [("l2_at", l2, l2_at), ("l2_upto", l2, l2_upto),
              ("collision_at", collision, at_step), ("collision_upto", collision, upto_steps),
              ("collision_any", collision, any_step)]
    if boundary is not None:
        groups += [("boundary_at", boundary, at_step), ("boundary_upto", boundary, upto_steps),
                   ("boundary_any", boundary, any_step)]
    for key, arr, fn in groups:
        vals = [mean(fn(arr, t)) if s else float("nan") for t in HORIZONS]
        for t, v in zip(HORIZONS, vals):
            out[f"{key}_{t}s"] = v
        out[f"{key}_avg"] = float(np.mean(vals)) if s else float("nan")
    out["samples"] = s
    return out


# ----------------------------------------------------------------------------------------------------------
# Native axes, headings, footprints, rasters
# ----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class NativeFrame:
    """The axes a rasteriser works in: ``native = rotation @ eval``; box yaws gain ``yaw_offset``;
    ``forward`` is the unit vector of the current heading in native coordinates."""

    rotation: np.ndarray
    yaw_offset: float
    forward: np.ndarray

    @property
    def left(self) -> np.ndarray:
        return np.array([-self.forward[1], self.forward[0]])


def native_frame(frame: str, raster: str) -> NativeFrame:
    """Native axes of ``raster`` for an evaluation ``frame`` (see the module docstring)."""
    if frame not in ("ego", "lidar"):
        raise ValueError(f"unknown frame {frame!r}")
    eval_fwd = 1 if frame == "lidar" else 0          # lidar: +y forward; ego: +x forward
    native_fwd = {"vad": 1, "uniad": 1, "bevplanner": 0}.get(raster, eval_fwd)
    fwd = np.array([0.0, 1.0]) if native_fwd == 1 else np.array([1.0, 0.0])
    if eval_fwd == native_fwd:
        return NativeFrame(np.eye(2), 0.0, fwd)
    if eval_fwd == 0:                                 # ego → (right, forward): rotate +90°
        return NativeFrame(np.array([[0.0, -1.0], [1.0, 0.0]]), math.pi / 2, fwd)
    return NativeFrame(np.array([[0.0, 1.0], [-1.0, 0.0]]), -math.pi / 2, fwd)   # lidar → (forward, left)


def _to_native(nf: NativeFrame, pts: np.ndarray) -> np.ndarray:
    if nf.yaw_offset == 0.0:
        return np.asarray(pts, float)
    r = nf.rotation
    p = np.asarray(pts, float)
    return np.stack([r[0, 0] * p[..., 0] + r[0, 1] * p[..., 1], r[1, 0] * p[..., 0] + r[1, 1] * p[..., 1]], axis=-1)


def displacement_headings(path: np.ndarray, forward: np.ndarray, min_step_m: float = 1.0) -> np.ndarray:
    """BEV-Planner's box heading (..., 6) for paths (..., 6, 2): atan2 of each step's displacement (the first
    from the current position = origin) relative to ``forward``, 0 where the displacement is < ``min_step_m``."""
    p = np.asarray(path, float)
    prev = np.concatenate([np.zeros_like(p[..., :1, :]), p[..., :-1, :]], axis=-2)
    d = p - prev
    left = np.array([-forward[1], forward[0]])
    psi = np.arctan2(d @ left, d @ forward)
    return np.where(np.linalg.norm(d, axis=-1) < min_step_m, 0.0, psi)


def path_yaw_headings(path: np.ndarray, forward: np.ndarray, min_chord_m: float = 0.5) -> np.ndarray:
    """The path's own heading (..., 6): direction of the chord p[k+1] − p[k−1] (p[−1] = origin; the last step
    uses p[5] − p[4]) relative to ``forward``; where the chord is shorter than ``min_chord_m`` the previous
    step's heading is kept (0 before the first step)."""
    p = np.asarray(path, float)
    ext = np.concatenate([np.zeros_like(p[..., :1, :]), p], axis=-2)        # p[-1], p[0..5]
    chord = np.concatenate([ext[..., 2:, :] - ext[..., :-2, :], ext[..., -1:, :] - ext[..., -2:-1, :]], axis=-2)
    left = np.array([-forward[1], forward[0]])
    psi = np.arctan2(chord @ left, chord @ forward)
    ok = np.linalg.norm(chord, axis=-1) >= min_chord_m
    out = np.zeros_like(psi)
    prev = np.zeros(psi.shape[:-1])
    for k in range(psi.shape[-1]):
        prev = np.where(ok[..., k], psi[..., k], prev)
        out[..., k] = prev
    return out


def footprint_lattice(settings: PlanningSettings, offset_m: float, forward: np.ndarray) -> tuple[int, int, int, int]:
    """(u_lo, u_hi, v_lo, v_hi): the integer grid points (native cell indices at zero translation) whose
    cell centres lie in the closed unrotated box centred ``offset_m`` ahead of the reference point."""
    res, half = settings.grid_res_m, settings.grid_half_m
    bx = -half + res / 2
    l2, w2 = settings.box_length_m / 2, settings.box_width_m / 2
    along = (math.ceil((offset_m - l2 - bx) / res), math.floor((offset_m + l2 - bx) / res))
    across = (math.ceil((-w2 - bx) / res), math.floor((w2 - bx) / res))
    return (*across, *along) if forward[1] == 1.0 else (*along, *across)


def _footprint_cont(settings, lattice_pts, point, psi):
    """Continuous grid coordinates (C, 2) of lattice points rotated by ``psi`` and translated by ``point``."""
    res = settings.grid_res_m
    c0 = settings.grid_half_m / res - 0.5
    c, s = math.cos(psi), math.sin(psi)
    d = lattice_pts - c0
    rot = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1) + c0
    return np.asarray(point, float) / res + rot


def _cells_from_cont(settings, cont):
    n = settings.grid_cells
    idx = np.floor(cont).astype(np.int64)
    if settings.clamp_to_grid:
        return np.clip(idx, 0, n - 1)
    keep = np.all((idx >= 0) & (idx < n), axis=1)
    return idx[keep]


def _lattice_points(lat):
    u = np.arange(lat[0], lat[1] + 1)
    v = np.arange(lat[2], lat[3] + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)


def ego_footprint_cells(path: np.ndarray, headings: np.ndarray, settings: PlanningSettings, offset_m: float,
                        forward: np.ndarray) -> list[np.ndarray]:
    """Native cell indices [i_u, i_v] (n_k, 2) under the ego box at each step of ``path`` (6, 2) (native
    coordinates, metres) with box ``headings`` (6,) (rad, CCW from ``forward``); grid rasters only."""
    if settings.raster == "exact":
        raise ValueError("the 'exact' raster has no grid cells")
    pts = _lattice_points(footprint_lattice(settings, offset_m, forward))
    return [_cells_from_cont(settings, _footprint_cont(settings, pts, p, float(h)))
            for p, h in zip(np.asarray(path, float), np.asarray(headings, float))]


def box_corners_2d(centers: np.ndarray, yaws: np.ndarray, lengths: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """BEV corners (M, 4, 2) in the order (+l/2, +w/2), (−l/2, +w/2), (−l/2, −w/2), (+l/2, −w/2)."""
    c = np.asarray(centers, float).reshape(-1, 2)
    yaw = np.asarray(yaws, float).reshape(-1)
    hl = np.asarray(lengths, float).reshape(-1)[:, None] / 2 * np.array([1.0, -1.0, -1.0, 1.0])
    hw = np.asarray(widths, float).reshape(-1)[:, None] / 2 * np.array([1.0, 1.0, -1.0, -1.0])
    cs, sn = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return np.stack([cs * hl - sn * hw + c[:, :1], sn * hl + cs * hw + c[:, 1:]], axis=-1)


def _vertex_pixels(settings: PlanningSettings, pts: np.ndarray) -> np.ndarray:
    """Image vertices (col, row) (..., 2) int64 of native points (..., 2) under the raster's rounding rule."""
    res, half = settings.grid_res_m, settings.grid_half_m
    bx = -half + res / 2
    u, v = pts[..., 0], pts[..., 1]
    if settings.raster == "vad":
        col, row = np.round((u - bx + res / 2) / res), np.round((-v - bx + res / 2) / res)
    elif settings.raster == "uniad":
        col, row = np.round((u - bx + res / 2) / res), np.round((v - bx + res / 2) / res)
    else:  # bevplanner
        col, row = np.trunc((u - bx) / res), np.trunc((v - bx) / res)
    return np.stack([col, row], axis=-1).astype(np.int64)


def _cells_to_image(settings, cells):
    """Native cells [i_u, i_v] → image (col, row)."""
    if settings.raster == "vad":
        return np.stack([cells[..., 0], settings.grid_cells - 1 - cells[..., 1]], axis=-1)
    return cells


def obstacle_raster(corners: np.ndarray, settings: PlanningSettings) -> np.ndarray:
    """The full occupancy grid (N, N) bool indexed [i_u, i_v] of obstacle boxes with native corners (M, 4, 2)
    (reference implementation; the evaluator rasterises only patches under the footprints)."""
    n = settings.grid_cells
    img = np.zeros((n, n), np.uint8)
    for poly in _vertex_pixels(settings, np.asarray(corners, float).reshape(-1, 4, 2)):
        cv2.fillPoly(img, [poly.astype(np.int32).reshape(-1, 1, 2)], 1)
    return _image_to_native(settings, img)


def boundary_raster(segments: np.ndarray, settings: PlanningSettings) -> np.ndarray:
    """The boundary grid (N, N) bool indexed [i_u, i_v] of line segments with native end points (G, 2, 2):
    vertices clipped to the grid, 1-pixel ``cv2.line`` (reference implementation)."""
    n = settings.grid_cells
    img = np.zeros((n, n), np.uint8)
    for a, b in np.clip(_vertex_pixels(settings, np.asarray(segments, float).reshape(-1, 2, 2)), 0, n - 1):
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 1, 1)
    return _image_to_native(settings, img)


def _image_to_native(settings, img):
    """Image [row, col] → [i_u, i_v]."""
    out = img.T.astype(bool)                    # [col, row]
    return out[:, ::-1] if settings.raster == "vad" else out


# ----------------------------------------------------------------------------------------------------------
# Collection of the per-sample inputs (batched over samples)
# ----------------------------------------------------------------------------------------------------------

_CATEGORY_INDEX: Final[dict[str, int]] = {c: i for i, c in enumerate(CATEGORIES)}


@dataclass
class _Inputs:
    tokens: tuple
    pred: np.ndarray             # (S, 6, 2) eval frame
    gt: np.ndarray               # (S, 6, 2)
    step_valid: np.ndarray       # (S, 6)
    gt_yaw: np.ndarray           # (S, 6) ego yaw in the eval frame
    offset: np.ndarray           # (S,) box centre ahead of the reference point
    ob_sample: np.ndarray        # (M,)
    ob_step: np.ndarray          # (M,)
    ob_center: np.ndarray        # (M, 2) eval frame
    ob_yaw: np.ndarray           # (M,)
    ob_length: np.ndarray
    ob_width: np.ndarray
    seg_sample: np.ndarray       # (G,)
    seg: np.ndarray              # (G, 2, 2) eval frame


def _box_filter(settings, categories: list, lidar, radar, vis) -> np.ndarray:
    allowed = np.zeros(len(CATEGORIES) + 1, bool)
    allowed[[_CATEGORY_INDEX[c] for c in settings.obstacle_categories]] = True
    try:
        idx = np.fromiter(map(_CATEGORY_INDEX.__getitem__, categories), np.int64, len(categories))
    except KeyError:
        idx = np.fromiter((_CATEGORY_INDEX.get(c, -1) for c in categories), np.int64, len(categories))
    keep = allowed[idx]
    if settings.min_points > 0:
        n = lidar + (radar if settings.points_include_radar else 0)
        keep &= n >= settings.min_points
    if settings.skip_low_visibility:
        keep &= vis != 1
    return keep


def _cat(arrays, shape, dtype=float):
    return np.concatenate(arrays).astype(dtype, copy=False) if arrays else np.zeros((0,) + shape, dtype)


def _collect(pairs, frame: str, settings: PlanningSettings) -> _Inputs:
    future_mode = settings.obstacles == "future_annotations"
    gts, preds = [], []
    for gt, plan in pairs:
        valid = np.asarray(gt.ego_future_mask, bool)
        if future_mode:
            valid = valid & np.array([fb is not None for fb in gt.future_boxes], bool)
        if settings.valid_samples == "full_future" and not valid.all():
            continue
        if plan is None:
            raise ValueError(f"sample {gt.token}: no planned path")
        plan = np.asarray(plan, float)
        if plan.shape != (NUM_STEPS, 2) or not np.isfinite(plan).all():
            raise ValueError(f"sample {gt.token}: plan must be a finite (6, 2) array, got {plan.shape}")
        gts.append((gt, valid))
        preds.append(plan)
    S = len(gts)
    tokens = tuple(g.token for g, _ in gts)
    step_valid = np.array([v for _, v in gts], bool).reshape(S, NUM_STEPS)
    pred = np.array(preds, float).reshape(S, NUM_STEPS, 2)
    lidar2ego = np.array([g.lidar2ego for g, _ in gts], float).reshape(S, 4, 4)
    poses = np.array([g.ego_future_poses for g, _ in gts], float).reshape(S, NUM_STEPS, 3)
    ego_from = np.linalg.inv(lidar2ego) if frame == "lidar" else None     # eval_from_ego per sample

    # GT path of the reference point (as genad_eval.frames.gt_plan_path, vectorised)
    ref = lidar2ego[:, :2, 3] if frame == "lidar" else np.zeros((S, 2))
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    path_ego = np.stack([poses[..., 0] + c * ref[:, None, 0] - s * ref[:, None, 1],
                         poses[..., 1] + s * ref[:, None, 0] + c * ref[:, None, 1]], axis=-1)
    if frame == "lidar":
        path = np.einsum("sij,skj->ski", ego_from[:, :2, :2], path_ego) + ego_from[:, None, :2, 3]
        yaw_off = np.arctan2(ego_from[:, 1, 0], ego_from[:, 0, 0])
    else:
        path, yaw_off = path_ego, np.zeros(S)
    gt_path = np.where(np.array([g.ego_future_mask for g, _ in gts], bool).reshape(S, NUM_STEPS)[..., None],
                       path, 0.0)
    gt_yaw = poses[..., 2] + yaw_off[:, None]
    offset = settings.box_offset_m + (lidar2ego[:, 0, 3] if frame == "ego" else np.zeros(S))

    # obstacles
    if future_mode:
        refs = [(i, k, fb) for i, (g, v) in enumerate(gts) for k, fb in enumerate(g.future_boxes)
                if v[k] and fb is not None and len(fb.category)]
        counts = np.array([len(fb.category) for _, _, fb in refs], np.int64)
        ob_sample = np.repeat(np.array([r[0] for r in refs], np.int64), counts)
        ob_step = np.repeat(np.array([r[1] for r in refs], np.int64), counts)
        cats = [c for _, _, fb in refs for c in fb.category]
        keep = _box_filter(settings, cats, _cat([fb.num_lidar_pts for *_, fb in refs], (), np.int64),
                           _cat([fb.num_radar_pts for *_, fb in refs], (), np.int64),
                           _cat([fb.visibility for *_, fb in refs], (), np.int64))
        c3 = _cat([fb.center for *_, fb in refs], (3,))[keep]
        yaw = _cat([fb.yaw for *_, fb in refs], ())[keep]
        size = _cat([fb.size_wlh for *_, fb in refs], (3,))[keep]
        ob_sample, ob_step = ob_sample[keep], ob_step[keep]
    else:
        counts = np.array([len(g.box_category) for g, _ in gts], np.int64)
        box_sample = np.repeat(np.arange(S), counts)
        cats = [c for g, _ in gts for c in g.box_category]
        keep = _box_filter(settings, cats, _cat([g.box_num_lidar_pts for g, _ in gts], (), np.int64),
                           _cat([g.box_num_radar_pts for g, _ in gts], (), np.int64),
                           _cat([g.box_visibility for g, _ in gts], (), np.int64))
        center = _cat([g.box_center for g, _ in gts], (3,))
        if settings.agent_window_lidar is not None and len(center):
            x0, x1, y0, y1 = settings.agent_window_lidar
            inv = np.linalg.inv(lidar2ego)[box_sample]
            cl = np.einsum("mij,mj->mi", inv[:, :2, :3], center) + inv[:, :2, 3]
            keep &= (cl[:, 0] > x0) & (cl[:, 0] < x1) & (cl[:, 1] > y0) & (cl[:, 1] < y1)
        fpose = _cat([g.box_future_poses for g, _ in gts], (NUM_STEPS, 3))[keep]
        fmask = _cat([g.box_future_mask for g, _ in gts], (NUM_STEPS,), bool)[keep]
        fmask = np.cumprod(fmask, axis=1).astype(bool) & step_valid[box_sample[keep]]   # prefix-contiguous
        bi, ob_step = np.nonzero(fmask)
        size = _cat([g.box_size_wlh for g, _ in gts], (3,))[keep][bi]
        c3 = np.concatenate([fpose[bi, ob_step, :2], center[keep][bi, 2:3]], axis=1)
        yaw = fpose[bi, ob_step, 2]
        ob_sample = box_sample[keep][bi]
    if frame == "lidar" and len(ob_sample):
        m = ego_from[ob_sample]
        ob_c = np.einsum("mij,mj->mi", m[:, :2, :3], c3) + m[:, :2, 3]
        yaw = yaw + yaw_off[ob_sample]
    else:
        ob_c = c3[:, :2]

    # road boundaries
    seg, seg_sample = np.zeros((0, 2, 2)), np.zeros(0, np.int64)
    if settings.boundary:
        lines, line_sample = [], []
        for i, (g, _) in enumerate(gts):
            for cls, pts in zip(g.map_class, g.map_points):
                if int(cls) == 2 and len(pts) >= 2:
                    lines.append(np.asarray(pts, float)[:, :2])
                    line_sample.append(i)
        if lines:
            if settings.boundary_resample_pts:
                res = resample_polylines(lines, settings.boundary_resample_pts)
                seg = np.stack([res[:, :-1], res[:, 1:]], axis=2).reshape(-1, 2, 2)
                seg_sample = np.repeat(np.array(line_sample, np.int64), settings.boundary_resample_pts - 1)
            else:
                seg = np.concatenate([np.stack([p[:-1], p[1:]], axis=1) for p in lines])
                seg_sample = np.repeat(np.array(line_sample, np.int64), [len(p) - 1 for p in lines])
        if frame == "lidar" and len(seg_sample):
            m = ego_from[seg_sample]
            seg = np.einsum("mij,mkj->mki", m[:, :2, :2], seg) + m[:, None, :2, 3]
    return _Inputs(tokens, pred, gt_path, step_valid, gt_yaw, offset, ob_sample.astype(np.int64),
                   ob_step.astype(np.int64), ob_c, yaw, size[:, 1], size[:, 0], seg_sample, seg)


# ----------------------------------------------------------------------------------------------------------
# Collision tests (broad phase on bounding boxes and separating axes, exact narrow phase)
# ----------------------------------------------------------------------------------------------------------

def _pairs_by_key(fp_key: np.ndarray, ob_key: np.ndarray):
    """All (footprint, obstacle) index pairs with equal keys."""
    order = np.argsort(ob_key, kind="stable")
    sk = ob_key[order]
    start = np.searchsorted(sk, fp_key, "left")
    cnt = np.searchsorted(sk, fp_key, "right") - start
    total = int(cnt.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    fi = np.repeat(np.arange(len(fp_key)), cnt)
    within = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return fi, order[np.repeat(start, cnt) + within]


def _bbox(pts):
    return np.stack([pts[..., 0].min(-1), pts[..., 0].max(-1), pts[..., 1].min(-1), pts[..., 1].max(-1)], axis=-1)


def _overlap(a, b, margin=0.0):
    """Bounding-box overlap of (n, 4) boxes [x0, x1, y0, y1], closed, within ``margin``."""
    return ((a[:, 0] <= b[:, 1] + margin) & (b[:, 0] <= a[:, 1] + margin)
            & (a[:, 2] <= b[:, 3] + margin) & (b[:, 2] <= a[:, 3] + margin))


def _rect_frame(corners: np.ndarray):
    """Centre (P, 2), unit axes (P, 2, 2) and half extents (P, 2) of rectangles given by cyclic corners (P, 4, 2)."""
    centre = (corners[:, 0] + corners[:, 2]) / 2
    edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 3] - corners[:, 0]], axis=1)
    length = np.linalg.norm(edges, axis=-1)
    axes = edges / np.where(length > 0, length, 1.0)[..., None]
    axes[length == 0] = 0.0
    return centre, axes, length / 2


def _separated(a_centre, a_axes, a_half, b: np.ndarray, margin: float) -> np.ndarray:
    """Separating-axis test of rectangles A (centre (P, 2), unit axes (P, 2, 2), half extents (P, 2)) and convex
    point sets b (P, 2 | 4, 2) on A's axes and the normals of b's edges: True where some axis separates them by
    more than ``margin`` (so their distance exceeds it). Exact for two rectangles or a rectangle and a segment;
    a subset of the axes is conservative."""
    if b.shape[1] == 2:
        b_edges = [b[:, 1] - b[:, 0]]
    else:
        b_edges = [b[:, 1] - b[:, 0], b[:, 2] - b[:, 1]]
    axes = [a_axes[:, 0], a_axes[:, 1]]
    for e in b_edges:
        nrm = np.stack([-e[:, 1], e[:, 0]], axis=1)
        ln = np.hypot(nrm[:, 0], nrm[:, 1])
        axes.append(nrm / np.where(ln > 0, ln, 1.0)[:, None])
    sep = np.zeros(len(b), bool)
    for u in axes:
        ux, uy = u[:, :1], u[:, 1:]
        ca = a_centre[:, 0] * u[:, 0] + a_centre[:, 1] * u[:, 1]
        ra = (a_half[:, 0] * np.abs(a_axes[:, 0, 0] * u[:, 0] + a_axes[:, 0, 1] * u[:, 1])
              + a_half[:, 1] * np.abs(a_axes[:, 1, 0] * u[:, 0] + a_axes[:, 1, 1] * u[:, 1]))
        pb = b[..., 0] * ux + b[..., 1] * uy
        if pb.shape[1] == 2:
            lo, hi = np.minimum(pb[:, 0], pb[:, 1]), np.maximum(pb[:, 0], pb[:, 1])
        else:
            lo = np.minimum(np.minimum(pb[:, 0], pb[:, 1]), np.minimum(pb[:, 2], pb[:, 3]))
            hi = np.maximum(np.maximum(pb[:, 0], pb[:, 1]), np.maximum(pb[:, 2], pb[:, 3]))
        sep |= (lo > ca + ra + margin) | (hi < ca - ra - margin)
    return sep


class _Footprints:
    """K ego footprints: native reference points (K, 2), headings (K,), box offsets (K,)."""

    def __init__(self, settings, nf, points, psi, offset):
        self.settings, self.nf = settings, nf
        self.points, self.psi, self.offset = points, psi, offset
        if settings.raster != "exact":
            self._cache: dict = {}
            uniq, inv = np.unique(offset, return_inverse=True)
            lat = np.array([footprint_lattice(settings, float(o), nf.forward) for o in uniq], np.int64).reshape(-1, 4)
            self.lat = lat[inv.reshape(-1)]
            self._grid_geometry()
        else:
            self.polygons = self._polygons()
            self.frame = _rect_frame(self.polygons)
            self.bbox = _bbox(self.polygons)

    def _grid_geometry(self):
        """The rotated lattice corners in continuous native grid coordinates → the rectangle (for the
        separating-axis test), the exact native cell bounding box, and whether clamping is involved."""
        st = self.settings
        res, n = st.grid_res_m, st.grid_cells
        c0 = st.grid_half_m / res - 0.5
        lat = self.lat
        corners = np.stack([lat[:, [0, 2]], lat[:, [1, 2]], lat[:, [1, 3]], lat[:, [0, 3]]], axis=1) - c0   # cyclic
        c, s = np.cos(self.psi)[:, None], np.sin(self.psi)[:, None]
        rot = np.stack([c * corners[..., 0] - s * corners[..., 1], s * corners[..., 0] + c * corners[..., 1]], -1)
        cont = self.points[:, None, :] / res + (rot + c0)                     # (K, 4, 2)
        self.frame = _rect_frame(cont)
        lo, hi = np.floor(cont.min(1)).astype(np.int64), np.floor(cont.max(1)).astype(np.int64)
        self.clamped = np.any((lo < 0) | (hi > n - 1), axis=1)
        if st.clamp_to_grid:
            lo, hi = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
        else:
            lo, hi = np.maximum(lo, 0), np.minimum(hi, n - 1)      # empty where lo > hi
        self.bbox = np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]], axis=1)   # native cells [u0, u1, v0, v1]

    def _lattice_offsets(self, lat):
        key = tuple(int(x) for x in lat)
        d = self._cache.get(key)
        if d is None:
            c0 = self.settings.grid_half_m / self.settings.grid_res_m - 0.5
            d = _lattice_points(key) - c0
            self._cache[key] = d
        return d

    def cells_batch(self, idx: np.ndarray, lat: tuple) -> np.ndarray:
        """Image (col, row) cells (n, C, 2) of footprints ``idx`` sharing the lattice ``lat``; cells dropped
        outside the grid (no clamping) are set to −1."""
        st = self.settings
        n = st.grid_cells
        d = self._lattice_offsets(lat)
        c0 = st.grid_half_m / st.grid_res_m - 0.5
        p = self.points[idx] / st.grid_res_m
        c, s = np.cos(self.psi[idx])[:, None], np.sin(self.psi[idx])[:, None]
        cells = np.empty((len(idx), len(d), 2), np.int64)
        cells[..., 0] = np.floor(p[:, :1] + ((c * d[None, :, 0] - s * d[None, :, 1]) + c0))
        cells[..., 1] = np.floor(p[:, 1:] + ((s * d[None, :, 0] + c * d[None, :, 1]) + c0))
        if self.clamped[idx].any():
            if st.clamp_to_grid:
                np.clip(cells, 0, n - 1, out=cells)
            else:
                cells[~np.all((cells >= 0) & (cells < n), axis=-1)] = -(n + 1)
        return _cells_to_image(st, cells)

    def _polygons(self):
        st = self.settings
        f = self.nf.forward
        d = np.stack([np.cos(self.psi) * f[0] - np.sin(self.psi) * f[1],
                      np.sin(self.psi) * f[0] + np.cos(self.psi) * f[1]], axis=1)        # heading unit vectors
        centre = self.points + self.offset[:, None] * d
        yaw = np.arctan2(d[:, 1], d[:, 0])
        return box_corners_2d(centre, yaw, np.full(len(yaw), st.box_length_m), np.full(len(yaw), st.box_width_m))


#: distance (grid cells) within which a footprint and a rasterised shape can share a cell: footprint cells lie
#: within [−1, 0]² of the continuous lattice rectangle, cv2 pixels within 1 of the polygon / line
_GRID_MARGIN: Final = 3.0
_CHUNK: Final = 4096


def _key_prefilter(fp_key, fp_bbox, shape_key, shape_bbox):
    """Indices of the shapes whose bounding box meets the union bounding box of the footprints of their key."""
    uk, inv = np.unique(fp_key, return_inverse=True)
    inv = inv.reshape(-1)
    ub = np.empty((len(uk), 4), fp_bbox.dtype)
    ub[:, [0, 2]] = np.iinfo(np.int64).max if fp_bbox.dtype.kind == "i" else np.inf
    ub[:, [1, 3]] = np.iinfo(np.int64).min if fp_bbox.dtype.kind == "i" else -np.inf
    np.minimum.at(ub[:, 0], inv, fp_bbox[:, 0])
    np.maximum.at(ub[:, 1], inv, fp_bbox[:, 1])
    np.minimum.at(ub[:, 2], inv, fp_bbox[:, 2])
    np.maximum.at(ub[:, 3], inv, fp_bbox[:, 3])
    j = np.clip(np.searchsorted(uk, shape_key), 0, max(len(uk) - 1, 0))
    ok = uk[j] == shape_key if len(uk) else np.zeros(len(shape_key), bool)
    ok &= _overlap(shape_bbox, ub[j])
    return np.nonzero(ok)[0]


def _candidates(fp_key, fp_bbox, shape_key, shape_bbox):
    """(footprint, shape) pairs with equal keys and overlapping bounding boxes."""
    keep = _key_prefilter(fp_key, fp_bbox, shape_key, shape_bbox)
    fi, oi = _pairs_by_key(fp_key, shape_key[keep])
    oi = keep[oi]
    cand = _overlap(fp_bbox[fi], shape_bbox[oi])
    return fi[cand], oi[cand]


def _grid_candidates(fps: _Footprints, fp_key, shape_native, shape_key):
    """Candidate (footprint, shape) pairs for shapes given by native vertices (M, n, 2) (grid units)."""
    n = fps.settings.grid_cells
    bb = _bbox(shape_native)
    bb = np.stack([np.maximum(bb[:, 0], 0), np.minimum(bb[:, 1], n - 1),
                   np.maximum(bb[:, 2], 0), np.minimum(bb[:, 3], n - 1)], axis=1)
    live = np.nonzero((bb[:, 0] <= bb[:, 1]) & (bb[:, 2] <= bb[:, 3]))[0]
    fi, oi = _candidates(fp_key, fps.bbox.astype(float), shape_key[live], bb[live])
    oi = live[oi]
    free = ~fps.clamped[fi]                  # clamped footprints keep the bbox test only
    if free.any():
        sel = fi[free]
        sep = _separated(fps.frame[0][sel], fps.frame[1][sel], fps.frame[2][sel], shape_native[oi[free]],
                         _GRID_MARGIN)
        drop = np.zeros(len(fi), bool)
        drop[np.nonzero(free)[0][sep]] = True
        fi, oi = fi[~drop], oi[~drop]
    return fi, oi


def _image_to_native_vertices(settings, px):
    """Image (col, row) vertices → native (i_u, i_v) as floats (VAD's rows are mirrored)."""
    out = px.astype(float)
    if settings.raster == "vad":
        out[..., 1] = settings.grid_cells - 1 - out[..., 1]
    return out


def _grid_hits(fps: _Footprints, fp_key, px, key, draw) -> np.ndarray:
    """Footprint hits (K,) against shapes with image vertices ``px`` (M, n, 2) drawn by ``draw(img, vertices)``.

    Per key (sample-step for obstacles, sample for boundaries) the candidate shapes are drawn (cv2) once into a
    patch = the union of their bounding boxes clipped to the grid — the same pixels as in the full grid — and
    the candidate footprints' cells are looked up there."""
    st = fps.settings
    n, res = st.grid_cells, st.grid_res_m
    hits = np.zeros(len(fp_key), bool)
    if not len(key) or not len(fp_key):
        return hits
    fi, oi = _grid_candidates(fps, fp_key, _image_to_native_vertices(st, px), key)
    if not len(fi):
        return hits
    m = len(key)
    combo = np.unique(fp_key[fi] * m + oi)                 # unique (key, shape), sorted by key
    sh_key, shapes = combo // m, combo % m
    fu = np.unique(fi)
    fu = fu[np.argsort(fp_key[fu], kind="stable")]         # unique footprints, sorted by key
    fu_key = fp_key[fu]
    keys = np.unique(sh_key)
    s_lo, s_hi = np.searchsorted(sh_key, keys, "left"), np.searchsorted(sh_key, keys, "right")
    f_lo, f_hi = np.searchsorted(fu_key, keys, "left"), np.searchsorted(fu_key, keys, "right")
    bb = _bbox(px)
    bb = np.stack([np.maximum(bb[:, 0], 0), np.minimum(bb[:, 1], n - 1),
                   np.maximum(bb[:, 2], 0), np.minimum(bb[:, 3], n - 1)], axis=1)
    ub = np.stack([np.minimum.reduceat(bb[shapes, 0], s_lo), np.maximum.reduceat(bb[shapes, 1], s_lo),
                   np.minimum.reduceat(bb[shapes, 2], s_lo), np.maximum.reduceat(bb[shapes, 3], s_lo)], 1)
    px32 = px.astype(np.int32)
    axis_aligned = fps.psi[fu] == 0.0
    lat = fps.lat[fu]
    p_grid = fps.points[fu] / res
    flip = st.raster == "vad"
    ranges: dict = {}

    def line_cells(pg, lo, hi):
        key_ = (lo, hi)
        k = ranges.get(key_)
        if k is None:
            k = ranges[key_] = np.arange(lo, hi + 1, dtype=float)
        idx = np.floor(pg + k).astype(np.int64)
        return np.clip(idx, 0, n - 1) if st.clamp_to_grid else idx[(idx >= 0) & (idx < n)]

    # process keys in chunks so that the rotated footprints' cells of a chunk fit in memory
    n_keys = len(keys)
    k0 = 0
    while k0 < n_keys:
        k1 = int(np.searchsorted(f_lo, f_lo[k0] + _CHUNK, "left"))
        k1 = min(max(k1, k0 + 1), n_keys)
        j0, j1 = int(f_lo[k0]), int(f_hi[k1 - 1])
        rot = np.nonzero(~axis_aligned[j0:j1])[0] + j0
        rot_cells: dict = {}
        if len(rot):
            groups: dict = {}
            for j in rot.tolist():
                groups.setdefault(tuple(lat[j].tolist()), []).append(j)
            for lt, members in groups.items():
                cells = fps.cells_batch(fu[members], lt)
                for r, j in enumerate(members):
                    rot_cells[j] = cells[r]
        for q in range(k0, k1):
            x0, x1, y0, y1 = (int(v) for v in ub[q])
            img = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
            shift = np.array([x0, y0], np.int32)
            if draw is _line:      # one call for all the key's segments (the same pixels as cv2.line each)
                cv2.polylines(img, list(px32[shapes[s_lo[q]:s_hi[q]]] - shift), False, 1, 1)
            else:
                for o in shapes[s_lo[q]:s_hi[q]].tolist():
                    draw(img, px32[o] - shift)
            for j in range(int(f_lo[q]), int(f_hi[q])):
                if axis_aligned[j]:
                    cols = line_cells(p_grid[j, 0], int(lat[j, 0]), int(lat[j, 1])) - x0
                    vv = line_cells(p_grid[j, 1], int(lat[j, 2]), int(lat[j, 3]))
                    rows = ((n - 1 - vv) if flip else vv) - y0
                    cols = cols[(cols >= 0) & (cols <= x1 - x0)]
                    rows = rows[(rows >= 0) & (rows <= y1 - y0)]
                    hit = len(cols) and len(rows) and img[np.ix_(rows, cols)].any()
                else:
                    c = rot_cells[j]
                    cc, rr = c[:, 0] - x0, c[:, 1] - y0
                    ok = (cc >= 0) & (cc <= x1 - x0) & (rr >= 0) & (rr <= y1 - y0)
                    hit = img[rr[ok], cc[ok]].any()
                if hit:
                    hits[fu[j]] = True
        k0 = k1
    return hits


def _fill(img, vertices):
    cv2.fillPoly(img, [vertices.reshape(-1, 1, 2)], 1)


def _line(img, vertices):
    (a0, a1), (b0, b1) = vertices.tolist()
    cv2.line(img, (a0, a1), (b0, b1), 1, 1)


def _exact_hits(fps: _Footprints, fp_key, geoms, geom_key) -> np.ndarray:
    """Footprint polygon hits (K,) against box polygons (M, 4, 2) or segments (G, 2, 2) with the same key:
    separating-axis test (exact for these convex shapes), each hit confirmed by shapely's ``intersects``."""
    hits = np.zeros(len(fp_key), bool)
    if not len(geom_key) or not len(fp_key):
        return hits
    fi, oi = _candidates(fp_key, fps.bbox, geom_key, _bbox(geoms))
    keep = ~_separated(fps.frame[0][fi], fps.frame[1][fi], fps.frame[2][fi], geoms[oi], 1e-9)
    fi, oi = fi[keep], oi[keep]
    while len(fi):
        uf, first = np.unique(fi, return_index=True)               # one pair per footprint at a time
        a = shapely.polygons(fps.polygons[uf])
        g = geoms[oi[first]]
        b = shapely.polygons(g) if geoms.shape[1] == 4 else shapely.linestrings(g)
        hit = shapely.intersects(a, b)
        hits[uf[hit]] = True
        rest = np.ones(len(fi), bool)
        rest[first] = False
        rest &= ~hits[fi]
        fi, oi = fi[rest], oi[rest]
    return hits


# ----------------------------------------------------------------------------------------------------------
# Scoring
# ----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlanningScores:
    """Per-sample breakdown of one protocol (scored samples only, in input order)."""

    settings: PlanningSettings
    frame: str
    tokens: tuple[str, ...]            # (S,) tokens of the scored samples
    step_valid: np.ndarray             # (S, 6) bool
    l2: np.ndarray                     # (S, 6) per-step L2 (0 at invalid steps)
    pred_collision_raw: np.ndarray     # (S, 6) bool: the prediction's footprint hits an obstacle
    gt_collision: np.ndarray           # (S, 6) bool: the GT footprint hits (True at invalid steps)
    collision: np.ndarray              # (S, 6) float: the masked per-step indicator that is scored
    pred_boundary_raw: np.ndarray | None = None
    gt_boundary: np.ndarray | None = None
    boundary: np.ndarray | None = None

    def metrics(self) -> dict[str, float]:
        """The aggregated metric dict (see the module docstring)."""
        return aggregate(self.l2, self.collision, self.boundary)


def score_planning(pairs: Sequence[tuple[SampleGT, np.ndarray]], frame: str,
                   settings: PlanningSettings) -> PlanningScores:
    """Per-sample, per-step L2 / collision / boundary arrays of ``pairs`` (GT, predicted plan (6, 2) in
    ``frame``) under ``settings``."""
    if frame not in ("ego", "lidar"):
        raise ValueError(f"unknown frame {frame!r}")
    inp = _collect(pairs, frame, settings)
    S = len(inp.tokens)
    masked_l2 = settings.valid_samples == "all"
    l2 = l2_errors(inp.pred, inp.gt, inp.step_valid if masked_l2 else None)
    tokens = inp.tokens
    if S == 0:
        z = np.zeros((0, NUM_STEPS))
        return PlanningScores(settings, frame, tokens, z.astype(bool), z, z.astype(bool), z.astype(bool), z,
                              *((z.astype(bool), z.astype(bool), z) if settings.boundary else (None, None, None)))

    nf = native_frame(frame, settings.raster)
    pred_n = _to_native(nf, inp.pred)
    gt_n = _to_native(nf, inp.gt)
    if settings.box_heading == "fixed":
        psi_pred = psi_gt = np.zeros((S, NUM_STEPS))
    elif settings.box_heading == "displacement":
        psi_pred = displacement_headings(pred_n, nf.forward, settings.heading_min_step_m)
        psi_gt = displacement_headings(gt_n, nf.forward, settings.heading_min_step_m)
    else:
        psi_pred = path_yaw_headings(pred_n, nf.forward, settings.heading_min_step_m)
        fwd_angle = 0.0 if frame == "ego" else math.pi / 2
        psi_gt = wrap_angle(inp.gt_yaw - fwd_angle)

    # footprints: pred then GT, valid steps only
    s_idx, k_idx = np.nonzero(inp.step_valid)
    nv = len(s_idx)
    points = np.concatenate([pred_n[s_idx, k_idx], gt_n[s_idx, k_idx]])
    psi = np.concatenate([psi_pred[s_idx, k_idx], psi_gt[s_idx, k_idx]])
    offset = np.concatenate([inp.offset[s_idx], inp.offset[s_idx]])
    fp_sample = np.concatenate([s_idx, s_idx])
    fp_key = fp_sample * NUM_STEPS + np.concatenate([k_idx, k_idx])
    fps = _Footprints(settings, nf, points, psi, offset)

    ob_key = inp.ob_sample * NUM_STEPS + inp.ob_step
    ob_c = _to_native(nf, inp.ob_center)
    corners = box_corners_2d(ob_c, inp.ob_yaw + nf.yaw_offset, inp.ob_length, inp.ob_width)
    seg = _to_native(nf, inp.seg)
    if settings.raster == "exact":
        hits = _exact_hits(fps, fp_key, corners, ob_key)
        bhits = _exact_hits(fps, fp_sample, seg, inp.seg_sample) if settings.boundary else None
    else:
        hits = _grid_hits(fps, fp_key, _vertex_pixels(settings, corners), ob_key, _fill)
        if settings.boundary:
            seg_px = np.clip(_vertex_pixels(settings, seg), 0, settings.grid_cells - 1)
            bhits = _grid_hits(fps, fp_sample, seg_px, inp.seg_sample, _line)
        else:
            bhits = None

    def unpack(h):
        pred_hit = np.zeros((S, NUM_STEPS), bool)
        gt_hit = ~inp.step_valid.copy()                  # invalid steps: GT-collided (UniAD's 255 grid)
        pred_hit[s_idx, k_idx] = h[:nv]
        gt_hit[s_idx, k_idx] = h[nv:]
        ind = masked_indicators(pred_hit, gt_hit, inp.step_valid, settings.mask_gt_collisions)
        return pred_hit, gt_hit, ind

    pc, gc, col = unpack(hits)
    if bhits is not None:
        pb, gb, bnd = unpack(bhits)
    else:
        pb = gb = bnd = None
    return PlanningScores(settings, frame, tokens, inp.step_valid, l2, pc, gc, col, pb, gb, bnd)


def evaluate_planning(pairs: Sequence[tuple[SampleGT, np.ndarray]], frame: str,
                      settings: PlanningSettings) -> dict[str, float]:
    """L2 / collision (/ boundary) metrics of the predicted plans (6, 2) in ``frame`` ('ego' | 'lidar') under
    ``settings``: ``l2_at_Ts``, ``l2_upto_Ts``, ``collision_{at,upto,any}_Ts`` (and ``boundary_*``) for
    T = 1, 2, 3 and ``avg``, plus ``samples``. Use :func:`score_planning` for the per-sample breakdown."""
    return score_planning(pairs, frame, settings).metrics()
