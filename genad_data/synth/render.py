"""Camera images of the synthetic world: a textured ground plane, a sky, and box solids.

Frames: ``global`` (metres, x east, y north, ground = plane z = 0), ``camera`` optical frame (x right,
y down, z forward). ``cam2global`` is the 4x4 camera → global transform, ``intrinsic`` the 3x3 pinhole
matrix; pixel (u, v) = (column, row) with integer coordinates at pixel centres (OpenCV convention).
Images are uint8 BGR (OpenCV order); solid colours are stored RGB and converted here.

Ground: a bird's-eye texture (``GroundScene``) is warped into the image through the ground homography.
Solids: faces drawn with ``cv2.fillConvexPoly`` (no anti-aliasing) in painter's order; solids are
ordered far-to-near with a separating-line test on their footprints, parts within a solid with a
separating-plane test in the solid's frame; faces are back-face culled, Lambertian-shaded from a fixed
sun, and clipped against the near plane z_cam > 0.1 m before projection.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np
import shapely
import shapely.ops

from genad_data.boxes import box_corners_batch
from genad_data.synth.solids import Solid
from genad_data.synth.town import Town

NEAR_M = 0.1
SUN_DIR = np.array([0.35, 0.45, 0.82]) / np.linalg.norm([0.35, 0.45, 0.82])
AMBIENT, DIFFUSE = 0.45, 0.55
_SHIFT = 4                                  # fixed-point sub-pixel bits for cv2 drawing
_SCALE = float(1 << _SHIFT)

# BGR colours
COLORS = {
    "terrain": (70, 110, 95), "asphalt": (68, 68, 70), "sidewalk": (168, 170, 172), "curb": (200, 200, 202),
    "median": (80, 130, 80), "grass": (60, 130, 72), "park": (60, 130, 72), "carpark": (56, 55, 55),
    "construction": (75, 110, 140), "plaza": (155, 168, 180), "building": (150, 152, 150),
    "white": (235, 235, 235), "yellow": (40, 190, 230), "bay_line": (215, 215, 215),
    "sky_top": (205, 150, 105), "sky_horizon": (235, 222, 205), "haze": (190, 185, 180),
}

#: Box faces as corner cycles (indices into ``genad_data.boxes`` corner order) and local outward normals.
_FACES = np.array([[0, 1, 2, 3], [4, 7, 6, 5], [0, 3, 7, 4], [1, 5, 6, 2], [0, 4, 5, 1], [2, 6, 7, 3]])
_FACE_NORMALS_LOCAL = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)

#: Fixed ID-buffer resolution for visibility (1/4 of nuScenes' 1600x900).
VISIBILITY_SIZE = (400, 225)


# ============================================================================================ ground

@dataclass(frozen=True, eq=False)
class GroundScene:
    """A bird's-eye ground texture (S, S, 3) uint8 BGR, north up. Texel (col, row) centre lies at global
    (x_west + (col + 0.5)·m, y_north − (row + 0.5)·m) with m = ``m_per_px``."""

    texture: np.ndarray
    x_west: float
    y_north: float
    m_per_px: float

    def global_from_texel(self) -> np.ndarray:
        """3x3 homography texel (col, row, 1) → global ground (x, y, 1)."""
        m = self.m_per_px
        return np.array([[m, 0.0, self.x_west + 0.5 * m], [0.0, -m, self.y_north - 0.5 * m], [0.0, 0.0, 1.0]])

    def texel_of(self, xy) -> np.ndarray:
        """Texel coordinates (..., 2) (col, row; float) of global ground points (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([(xy[..., 0] - self.x_west) / self.m_per_px - 0.5,
                         (self.y_north - xy[..., 1]) / self.m_per_px - 0.5], axis=-1)

    @classmethod
    def from_town(cls, town: Town, center_xy, radius_m: float = 80.0, m_per_px: float = 0.05) -> "GroundScene":
        """The ground texture of the square of half-size ``radius_m`` around ``center_xy`` (global, m)."""
        size = int(np.ceil(2 * radius_m / m_per_px))
        x_west, y_north = float(center_xy[0]) - radius_m, float(center_xy[1]) + radius_m
        scene = cls(np.empty((size, size, 3), np.uint8), x_west, y_north, m_per_px)
        _paint_town(scene, town, shapely.box(x_west - 1, y_north - size * m_per_px - 1,
                                             x_west + size * m_per_px + 1, y_north + 1))
        return scene


def _rings(geom) -> list[np.ndarray]:
    """Exterior and interior rings (each (N, 2)) of a (multi)polygon."""
    out = []
    for poly in getattr(geom, "geoms", [geom]):
        if isinstance(poly, shapely.Polygon) and not poly.is_empty:
            out.append(np.asarray(poly.exterior.coords)[:, :2])
            out.extend(np.asarray(r.coords)[:, :2] for r in poly.interiors)
    return out


def _lines(geom) -> list[np.ndarray]:
    """Coordinate arrays (N, 2) of a (multi)linestring / ring boundary."""
    if geom.is_empty:
        return []
    if isinstance(geom, (shapely.LineString, shapely.LinearRing)):
        return [np.asarray(geom.coords)[:, :2]]
    return [a for g in getattr(geom, "geoms", []) for a in _lines(g)]


class _Painter:
    """Draws global-frame geometry onto a GroundScene texture (fixed-point, no anti-aliasing)."""

    def __init__(self, scene: GroundScene, window: shapely.Polygon):
        self.scene, self.window = scene, window

    def _px(self, xy: np.ndarray) -> np.ndarray:
        return np.round(self.scene.texel_of(xy) * _SCALE).astype(np.int32)

    def fill(self, geom, color) -> None:
        geom = geom.intersection(self.window) if not self.window.contains(geom) else geom
        rings = [self._px(r) for r in _rings(geom)]
        if rings:
            cv2.fillPoly(self.scene.texture, rings, color, cv2.LINE_8, _SHIFT)

    def line(self, geom, color, width_m: float) -> None:
        geom = geom.intersection(self.window)
        thickness = max(1, int(round(width_m / self.scene.m_per_px)))
        lines = [self._px(p) for p in _lines(geom) if len(p) >= 2]
        if lines:
            cv2.polylines(self.scene.texture, lines, False, color, thickness, cv2.LINE_8, _SHIFT)


@lru_cache(maxsize=2)
def _noise(size: int) -> np.ndarray:
    """A fixed (size, size, 3) uint8 noise image in [0, 8] (same value in every channel)."""
    tile = np.random.default_rng(12345).integers(0, 9, (256, 256), dtype=np.uint8)
    reps = -(-size // 256)
    n = np.tile(tile, (reps, reps))[:size, :size]
    n = np.repeat(n[:, :, None], 3, axis=2)
    n.setflags(write=False)
    return n


def _dashes(line: shapely.LineString, dash_m: float = 3.0, gap_m: float = 6.0) -> list[shapely.LineString]:
    return [shapely.ops.substring(line, s, min(s + dash_m, line.length))
            for s in np.arange(0.0, line.length, dash_m + gap_m)]


def _paint_town(scene: GroundScene, town: Town, window: shapely.Polygon) -> None:
    """Paint the town's ground layers, bottom to top."""
    p = _Painter(scene, window)
    scene.texture[:] = COLORS["terrain"]
    near = lambda geoms: [g for g in geoms if g.intersects(window)]  # noqa: E731
    for block in town.blocks:
        if block.polygon.intersects(window):
            p.fill(block.polygon, COLORS.get(block.kind, COLORS["terrain"]))
            if block.kind == "carpark":
                _paint_bays(p, block.polygon.intersection(window.buffer(5)))
    for sw in near(town.sidewalks):
        p.fill(sw, COLORS["sidewalk"])
    drivable = near([r.polygon for r in town.roads] + [i.polygon for i in town.intersections])
    if drivable:
        union = shapely.union_all([g.intersection(window.buffer(2)) for g in drivable])
        p.line(union.boundary, COLORS["curb"], 0.6)
        p.fill(union, COLORS["asphalt"])
    noise = _noise(scene.texture.shape[0])
    cv2.add(scene.texture, noise, dst=scene.texture)
    cv2.subtract(scene.texture, (4, 4, 4, 0), dst=scene.texture)
    for road in town.roads:
        if road.median is not None and road.median.intersects(window):
            p.fill(road.median, COLORS["curb"])
            p.fill(road.median.buffer(-0.25), COLORS["median"])
    for cw in town.crosswalks:
        if cw.polygon.intersects(window):
            _paint_crosswalk(p, cw.polygon, np.asarray(cw.axis, dtype=np.float64))
    for mk in town.markings:
        line = shapely.LineString(np.asarray(mk.points)[:, :2])
        if line.length == 0 or not line.intersects(window):
            continue
        _paint_marking(p, line, mk.style, COLORS["yellow" if mk.color == "yellow" else "white"], mk.width_m)


def _paint_marking(p: _Painter, line: shapely.LineString, style: str, color, width_m: float) -> None:
    if style == "dashed":
        for dash in _dashes(line):
            p.line(dash, color, width_m)
    elif style == "double":
        for side in (-1.0, 1.0):
            p.line(line.offset_curve(side * width_m), color, width_m)
    else:
        p.line(line, color, width_m)


def _paint_crosswalk(p: _Painter, polygon: shapely.Polygon, axis: np.ndarray,
                     bar_m: float = 0.5, period_m: float = 1.0) -> None:
    """White bars, long side parallel to the road, stacked along the walking ``axis`` (2, 2)."""
    u = axis[1] - axis[0]
    length = np.linalg.norm(u)
    if length < 1e-6:
        return
    u /= length
    v = np.array([-u[1], u[0]])
    reach = 2.0 * np.sqrt(polygon.area) + length + 10.0
    centre = np.asarray(polygon.centroid.coords[0])
    for s in np.arange(-reach / 2, reach / 2, period_m):
        a, b = centre + u * s, centre + u * (s + bar_m)
        bar = shapely.Polygon([a - v * reach, b - v * reach, b + v * reach, a + v * reach])
        piece = bar.intersection(polygon)
        if not piece.is_empty:
            p.fill(piece, COLORS["white"])


def _paint_bays(p: _Painter, polygon, spacing_m: float = 2.6, depth_m: float = 5.0) -> None:
    """Parking-bay lines: across the long axis of the block, in a row along each long edge."""
    if polygon.is_empty or polygon.area < 50.0:
        return
    rect = np.asarray(polygon.minimum_rotated_rectangle.exterior.coords)[:4]
    e0, e1 = rect[1] - rect[0], rect[2] - rect[1]
    if np.linalg.norm(e0) < np.linalg.norm(e1):
        rect = rect[[1, 2, 3, 0]]
        e0, e1 = rect[1] - rect[0], rect[2] - rect[1]
    along = e0 / np.linalg.norm(e0)
    across = e1 / np.linalg.norm(e1)
    lines = []
    for start, direction in ((rect[0] + across * 1.0, across), (rect[3] - across * 1.0, -across)):
        for s in np.arange(1.0, np.linalg.norm(e0) - 1.0, spacing_m):
            a = start + along * s
            lines.append(shapely.LineString([a, a + direction * depth_m]))
    p.line(shapely.MultiLineString(lines).intersection(polygon), COLORS["bay_line"], 0.12)


def _render_ground(scene: GroundScene, cam2global: np.ndarray, intrinsic: np.ndarray, width: int, height: int) -> np.ndarray:
    """The ground (warped texture) below the horizon and a sky gradient above it, (H, W, 3) BGR."""
    g2c = np.linalg.inv(cam2global)
    proj = intrinsic @ g2c[:3, :]
    ground2img = proj[:, [0, 1, 3]]                              # (x, y, 1) on z = 0 → image
    img2texel = np.linalg.inv(scene.global_from_texel()) @ np.linalg.inv(ground2img)
    image = cv2.warpPerspective(scene.texture, img2texel, (width, height),
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=COLORS["haze"])
    # vertical component of each pixel's ray in global: affine in (u, v)
    a, b, c = (cam2global[:3, :3] @ np.linalg.inv(intrinsic))[2]
    us = np.arange(width, dtype=np.float32)
    vs = np.arange(height, dtype=np.float32)
    up = (a * us[None, :] + (b * vs[:, None] + c)).astype(np.float32)   # > 0: ray goes up
    sky = up >= -1e-6 if cam2global[2, 3] > 0 else np.ones_like(up, bool)
    if sky.any():
        t = np.clip(up * 3.0, 0.0, 1.0)[..., None]
        top, hor = np.array(COLORS["sky_top"], np.float32), np.array(COLORS["sky_horizon"], np.float32)
        sky_img = (hor + (top - hor) * t).astype(np.uint8)
        image = np.where(sky[..., None], sky_img, image)
    return image


# ============================================================================================ solids

def _footprints(solids: Sequence[Solid]) -> np.ndarray:
    """Bottom rectangles (N, 4, 2) of the solids' enclosing boxes (global x, y)."""
    c = np.array([s.box_center for s in solids])
    sz = np.array([s.box_size_wlh for s in solids])
    yaw = np.array([s.box_yaw for s in solids])
    return box_corners_batch(c, sz, yaw)[:, [2, 3, 7, 6], :2]


def _kahn(n: int, after: list[list[int]], indegree: np.ndarray, distance: np.ndarray) -> list[int]:
    """Topological order (edges i → j: draw j after i), farthest first among free items; cycles broken far-first."""
    indeg = indegree.copy()
    heap = [(-distance[i], i) for i in range(n) if indeg[i] == 0]
    heapq.heapify(heap)
    done = np.zeros(n, bool)
    order: list[int] = []
    while len(order) < n:
        if not heap:                                               # cycle: release the farthest pending item
            i = int(max(np.flatnonzero(~done), key=lambda k: distance[k]))
            indeg[i] = 0
            heap.append((-distance[i], i))
        _, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        order.append(i)
        for j in after[i]:
            indeg[j] -= 1
            if indeg[j] == 0 and not done[j]:
                heapq.heappush(heap, (-distance[j], j))
    return order


def _nearer_by_separation(lo_i, hi_i, lo_j, hi_j, cam) -> np.ndarray:
    """For pairs and candidate axes (..., K): +1 if i is nearer, −1 if j is nearer, 0 if not separated."""
    i_low = hi_i <= lo_j + 1e-9
    j_low = hi_j <= lo_i + 1e-9
    sep_i_low = (hi_i + lo_j) / 2
    sep_j_low = (hi_j + lo_i) / 2
    res = np.where(i_low, np.where(cam < sep_i_low, 1, -1), 0)
    res = np.where(j_low & ~i_low, np.where(cam > sep_j_low, 1, -1), res)
    return res


def _first_nonzero(res: np.ndarray) -> np.ndarray:
    """Per row, the first non-zero entry along the last axis (0 if none)."""
    idx = np.argmax(res != 0, axis=-1)
    return np.take_along_axis(res, idx[..., None], axis=-1)[..., 0]


def _solid_order(solids: Sequence[Solid], cam_xyz: np.ndarray, bboxes: np.ndarray) -> list[int]:
    """Painter's order (far first) of solids, from separating lines between their footprints."""
    n = len(solids)
    centers = np.array([s.box_center for s in solids])
    distance = np.linalg.norm(centers - cam_xyz, axis=1)
    if n < 2:
        return list(range(n))
    fp = _footprints(solids)
    edges = np.stack([fp[:, 1] - fp[:, 0], fp[:, 2] - fp[:, 1]], axis=1)    # (N, 2, 2)
    normals = np.stack([-edges[..., 1], edges[..., 0]], -1)
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    ii, jj = np.triu_indices(n, 1)
    overlap = ((bboxes[ii, 0] <= bboxes[jj, 2]) & (bboxes[jj, 0] <= bboxes[ii, 2])
               & (bboxes[ii, 1] <= bboxes[jj, 3]) & (bboxes[jj, 1] <= bboxes[ii, 3]))
    ii, jj = ii[overlap], jj[overlap]
    axes = np.concatenate([normals[ii], normals[jj]], axis=1)                # (M, 4, 2)
    proj_i = np.einsum("mkd,mcd->mkc", axes, fp[ii])
    proj_j = np.einsum("mkd,mcd->mkc", axes, fp[jj])
    cam = axes @ cam_xyz[:2]
    res = _first_nonzero(_nearer_by_separation(proj_i.min(-1), proj_i.max(-1), proj_j.min(-1), proj_j.max(-1), cam))
    fallback = np.where(distance[ii] < distance[jj], 1, -1)
    res = np.where(res == 0, fallback, res)
    after: list[list[int]] = [[] for _ in range(n)]
    indegree = np.zeros(n, np.int64)
    for i, j, r in zip(ii.tolist(), jj.tolist(), res.tolist()):
        far, near = (j, i) if r > 0 else (i, j)
        after[far].append(near)
        indegree[near] += 1
    return _kahn(n, after, indegree, distance)


def _part_order(solid: Solid, cam_xyz: np.ndarray) -> list[int]:
    """Painter's order of a solid's parts, from separating planes in the solid's (shared-yaw) frame."""
    p = solid.num_parts
    if p < 2:
        return [0]
    c, s = np.cos(solid.box_yaw), np.sin(solid.box_yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    local = (solid.centers - solid.box_center) @ rot
    half = solid.sizes_wlh[:, [1, 0, 2]] / 2
    lo, hi = local - half, local + half
    cam = (cam_xyz - solid.box_center) @ rot
    distance = np.linalg.norm(local - cam, axis=1)
    ii, jj = np.triu_indices(p, 1)
    res = _first_nonzero(_nearer_by_separation(lo[ii], hi[ii], lo[jj], hi[jj], cam[None, :]))
    res = np.where(res == 0, np.where(distance[ii] < distance[jj], 1, -1), res)
    after: list[list[int]] = [[] for _ in range(p)]
    indegree = np.zeros(p, np.int64)
    for i, j, r in zip(ii.tolist(), jj.tolist(), res.tolist()):
        far, near = (j, i) if r > 0 else (i, j)
        after[far].append(near)
        indegree[near] += 1
    return _kahn(p, after, indegree, distance)


def _clip_near(poly_cam: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of a convex polygon (N, 3) in camera coordinates to z ≥ NEAR_M."""
    out = []
    n = len(poly_cam)
    for k in range(n):
        a, b = poly_cam[k], poly_cam[(k + 1) % n]
        a_in, b_in = a[2] >= NEAR_M, b[2] >= NEAR_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


@dataclass
class _View:
    """A camera for drawing: global → camera (4x4), intrinsics (3x3), image size, camera position (global)."""

    g2c: np.ndarray
    intrinsic: np.ndarray
    width: int
    height: int
    cam_xyz: np.ndarray

    @classmethod
    def of(cls, cam2global, intrinsic, width, height) -> "_View":
        cam2global = np.asarray(cam2global, dtype=np.float64)
        return cls(np.linalg.inv(cam2global), np.asarray(intrinsic, np.float64), int(width), int(height),
                   cam2global[:3, 3].copy())


def _project(view: _View, pts_cam: np.ndarray) -> np.ndarray:
    uvw = pts_cam @ view.intrinsic.T
    return uvw[..., :2] / uvw[..., 2:3]


def _visible(view: _View, solids: Sequence[Solid]) -> tuple[list[int], np.ndarray, list[np.ndarray]]:
    """Indices of solids possibly in view, their pixel bboxes (x0, y0, x1, y1; infinite when a solid straddles
    the near plane) and their part corners (P, 8, 3) global."""
    if not solids:
        return [], np.zeros((0, 4)), []
    counts = np.array([s.num_parts for s in solids])
    all_corners = box_corners_batch(np.concatenate([s.centers for s in solids]),
                                    np.concatenate([s.sizes_wlh for s in solids]),
                                    np.concatenate([s.yaws for s in solids]))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    cam = all_corners @ view.g2c[:3, :3].T + view.g2c[:3, 3]                    # (P, 8, 3)
    n_front = np.add.reduceat((cam[..., 2] >= NEAR_M).sum(axis=1), starts)
    uv = _project(view, np.where(cam[..., 2:3] >= NEAR_M, cam, [0.0, 0.0, 1.0]))
    lo = np.minimum.reduceat(uv.min(axis=1), starts)
    hi = np.maximum.reduceat(uv.max(axis=1), starts)
    straddle = (n_front > 0) & (n_front < counts * 8)
    lo[straddle], hi[straddle] = -np.inf, np.inf
    in_view = (n_front > 0) & (hi[:, 0] >= -1) & (hi[:, 1] >= -1) & (lo[:, 0] <= view.width) & (lo[:, 1] <= view.height)
    keep = np.flatnonzero(in_view).tolist()
    corners = [all_corners[starts[k]:starts[k] + counts[k]] for k in keep]
    return keep, np.concatenate([lo, hi], axis=1)[keep], corners


def _draw_solids(image: np.ndarray, view: _View, solids: Sequence[Solid], shaded: bool) -> None:
    """Draw the solids' front faces in painter's order: shaded RGB → BGR colours if ``shaded``, else the
    solid's index + 1 as a scalar (ID buffer)."""
    keep, boxes, corners = _visible(view, solids)
    if not keep:
        return
    visible_solids = [solids[k] for k in keep]
    ordered_corners, yaws, values = [], [], []
    for idx in _solid_order(visible_solids, view.cam_xyz, boxes):
        solid = visible_solids[idx]
        for part in _part_order(solid, view.cam_xyz):
            ordered_corners.append(corners[idx][part])
            yaws.append(solid.yaws[part])
            values.append(solid.colors_rgb[part] if shaded else (keep[idx] + 1,) * 3)
    _draw_parts(image, view, np.array(ordered_corners), np.array(yaws), np.array(values, np.float64), shaded)


def _draw_parts(image: np.ndarray, view: _View, corners_g: np.ndarray, yaws: np.ndarray, values: np.ndarray,
                shaded: bool) -> None:
    """Draw, in the given order, the camera-facing faces of box parts: corners (Q, 8, 3) global, yaws (Q,),
    colours (Q, 3) RGB (``shaded``: Lambertian-shaded, drawn BGR) or scalar values (Q, 3) drawn as is."""
    c, s = np.cos(yaws), np.sin(yaws)
    zeros, ones = np.zeros_like(c), np.ones_like(c)
    ax, ay, az = np.stack([c, s, zeros], -1), np.stack([-s, c, zeros], -1), np.stack([zeros, zeros, ones], -1)
    normals = np.stack([ax, -ax, ay, -ay, az, -az], axis=1)                      # (Q, 6, 3) global
    face_centres = corners_g[:, _FACES].mean(axis=2)                             # (Q, 6, 3)
    facing = np.einsum("qfd,qfd->qf", normals, view.cam_xyz - face_centres) > 1e-9
    cam = corners_g @ view.g2c[:3, :3].T + view.g2c[:3, 3]                        # (Q, 8, 3)
    in_front = np.all(cam[..., 2] >= NEAR_M, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv_all = np.nan_to_num(np.round(_project(view, cam) * _SCALE))
    uv_all = np.clip(uv_all, -(1 << 28), 1 << 28).astype(np.int32)
    if shaded:
        k = AMBIENT + DIFFUSE * np.maximum(0.0, normals @ SUN_DIR)               # (Q, 6)
        colours = np.clip(np.round(values[:, None, ::-1] * k[..., None]), 0, 255).astype(int)
    else:
        colours = np.repeat(values[:, None, :], 6, axis=1).astype(int)
    colours = colours.tolist()
    for q, f in zip(*np.nonzero(facing)):
        face = _FACES[f]
        if in_front[q]:
            uv = uv_all[q, face]
        else:
            poly = _clip_near(cam[q, face])
            if len(poly) < 3:
                continue
            uv = np.clip(np.round(_project(view, poly) * _SCALE), -(1 << 28), 1 << 28).astype(np.int32)
        cv2.fillConvexPoly(image, uv, colours[q][f], cv2.LINE_8, _SHIFT)


def _shaded_bgr(rgb, normal) -> tuple[int, int, int]:
    """Lambertian shade of an RGB colour for a face normal (global), as a BGR tuple."""
    k = AMBIENT + DIFFUSE * max(0.0, float(np.asarray(normal, np.float64) @ SUN_DIR))
    r, g, b = np.clip(np.round(np.asarray(rgb, np.float64) * k), 0, 255).astype(int).tolist()
    return b, g, r


def render_camera(scene: GroundScene, solids: Sequence[Solid], cam2global: np.ndarray, intrinsic: np.ndarray,
                  width: int, height: int) -> np.ndarray:
    """Render one camera image (H, W, 3) uint8 BGR: ground texture, sky, and the solids (agents and buildings)."""
    image = _render_ground(scene, np.asarray(cam2global, np.float64), np.asarray(intrinsic, np.float64), width, height)
    image = np.ascontiguousarray(image)
    _draw_solids(image, _View.of(cam2global, intrinsic, width, height), solids, shaded=True)
    return image


# ======================================================================================== visibility

def _scaled_view(cam2global, intrinsic, width, height) -> _View:
    """The camera at the fixed visibility resolution (intrinsics scaled from ``width`` x ``height``)."""
    vw, vh = VISIBILITY_SIZE
    k = np.asarray(intrinsic, np.float64).copy()
    k[0] *= vw / width
    k[1] *= vh / height
    return _View.of(cam2global, k, vw, vh)


def visible_fractions(solids: Sequence[Solid], cameras: Sequence[tuple], occluders: Sequence[Solid] = ()) -> dict[int, float]:
    """Visible fraction of every agent in ``solids`` over all ``cameras`` ((cam2global, intrinsic, width, height)):
    visible ID-buffer pixels / unoccluded silhouette pixels, at the fixed ``VISIBILITY_SIZE`` resolution;
    ``occluders`` (buildings) hide agents but get no entry. Agents seen by no camera get 0."""
    everything = list(solids) + list(occluders)
    n_agents = len(solids)
    visible = np.zeros(n_agents, np.int64)
    silhouette = np.zeros(n_agents, np.int64)
    for cam2global, intrinsic, width, height in cameras:
        view = _scaled_view(cam2global, intrinsic, width, height)
        ids = np.zeros((view.height, view.width), np.uint16)
        _draw_solids(ids, view, everything, shaded=False)
        counts = np.bincount(ids.ravel(), minlength=len(everything) + 1)
        visible += counts[1:n_agents + 1]
        scratch = np.zeros_like(ids, dtype=np.uint8)
        keep, _, corners = _visible(view, solids)
        for k, cg in zip(keep, corners):
            scratch[:] = 0
            _draw_parts(scratch, view, cg, solids[k].yaws, np.ones((len(cg), 3)), shaded=False)
            silhouette[k] += int(np.count_nonzero(scratch))
    frac = np.where(silhouette > 0, visible / np.maximum(silhouette, 1), 0.0)
    return {int(s.instance_id): float(min(f, 1.0)) for s, f in zip(solids, frac)}


# =========================================================================================== encoding

def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    """JPEG bytes of a uint8 BGR image."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
