"""Vector-map ground truth of a keyframe: dividers, pedestrian crossings and road boundaries as polylines.

The extraction follows VAD's ``VectorizedLocalMap`` (docs: ``nuscenes_format.md`` §3.7); only the patch
differs between the two conventions this module serves (each map is vectorised on its own patch, never cut out of a larger one):

* the shards (``LocationMap.map_columns``): the rectangle ``MAP_PATCH_X_M × MAP_PATCH_Y_M`` of the keyframe's
  **ego frame** (x forward, y left, metres), located by the ego pose's translation and yaw only;
* VAD's own convention (``vad_patch_vectors``, the shards' ``map_lidar_*``): a 60 m × 30 m patch centred at the
  LiDAR origin, aligned with the LiDAR yaw, in the lidar-yaw-aligned BEV frame (x right ∈ [−15, 15], y forward
  ∈ [−30, 30]);
* BEV-Planner's (``bevplanner_patch``, the shards' ``map_bevplanner_*``): 60 m × 30 m about the ego origin,
  ego frame.

Both are a ``LocalPatch``: a planar frame (origin and yaw in the global map frame) and an axis-aligned box in it.
The rule, per class (ids of ``genad_data.classes.MAP_CLASSES``):

* **divider (0)**: every ``road_divider`` then every ``lane_divider`` line (map-file order) intersected with the
  patch; each LineString part is one element (no merging); points (a line that only touches the patch) are
  dropped and counted.
* **ped_crossing (1)**: the ``ped_crossing`` polygons, each intersected with the patch, are unioned; every
  exterior ring (oriented clockwise) and then every interior ring (counter-clockwise) of the union is intersected
  with the patch *grown* by 0.2 m and its parts are line-merged. Edges that lie on the patch boundary (where a
  crossing is cut) are therefore kept: a crossing stays a closed ring.
* **boundary (2)**: the same with the union of the ``road_segment`` and ``lane`` polygons, but the rings are
  intersected with the patch *shrunk* by 0.2 m, so edges cut by the patch become open polylines ending 0.2 m
  inside it, and rings fully inside stay closed (first point == last point); the union is taken over a block
  of the map rather than the clipped pieces (see below).

Where VAD's instance splitter raises ``NotImplementedError`` (a clipped geometry that is a Point or a
GeometryCollection, e.g. a divider that only touches the patch), we keep the line parts (line-merged, for rings)
and count the rest in ``LocationMap.dropped``. Invalid polygons (shapely ``is_valid`` false, or too few nodes to
build) are skipped at load and counted in ``LocationMap.skipped``. Coordinates are not resampled
(``resample_polyline`` does VAD's fixed-number resampling). The start vertex of a closed ring and the order of the
elements within a class are whatever GEOS's union gives (VAD's rule leaves them open; its permutation-equivalent
GT tries every start vertex of a closed ring).

Two deliberate differences in the order of operations, both the same in exact arithmetic:

* VAD rotates every clipped polygon into the local frame and then takes the union; we take the union in the
  global frame and rotate it. Neighbouring map polygons share nodes (a lane's edge lies on its road segment's
  edge), and after the rotation those edges are only nearly coincident: GEOS's floating-point union then leaves
  zero-width spikes and slivers that change with the GEOS version. In the global frame the shared coordinates are
  identical and the union is clean (and the same across GEOS versions).
* Boundaries: VAD clips each road segment and lane to the patch and unions the pieces; we union the whole
  polygons that meet a fixed block of the map (``BOUNDARY_CELL_M`` grid, 2 × 2 cells; ``_BoundaryBlock``,
  built once per block and shared by every patch inside it) and cut that union's rings with the shrunk patch.
  (∪ Aᵢ) ∩ P = ∪ (Aᵢ ∩ P), and the patch's own edges, which the clipped union has and the block's has not, lie
  outside the shrunk box, so the polylines are the same; only the last bits of a vertex computed by GEOS (where
  a ring crosses the shrunk box, where two polygons' edges cross) can differ (≤ 3e-11 m on the 800 keyframes of
  a 20-scene val set), besides the start vertex of a closed ring and the order of the elements, which were
  never promised. Dividers and crossings are clipped per patch as VAD does, bit for bit as before; a crossing
  strictly inside a patch is clipped once for all patches (GEOS's overlay builds such a result from the
  crossing's own edges only, so it is the same whichever patch holds it; ``_Layer.clipped_alone``), and a
  crossing ring, always strictly inside the grown box, is the line GEOS would return for it.

``LocationMap.scene_map_columns`` (and ``RouteMap.scene_columns``) take all the keyframes of a scene at once:
the same values as one ``map_columns`` per keyframe, with the map queried and clipped for all of them together.
"""
from __future__ import annotations

from collections import Counter, OrderedDict
from dataclasses import dataclass
from functools import cached_property
from itertools import accumulate
from typing import Sequence

import numpy as np
import shapely
from shapely.errors import GEOSException

from genad_data.classes import MAP_CLASSES
from genad_data.frames import ground_pose
from genad_data.map_cut import RING_MARGIN_M
from genad_data.nuscenes.map_expansion import MapExpansion
from genad_data.polylines import VAD_NUM_POINTS, resample_polyline, resample_polylines  # noqa: F401  (re-exported)
from genad_data.shards.schema import (BEVPLANNER_MAP_PATCH_X_M, BEVPLANNER_MAP_PATCH_Y_M, MAP_PATCH_X_M,
                                     MAP_PATCH_Y_M, VAD_MAP_PATCH_X_M, VAD_MAP_PATCH_Y_M)

DIVIDER = MAP_CLASSES.index("divider")
PED_CROSSING = MAP_CLASSES.index("ped_crossing")
BOUNDARY = MAP_CLASSES.index("boundary")

#: Margin (m) by which the patch is grown for crossing rings and shrunk for boundary rings (VAD's 0.2 m).
#: VAD's patch (metres): (along the lidar y axis, along the lidar x axis), from pc_range ±30 m × ±15 m.
VAD_PATCH_SIZE_M = (VAD_MAP_PATCH_Y_M[1] - VAD_MAP_PATCH_Y_M[0], VAD_MAP_PATCH_X_M[1] - VAD_MAP_PATCH_X_M[0])
#: VAD's fixed number of points per polyline.


#: Side (m) of the grid cells of the boundary unions: a patch's boundary is cut from the union of the road segments
#: and lanes that meet the 2 × 2 cells from the cell of its lower-left corner (``_block_key``), so it must be no
#: larger than a cell (the map patches' bounding boxes are at most 82 m).
BOUNDARY_CELL_M = 100.0
_BOUNDARY_CHUNK_SEGMENTS = 32
_BOUNDARY_BLOCKS_KEPT = 32
_CROSSING_UNIONS_KEPT = 4096

_LINE_LAYERS = ("road_divider", "lane_divider")
_CROSSING_LAYER = "ped_crossing"
_BOUNDARY_LAYERS = ("road_segment", "lane")


@dataclass(frozen=True)
class LocalPatch:
    """An axis-aligned rectangle of a planar local frame.

    The local frame has its origin at ``origin_xy`` (global map frame, metres) and its x axis at ``yaw_rad``
    (counter-clockwise from the global x axis); ``x_range_m`` and ``y_range_m`` bound the rectangle in it.
    """

    origin_xy: tuple[float, float]
    yaw_rad: float
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]

    @cached_property
    def _rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return np.array([[c, -s], [s, c]])

    @cached_property
    def _origin(self) -> np.ndarray:
        return np.asarray(self.origin_xy, dtype=np.float64)

    def to_local(self, xy_global: np.ndarray) -> np.ndarray:
        """Points (N, 2) from the global frame to the local frame."""
        return (np.asarray(xy_global, dtype=np.float64) - self._origin) @ self._rotation

    def to_global(self, xy_local: np.ndarray) -> np.ndarray:
        """Points (N, 2) from the local frame to the global frame."""
        return np.asarray(xy_local, dtype=np.float64) @ self._rotation.T + self._origin

    def box(self, margin_m: float = 0.0) -> shapely.Polygon:
        """The rectangle in the local frame, grown by ``margin_m`` on every side (shrunk if negative)."""
        (x0, x1), (y0, y1) = self.x_range_m, self.y_range_m
        return shapely.box(x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m)

    def global_polygon(self) -> shapely.Polygon:
        """The rectangle in the global frame (same vertex order as ``box()``, as the devkit's rotated patch)."""
        return shapely.transform(self.box(), self.to_global)


def ego_patch(ego2global: np.ndarray) -> LocalPatch:
    """The shards' patch: ``MAP_PATCH_X_M × MAP_PATCH_Y_M`` of the ego frame (ego translation and yaw only)."""
    x, y, yaw = ground_pose(ego2global)
    return LocalPatch((x, y), yaw, MAP_PATCH_X_M, MAP_PATCH_Y_M)


def vad_patch(lidar2global: np.ndarray, patch_size: tuple[float, float] = VAD_PATCH_SIZE_M) -> LocalPatch:
    """VAD's patch: ``patch_size`` = (height along lidar y, width along lidar x) m, centred at the LiDAR origin,
    rotated by the LiDAR yaw; the local frame is the lidar-yaw-aligned BEV frame (x right, y forward)."""
    x, y, yaw = ground_pose(lidar2global)
    height, width = patch_size
    return LocalPatch((x, y), yaw, (-width / 2.0, width / 2.0), (-height / 2.0, height / 2.0))


def bevplanner_patch(ego2global: np.ndarray) -> LocalPatch:
    """BEV-Planner's boundary patch: ``BEVPLANNER_MAP_PATCH_X_M × BEVPLANNER_MAP_PATCH_Y_M`` (60 m along the ego's
    forward axis × 30 m across) about the ego origin, in the ego frame (ego translation and yaw only)."""
    x, y, yaw = ground_pose(ego2global)
    return LocalPatch((x, y), yaw, BEVPLANNER_MAP_PATCH_X_M, BEVPLANNER_MAP_PATCH_Y_M)


@dataclass
class _Layer:
    """Geometries of one map layer (map-file order) in the global frame, with an STRtree over them."""

    geometries: np.ndarray
    tree: shapely.STRtree
    bounds: np.ndarray                   # (N, 4) of each geometry
    alone: np.ndarray                    # (N,) ``clipped_alone`` of each geometry, None until needed

    @classmethod
    def of(cls, geometries: list[shapely.Geometry]) -> "_Layer":
        array = np.array(geometries, dtype=object)
        return cls(array, shapely.STRtree(array), shapely.bounds(array).reshape(-1, 4),
                   np.full(len(array), None, dtype=object))

    def clipped(self, patch_polygons: np.ndarray,
                patches: Sequence[LocalPatch] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The non-empty intersections with each patch (``patch_polygons``: their rectangles in the global frame),
        in the global frame: (patch index, geometry index, clipped geometry) of each, by patch, then in map-file
        order. With ``patches``, a geometry strictly inside its patch is taken from ``clipped_alone``."""
        if not len(self.geometries):
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.empty(0, dtype=object)
        pairs = self.tree.query(patch_polygons, predicate="intersects")
        order = np.lexsort((pairs[1], pairs[0]))
        patch, index = pairs[0][order], pairs[1][order]
        inside = (strictly_inside(self.bounds[index], patch, patches) if patches is not None
                  else np.zeros(len(index), dtype=bool))
        clipped = np.empty(len(index), dtype=object)
        clipped[inside] = self.clipped_alone(index[inside])
        clipped[~inside] = shapely.intersection(self.geometries[index[~inside]], patch_polygons[patch[~inside]])
        keep = ~shapely.is_empty(clipped)
        return patch[keep], index[keep], clipped[keep]

    def clipped_alone(self, index: np.ndarray) -> np.ndarray:
        """Geometries ``index`` clipped to any polygon that holds them strictly inside, built once: GEOS's overlay
        then builds the result from the geometry's own edges only, so it does not depend on that polygon."""
        missing = [i for i in set(np.asarray(index).tolist()) if self.alone[i] is None]
        if missing:
            x0, y0, x1, y1 = self.bounds[missing].T
            self.alone[missing] = shapely.intersection(self.geometries[missing],
                                                       shapely.box(x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0))
        return self.alone[index]


def strictly_inside(bounds: np.ndarray, owner: np.ndarray, patches: Sequence[LocalPatch],
                    margin_m: float = 1e-3) -> np.ndarray:
    """Whether the bounding box ``bounds[i]`` (minx, miny, maxx, maxy, global) lies inside patch ``owner[i]``'s
    rectangle by more than ``margin_m`` (then so does the geometry it bounds; a cheap, conservative test)."""
    bounds = np.asarray(bounds, dtype=np.float64).reshape(-1, 4)
    if not len(bounds):
        return np.zeros(0, dtype=bool)
    owner = np.asarray(owner).tolist()
    x0, y0, x1, y1 = bounds.T
    corners = np.stack([np.c_[x0, y0], np.c_[x1, y0], np.c_[x0, y1], np.c_[x1, y1]], axis=1)      # (n, 4, 2)
    origin = np.array([patches[i].origin_xy for i in owner], dtype=np.float64)
    yaw = np.array([patches[i].yaw_rad for i in owner], dtype=np.float64)
    ranges = np.array([(*patches[i].x_range_m, *patches[i].y_range_m) for i in owner], dtype=np.float64)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    dx, dy = corners[..., 0] - origin[:, None, 0], corners[..., 1] - origin[:, None, 1]
    x, y = dx * c + dy * s, dy * c - dx * s
    return ((x > ranges[:, :1] + margin_m) & (x < ranges[:, 1:2] - margin_m)
            & (y > ranges[:, 2:3] + margin_m) & (y < ranges[:, 3:4] - margin_m)).all(axis=1)


def _line_parts(geometry: shapely.Geometry) -> tuple[list[shapely.LineString], int]:
    """The non-empty LineString parts of a geometry (flattening multi-parts and collections, in order), and the
    number of non-line parts (points, ...) left out."""
    if geometry.is_empty:
        return [], 0
    if geometry.geom_type == "LineString":
        return [geometry], 0
    if geometry.geom_type in ("MultiLineString", "GeometryCollection"):
        lines, dropped = [], 0
        for part in shapely.get_parts(geometry):
            part_lines, part_dropped = _line_parts(part)
            lines.extend(part_lines)
            dropped += part_dropped
        return lines, dropped
    return [], len(shapely.get_parts(geometry))


def _line_parts_many(geometries: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``_line_parts`` of each geometry at once: the LineString parts in order, the owner of each (``owner``
    of its geometry) and the number of non-line parts left out."""
    parts, part_of = shapely.get_parts(geometries, return_index=True)
    kind = shapely.get_type_id(parts)
    if np.isin(kind, (shapely.GeometryType.MULTILINESTRING, shapely.GeometryType.GEOMETRYCOLLECTION)).any():
        lines, owners, dropped = [], [], 0                # nested collections (GEOS gives none): one by one
        for geometry, i in zip(geometries, owner.tolist()):
            geometry_lines, geometry_dropped = _line_parts(geometry)
            lines += geometry_lines
            owners += [i] * len(geometry_lines)
            dropped += geometry_dropped
        return np.array(lines, dtype=object), np.array(owners, dtype=np.intp), dropped
    non_empty = ~shapely.is_empty(parts)
    line = (kind == shapely.GeometryType.LINESTRING) & non_empty
    return parts[line], owner[part_of[line]], int(np.count_nonzero(~line & non_empty))


def _oriented_rings(union: shapely.Geometry) -> list[shapely.LinearRing]:
    """Every exterior ring (clockwise) of the polygons of ``union``, then every interior ring (counter-clockwise)."""
    polygons = [p for p in shapely.get_parts(union) if p.geom_type == "Polygon" and not p.is_empty]
    exteriors = [p.exterior for p in polygons]
    interiors = [ring for p in polygons for ring in p.interiors]
    return ([shapely.reverse(r) if r.is_ccw else r for r in exteriors]
            + [r if r.is_ccw else shapely.reverse(r) for r in interiors])


class LocationMap:
    """The three vector-map classes of one location in the global frame, indexed for patch queries.

    Built once per location from a ``MapExpansion``. ``skipped`` counts the records left out at load (keys
    ``"<layer>.invalid_polygon"``, ``"<layer>.empty_polygon"``, ``"<layer>.degenerate_line"`` (one node),
    ``"<layer>.empty_line"``); ``dropped`` counts, over all queries so far, the non-line parts (points) of clipped
    geometries that were left out (keys ``"<class>.non_line_part"``).
    """

    def __init__(self, map_expansion: MapExpansion):
        self.path = map_expansion.path
        self.skipped: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self._dividers = [_Layer.of(self._lines(map_expansion, name)) for name in _LINE_LAYERS]
        self._crossings = _Layer.of(self._valid_polygons(map_expansion, _CROSSING_LAYER))
        self._boundary_sources = [_Layer.of(self._valid_polygons(map_expansion, name)) for name in _BOUNDARY_LAYERS]
        self._blocks: OrderedDict[tuple[int, int, int, int], _BoundaryBlock | None] = OrderedDict()
        self._crossing_unions: dict[bytes, shapely.Geometry] = {}
        from genad_data.convert.route_map import RouteMap      # (it builds on LocalPatch, defined here)
        #: the drivable area, intersections, lanes and route of the simulation-based planning score
        self.route = RouteMap(map_expansion)
        self.skipped.update(self.route.skipped)

    # ------------------------------------------------------------------------------------------------ loading

    def _lines(self, map_expansion: MapExpansion, layer: str) -> list[shapely.LineString]:
        """The lines of a line layer; lines without nodes (VAD skips them too) or with one node are counted."""
        lines = []
        for record in map_expansion.layer(layer):
            try:
                line = map_expansion.line(record["line_token"])
            except (GEOSException, ValueError):
                self.skipped[f"{layer}.degenerate_line"] += 1
                continue
            if line.is_empty:
                self.skipped[f"{layer}.empty_line"] += 1
                continue
            lines.append(line)
        return lines

    def _valid_polygons(self, map_expansion: MapExpansion, layer: str) -> list[shapely.Polygon]:
        """The valid polygons of a polygon layer; invalid or unbuildable ones (VAD's ``is_valid`` filter) and
        empty ones (no nodes) are counted in ``skipped``."""
        polygons = []
        for record in map_expansion.layer(layer):
            try:
                polygon = map_expansion.polygon(record["polygon_token"])
            except (GEOSException, ValueError):
                polygon = None
            if polygon is None or not polygon.is_valid:
                self.skipped[f"{layer}.invalid_polygon"] += 1
            elif polygon.is_empty:
                self.skipped[f"{layer}.empty_polygon"] += 1
            else:
                polygons.append(polygon)
        return polygons

    # ------------------------------------------------------------------------------------------------ queries

    def vectors(self, patch: LocalPatch) -> list[tuple[int, np.ndarray]]:
        """(class id, vertices (P, 2) in the patch's local frame, metres) of every element, in VAD's order:
        road dividers, lane dividers, crossings, boundaries."""
        classes, points = self._elements([patch])
        return [(cls, p) for cls, p in zip(classes[0], points[0])]

    def vectors_many(self, patches: Sequence[LocalPatch]) -> list[list[tuple[int, np.ndarray]]]:
        """``vectors`` of each patch (the same values), the map queried for all of them at once."""
        classes, points = self._elements(list(patches))
        return [[(cls, p) for cls, p in zip(c, ps)] for c, ps in zip(classes, points)]

    def map_columns(self, ego2global: np.ndarray, lidar2ego: np.ndarray) -> dict:
        """The shard columns of the vector map of a keyframe with ego pose ``ego2global`` (4x4, ego→global) and
        LiDAR calibration ``lidar2ego`` (4x4), each map vectorised on its own patch (metres):

        * ``map_class`` / ``map_points_m``: the training map, ``MAP_PATCH_X_M × MAP_PATCH_Y_M``, ego frame;
        * ``map_lidar_class`` / ``map_lidar_points_m``: VAD's evaluation patch (``vad_patch``), lidar
          ground-plane frame;
        * ``map_bevplanner_class`` / ``map_bevplanner_points_m``: BEV-Planner's patch (``bevplanner_patch``),
          ego frame.

        ``scene_map_columns`` gives the columns of many keyframes at once (the same values, faster).
        """
        return self.scene_map_columns([ego2global], [lidar2ego])[0]

    def scene_map_columns(self, ego2global_scene: Sequence[np.ndarray],
                          lidar2ego_scene: Sequence[np.ndarray], as_arrays: bool = False) -> list[dict]:
        """``map_columns(ego2global_scene[k], lidar2ego_scene[k])`` for every k, in order, the map queried for
        all the keyframes at once (any keyframes: the values of one do not depend on the others). ``as_arrays``:
        each element of the ``*_points_m`` columns is a float64 (P, 2) array (the same values; what
        ``genad_data.convert.shard_table`` builds a column from without Python floats)."""
        patches = []
        for ego2global, lidar2ego in zip(ego2global_scene, lidar2ego_scene, strict=True):
            ego2global = np.asarray(ego2global, dtype=np.float64)
            patches += [ego_patch(ego2global), vad_patch(ego2global @ np.asarray(lidar2ego, dtype=np.float64)),
                        bevplanner_patch(ego2global)]
        classes, points = self._elements(patches, as_lists=not as_arrays)
        n = len(_COLUMN_PREFIXES)
        return [{key: value for j, prefix in enumerate(_COLUMN_PREFIXES)
                 for key, value in ((f"{prefix}_class", classes[n * k + j]), (f"{prefix}_points_m", points[n * k + j]))}
                for k in range(len(patches) // n)]

    def _elements(self, patches: list[LocalPatch], as_lists: bool = False) -> tuple[list[list[int]], list[list]]:
        """Per patch: the class ids and the vertices (local frame; arrays, or nested lists if ``as_lists``) of
        its elements: road dividers, lane dividers, crossings, boundaries."""
        if not patches:
            return [], []
        polygons = global_polygons(patches)
        dividers = self._divider_points(patches, polygons)
        crossings = self._crossing_lines(patches, polygons)
        boundaries = self._boundary_lines(patches, polygons)
        lines = np.array([g for i in range(len(patches)) for g in crossings[i] + boundaries[i]], dtype=object)
        line_points = shapely.get_coordinates(lines)
        line_counts = shapely.get_num_coordinates(lines).tolist()
        blocks, counts, classes = [], [], []
        line, start = 0, 0
        for i, (divider_points, divider_counts) in enumerate(dividers):
            n_lines = len(crossings[i]) + len(boundaries[i])
            patch_counts = divider_counts + line_counts[line:line + n_lines]
            end = start + sum(patch_counts[len(divider_counts):])
            blocks += [divider_points, line_points[start:end]]
            counts.append(patch_counts)
            classes.append([DIVIDER] * len(divider_counts) + [PED_CROSSING] * len(crossings[i])
                           + [BOUNDARY] * len(boundaries[i]))
            line, start = line + n_lines, end
        points = np.concatenate(blocks)
        flat = points.tolist() if as_lists else points           # one conversion for all the vertices
        bounds = list(accumulate(n for patch_counts in counts for n in patch_counts))
        elements = [flat[a:b] for a, b in zip([0] + bounds[:-1], bounds)]
        ends = list(accumulate(len(patch_counts) for patch_counts in counts))
        return classes, [elements[a:b] for a, b in zip([0] + ends[:-1], ends)]

    def _divider_points(self, patches: list[LocalPatch], polygons: np.ndarray) -> list[tuple[np.ndarray, list[int]]]:
        """Per patch: the vertices (local frame, (P, 2), part after part) and the vertex counts of its road then
        lane divider parts (map-file order), clipped in the global frame."""
        owners, geometries = [], []
        for layer in self._dividers:
            owner, _, clipped = layer.clipped(polygons)
            owners.append(owner)
            geometries.append(clipped)
        owner, clipped = np.concatenate(owners), np.concatenate(geometries)
        order = np.argsort(owner, kind="stable")
        lines, line_owner, dropped = _line_parts_many(clipped[order], owner[order])
        self._count_dropped("divider", dropped)
        coordinates = shapely.get_coordinates(lines)
        counts = shapely.get_num_coordinates(lines)
        ends = np.cumsum(np.bincount(line_owner, weights=counts, minlength=len(patches)).astype(np.intp)).tolist()
        line_ends = np.cumsum(np.bincount(line_owner, minlength=len(patches))).tolist()
        counts = counts.tolist()
        out, start, line_start = [], 0, 0
        for patch, end, line_end in zip(patches, ends, line_ends):
            local = patch.to_local(coordinates[start:end]) if end > start else np.zeros((0, 2))  # one per patch
            out.append((local, counts[line_start:line_end]))
            start, line_start = end, line_end
        return out

    def _crossing_lines(self, patches: list[LocalPatch], polygons: np.ndarray) -> list[list[shapely.LineString]]:
        """Per patch: the crossing polylines (local frame) of the union of the crossings clipped to it (the union
        in the global frame; where every crossing lies strictly inside the patch, a union of those crossings alone,
        memoised by the set)."""
        owner, index, clipped = self._crossings.clipped(polygons, patches)
        parts, part_of = shapely.get_parts(clipped, return_index=True)
        keep = (shapely.get_type_id(parts) == shapely.GeometryType.POLYGON) & ~shapely.is_empty(parts)
        parts, part_of = parts[keep], part_of[keep]
        part_owner = owner[part_of]
        if not len(parts):
            return [[] for _ in patches]
        first = np.flatnonzero(np.r_[True, np.diff(part_owner) != 0])
        sizes = np.diff(np.r_[first, len(parts)])
        union_owner = part_owner[first]
        # the pieces of a patch whose crossings are all inside it are those crossings alone (``clipped_alone``)
        alone = np.isin(owner, owner[~strictly_inside(self._crossings.bounds[index], owner, patches)],
                        invert=True)[part_of]
        unions = np.empty(len(first), dtype=object)
        keys: list[bytes | None] = [None] * len(first)
        for u, (a, n) in enumerate(zip(first.tolist(), sizes.tolist())):
            if alone[a:a + n].all():
                keys[u] = index[part_of[a:a + n]].tobytes()
                unions[u] = self._crossing_unions.get(keys[u])
        todo = np.array([u for u in range(len(first)) if unions[u] is None], dtype=np.intp)
        if len(todo):
            rank = np.arange(len(parts)) - np.repeat(first, sizes)
            table = np.full((len(first), int(rank.max()) + 1), None, dtype=object)
            table[np.repeat(np.arange(len(first)), sizes), rank] = parts
            unions[todo] = shapely.union_all(table[todo], axis=1)
            for u in todo.tolist():
                if keys[u] is not None:
                    if len(self._crossing_unions) >= _CROSSING_UNIONS_KEPT:
                        self._crossing_unions.clear()
                    self._crossing_unions[keys[u]] = unions[u]
        unions = to_local_each(unions, union_owner, patches)
        boxes = _boxes([patches[i] for i in union_owner], +RING_MARGIN_M)
        return self._rings_to_lines(len(patches), unions, union_owner, boxes, "ped_crossing")

    def _rings_to_lines(self, n_patches: int, unions: np.ndarray, owner: np.ndarray, clip_boxes: np.ndarray,
                        name: str) -> list[list[shapely.LineString]]:
        """Per patch: the polylines (``_merged_line_parts``) of every oriented ring (``_oriented_rings``) of its
        union, clipped: ``unions[u]`` is the union of patch ``owner[u]`` in its local frame, ``clip_boxes[u]`` its
        box."""
        out: list[list[shapely.LineString]] = [[] for _ in range(n_patches)]
        rings, ring_union = _oriented_rings_many(unions)
        if not len(rings):
            return out
        # GEOS gives a line strictly inside the box back as it is (one edge, its own direction and start), less
        # repeated points: such rings (every crossing ring: the grown box holds the patch) are not clipped.
        coordinates, point_of = shapely.get_coordinates(rings, return_index=True)
        box_bounds = shapely.bounds(clip_boxes)[ring_union]
        low, high = box_bounds[point_of, :2], box_bounds[point_of, 2:]
        bad = ((coordinates <= low) | (coordinates >= high)).any(axis=1)
        bad[1:] |= (coordinates[1:] == coordinates[:-1]).all(axis=1) & (point_of[1:] == point_of[:-1])
        cut = np.bincount(point_of, weights=bad, minlength=len(rings)) > 0
        clipped = shapely.linestrings(coordinates, indices=point_of)
        if cut.any():
            clipped[cut] = shapely.intersection(rings[cut], clip_boxes[ring_union[cut]])
        is_line = shapely.get_type_id(clipped) == shapely.GeometryType.LINESTRING
        for i, geometry, line in zip(owner[ring_union].tolist(), clipped, is_line.tolist()):
            if line:
                out[i].append(geometry)
            else:
                parts, dropped = _merged_line_parts(geometry)
                out[i] += parts
                self._count_dropped(name, dropped)
        return out

    def _boundary_lines(self, patches: list[LocalPatch], polygons: np.ndarray) -> list[list[shapely.LineString]]:
        """Per patch: the boundary polylines (local frame), cut from the rings of its block's road ∪ lane union
        (``_BoundaryBlock``)."""
        out: list[list[shapely.LineString]] = [[] for _ in patches]
        by_block: dict[tuple[int, int, int, int], list[int]] = {}
        for i, bounds in enumerate(shapely.bounds(polygons).tolist()):
            by_block.setdefault(_block_key(bounds), []).append(i)
        for key, members in by_block.items():
            block = self._boundary_block(key)
            if block is None:
                continue
            lines, dropped = block.lines([patches[i] for i in members], polygons[members])
            self._count_dropped("boundary", dropped)
            for i, patch_lines in zip(members, lines):
                out[i] = patch_lines
        return out

    def _boundary_block(self, key: tuple[int, int, int, int]) -> "_BoundaryBlock | None":
        """The boundary rings of the road ∪ lane union over the block ``key`` (built once, the last
        ``_BOUNDARY_BLOCKS_KEPT`` kept); None where the block meets no polygon."""
        if key in self._blocks:
            self._blocks.move_to_end(key)
            return self._blocks[key]
        i, j, ni, nj = key
        square = shapely.box(i * BOUNDARY_CELL_M, j * BOUNDARY_CELL_M, (i + ni) * BOUNDARY_CELL_M,
                             (j + nj) * BOUNDARY_CELL_M)
        sources = [layer.geometries[np.sort(layer.tree.query(square, predicate="intersects"))]
                   for layer in self._boundary_sources if len(layer.geometries)]
        polygons = np.concatenate(sources) if sources else np.empty(0, dtype=object)
        block = _BoundaryBlock.of(_oriented_rings(shapely.unary_union(polygons))) if len(polygons) else None
        self._blocks[key] = block
        if len(self._blocks) > _BOUNDARY_BLOCKS_KEPT:
            self._blocks.popitem(last=False)
        return block

    def _count_dropped(self, class_name: str, count: int) -> None:
        if count:
            self.dropped[f"{class_name}.non_line_part"] += count


_COLUMN_PREFIXES = ("map", "map_lidar", "map_bevplanner")


def global_polygons(patches: Sequence[LocalPatch]) -> np.ndarray:
    """``patch.global_polygon()`` of each patch (the same coordinates: each box's 5 vertices through
    ``to_global``), built at once."""
    corners = np.stack([patch.to_global(_box_coordinates(patch)) for patch in patches])
    return shapely.polygons(corners)


def _box_coordinates(patch: LocalPatch, margin_m: float = 0.0) -> np.ndarray:
    """The vertices (5, 2) of ``patch.box(margin_m)``, in shapely's order (counter-clockwise from (x1, y0))."""
    (x0, x1), (y0, y1) = patch.x_range_m, patch.y_range_m
    x0, y0, x1, y1 = x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m
    return np.array([[x1, y0], [x1, y1], [x0, y1], [x0, y0], [x1, y0]], dtype=np.float64)


def _boxes(patches: list[LocalPatch], margin_m: float) -> np.ndarray:
    """``patch.box(margin_m)`` of each patch, built at once."""
    if not patches:
        return np.empty(0, dtype=object)
    ranges = np.array([(*p.x_range_m, *p.y_range_m) for p in patches], dtype=np.float64)
    return shapely.box(ranges[:, 0] - margin_m, ranges[:, 2] - margin_m, ranges[:, 1] + margin_m,
                       ranges[:, 3] + margin_m)


def to_local_each(geometries: np.ndarray, owner: np.ndarray, patches: Sequence[LocalPatch]) -> np.ndarray:
    """``shapely.transform(geometries[i], patches[owner[i]].to_local)`` for every i (``owner`` ascending), with one
    ``to_local`` per patch for all its geometries: numpy's matmul gives the same rows for any block of two or more
    rows, so this is the arithmetic of one ``shapely.transform`` per geometry (a single row takes another path:
    one-point geometries are transformed on their own)."""
    geometries = np.array(geometries, dtype=object, copy=True)
    coordinates = shapely.get_coordinates(geometries)
    if not len(coordinates):
        return geometries
    counts = shapely.get_num_coordinates(geometries)
    single = np.repeat(counts == 1, counts)
    ends = np.cumsum(np.bincount(np.asarray(owner, dtype=np.intp), weights=counts,
                                 minlength=len(patches)).astype(np.intp)).tolist()
    local = np.empty_like(coordinates)
    start = 0
    for patch, end in zip(patches, ends):
        if end > start:
            if single[start:end].any():
                for row in range(start, end):
                    if single[row]:
                        local[row:row + 1] = patch.to_local(coordinates[row:row + 1])
                rows = start + np.flatnonzero(~single[start:end])
                if len(rows):
                    local[rows] = patch.to_local(coordinates[rows])
            else:
                local[start:end] = patch.to_local(coordinates[start:end])
        start = end
    return shapely.set_coordinates(geometries, local)


def _oriented_rings_many(unions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_oriented_rings`` of each union, at once: the rings (in each union's order) and the union of each."""
    polygons, polygon_of = shapely.get_parts(unions, return_index=True)
    keep = (shapely.get_type_id(polygons) == shapely.GeometryType.POLYGON) & ~shapely.is_empty(polygons)
    polygons, polygon_of = polygons[keep], polygon_of[keep]
    exteriors = shapely.get_exterior_ring(polygons)
    ccw = shapely.is_ccw(exteriors)
    exteriors[ccw] = shapely.reverse(exteriors[ccw])
    n_holes = shapely.get_num_interior_rings(polygons)
    owner = np.repeat(np.arange(len(polygons)), n_holes)
    interiors = shapely.get_interior_ring(polygons[owner], np.arange(len(owner)) - np.repeat(
        np.cumsum(n_holes) - n_holes, n_holes))
    cw = ~shapely.is_ccw(interiors)
    interiors[cw] = shapely.reverse(interiors[cw])
    rings = np.concatenate([exteriors, interiors])
    union_of = np.concatenate([polygon_of, polygon_of[owner]])
    order = np.argsort(union_of, kind="stable")           # per union: its exteriors, then its interiors
    return rings[order], union_of[order]


def _block_key(bounds: Sequence[float]) -> tuple[int, int, int, int]:
    """The block of grid cells (``BOUNDARY_CELL_M``) whose union serves a patch with global ``bounds`` (minx,
    miny, maxx, maxy): (first column, first row, columns, rows), at least 2 × 2 cells from the cell of the
    lower-left corner, so that every patch no larger than a cell has one block and lies inside it."""
    x0, y0, x1, y1 = (float(v) / BOUNDARY_CELL_M for v in bounds)
    i, j = int(np.floor(x0)), int(np.floor(y0))
    return i, j, max(2, int(np.floor(x1)) - i + 1), max(2, int(np.floor(y1)) - j + 1)


def _merged_line_parts(clipped: shapely.Geometry) -> tuple[list[shapely.LineString], int]:
    """The line parts of a clipped ring, line-merged where there are several (VAD's rule), and the count of
    non-line parts dropped."""
    lines, dropped = _line_parts(clipped)
    if len(lines) > 1:
        lines, _ = _line_parts(shapely.line_merge(shapely.MultiLineString(lines)))
    return lines, dropped


@dataclass(frozen=True)
class _BoundaryBlock:
    """The oriented rings of a block's road ∪ lane union (global frame), cut into chunks of
    ``_BOUNDARY_CHUNK_SEGMENTS`` segments (consecutive chunks of a ring share a vertex) with an STRtree over them."""

    coordinates: np.ndarray     # (M, 2) the chunks' vertices, chunk after chunk
    offsets: np.ndarray         # (C + 1,) chunk c is coordinates[offsets[c]:offsets[c + 1]]
    ring: np.ndarray            # (C,) the ring of each chunk (rings in ``_oriented_rings`` order)
    tree: shapely.STRtree

    @classmethod
    def of(cls, rings: list[shapely.LinearRing]) -> "_BoundaryBlock":
        pieces, ring_of = [], []
        for r, ring in enumerate(rings):
            points = shapely.get_coordinates(ring)
            segments = len(points) - 1
            for a in range(0, segments, _BOUNDARY_CHUNK_SEGMENTS):
                pieces.append(points[a:min(a + _BOUNDARY_CHUNK_SEGMENTS, segments) + 1])
                ring_of.append(r)
        counts = np.array([len(p) for p in pieces], dtype=np.intp)
        coordinates = np.concatenate(pieces) if pieces else np.zeros((0, 2))
        chunks = shapely.linestrings(coordinates, indices=np.repeat(np.arange(len(pieces)), counts))
        return cls(coordinates, np.concatenate([[0], np.cumsum(counts)]), np.array(ring_of, dtype=np.intp),
                   shapely.STRtree(chunks))

    def lines(self, patches: list[LocalPatch], polygons: np.ndarray) -> tuple[list[list[shapely.LineString]], int]:
        """Per patch (lying inside the block; ``polygons`` their global rectangles): the parts of the rings inside
        the patch shrunk by RING_MARGIN_M, in the patch's local frame, line-merged per ring (VAD's boundary rule
        applied to the rings of the union clipped to the patch: the patch's own edges lie outside the shrunk box,
        so only the union's rings remain), and the number of non-line parts (points) left out."""
        out: list[list[shapely.LineString]] = [[] for _ in patches]
        pairs = self.tree.query(polygons)                 # chunks whose envelope meets the patch's
        if not pairs.shape[1]:
            return out, 0
        order = np.lexsort((pairs[1], pairs[0]))
        owner, chunk = pairs[0][order], pairs[1][order]
        counts = self.offsets[chunk + 1] - self.offsets[chunk]
        starts = np.repeat(self.offsets[chunk] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
        gather = starts + np.arange(counts.sum())
        coordinates = self.coordinates[gather]
        local = np.empty_like(coordinates)
        ends = np.cumsum(np.bincount(owner, weights=counts, minlength=len(patches)).astype(np.intp)).tolist()
        start = 0
        for patch, end in zip(patches, ends):          # the pairs are sorted by patch: one block of points each
            if end > start:
                local[start:end] = patch.to_local(coordinates[start:end])
            start = end
        lines = shapely.linestrings(local, indices=np.repeat(np.arange(len(chunk)), counts))
        # A chunk strictly inside its shrunk box is its own intersection with it (a chunk of a ring is simple);
        # the others are clipped.
        ranges = np.array([(*p.x_range_m, *p.y_range_m) for p in patches], dtype=np.float64)[owner]
        low, high = ranges[:, [0, 2]] + RING_MARGIN_M, ranges[:, [1, 3]] - RING_MARGIN_M
        chunk_of_point = np.repeat(np.arange(len(chunk)), counts)
        outside = ((local <= low[chunk_of_point]) | (local >= high[chunk_of_point])).any(axis=1)
        cut = np.bincount(chunk_of_point, weights=outside, minlength=len(chunk)) > 0
        clipped = lines.copy()
        clipped[cut] = shapely.intersection(lines[cut], _boxes([patches[i] for i in owner[cut]], -RING_MARGIN_M))
        parts, part_of = shapely.get_parts(clipped, return_index=True)
        kind = shapely.get_type_id(parts)
        is_line = (kind == shapely.GeometryType.LINESTRING) & ~shapely.is_empty(parts)
        dropped = int(np.count_nonzero(~is_line & ~shapely.is_empty(parts)))
        parts, part_of = parts[is_line], part_of[is_line]
        if not len(parts):
            return out, dropped
        # pieces of one ring (in one patch) that meet at a chunk joint or at the ring's start are merged
        group = np.concatenate([[0], np.cumsum((np.diff(owner[part_of]) != 0)
                                                | (np.diff(self.ring[chunk[part_of]]) != 0))])
        starts = np.flatnonzero(np.r_[True, np.diff(group) != 0])
        sizes = np.diff(np.r_[starts, len(parts)])
        merged = parts[starts]
        several = np.flatnonzero(sizes > 1)
        if len(several):
            members = np.isin(group, several)
            multi = shapely.multilinestrings(parts[members], indices=np.searchsorted(several, group[members]))
            merged[several] = shapely.line_merge(multi)
        lines, line_of = shapely.get_parts(merged, return_index=True)
        keep = (shapely.get_type_id(lines) == shapely.GeometryType.LINESTRING) & ~shapely.is_empty(lines)
        for i, line in zip(owner[part_of[starts[line_of[keep]]]].tolist(), lines[keep]):
            out[i].append(line)
        return out, dropped


def vad_patch_vectors(location_map: LocationMap, lidar2global: np.ndarray,
                      patch_size: tuple[float, float] = VAD_PATCH_SIZE_M) -> list[tuple[int, np.ndarray]]:
    """VAD's map vectors of a keyframe: (class id, raw vertices (P, 2)) in the lidar-yaw-aligned BEV frame
    (x right, y forward, metres) of the patch ``patch_size`` = (60, 30) m centred at the LiDAR origin.

    ``lidar2global`` is the 4x4 LIDAR_TOP → global pose (ego2global @ lidar2ego); only its translation and yaw
    are used, as VAD. Resample with ``resample_polyline`` to get VAD's 20-point vectors.
    """
    return location_map.vectors(vad_patch(lidar2global, patch_size))
