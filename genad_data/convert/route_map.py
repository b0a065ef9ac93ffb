"""The map a simulation-based planning score needs (PDMS, docs/pdms.md), per keyframe, in the ego frame.

NAVSIM's PDM Score tracks a plan in a non-reactive simulation and checks it against the drivable area, the lanes
(the "multiple lanes" rule of at-fault collisions), intersections (time to collision) and a route centreline
(progress). nuScenes has no route; everything else comes from the map expansion. Per keyframe, on the patch
``PDMS_PATCH_X_M × PDMS_PATCH_Y_M`` of the ego frame (x forward, y left, metres; located by the ego pose's
global (x, y) and yaw, like the other maps of the shards):

* ``pdms_drivable_wkb``: the drivable area, the union of the ``DRIVABLE_LAYERS`` polygons (``drivable_area``,
  ``road_segment``, ``lane``, ``lane_connector``, ``carpark_area``: every surface a car may drive on; NAVSIM's
  roadblocks ∪ intersections ∪ car parks), clipped to the patch, as WKB (the GeoParquet encoding; read with
  ``shapely.from_wkb``);
* ``pdms_intersection_wkb``: the union of the ``road_segment`` polygons with ``is_intersection``, clipped;
* ``pdms_lane_wkb`` / ``pdms_lane_is_connector`` / ``pdms_lane_on_route``: every ``lane`` and ``lane_connector``
  polygon that meets the patch, clipped, one WKB each, simplified by ``LANE_SIMPLIFY_M`` (2 cm; they only decide
  whether a footprint spans several lanes or leaves the route's lanes), whether it is a connector, and whether it
  is one of the route's lanes;
* ``pdms_route_m``: the route centreline, a polyline every ``ROUTE_RESOLUTION_M`` from ``ROUTE_BEHIND_M``
  behind to ``ROUTE_AHEAD_M`` ahead of the ego's projection on it (fewer where the lanes end), empty where the
  ego is on no lane.

**The route** (nuScenes has none, so it is derived from the log): the lanes the logged ego path follows, from
the keyframe to the end of its scene (each logged pose is placed on the lane or connector that contains it and
whose centreline heading is within ``ROUTE_MAX_HEADING_RAD`` of the ego's, nearest centreline first); lanes
between two consecutive ones found through the lane graph (``connectivity``, shortest path); before the first
one and after the last one the lane graph is followed through the successor (predecessor) whose heading turns
least, until the route reaches ``ROUTE_BEHIND_M`` / ``ROUTE_AHEAD_M``. Centrelines are the ``arcline_path_3``
records discretised by ``genad_data.nuscenes.arcline``.

``RouteMap.scene_columns`` gives the columns of a scene's keyframes at once (the values of ``columns`` per
keyframe, bit for bit): the logged poses are placed on the lanes once per scene, the unions of the polygons met by
a patch are memoised by that set of polygons (neighbouring keyframes mostly meet the same ones), chained route
centrelines by their lanes, and the patches are clipped together.
"""
from __future__ import annotations

from collections import Counter, OrderedDict, deque
from dataclasses import dataclass
from typing import Final, Sequence

import numpy as np
import shapely
from shapely.errors import GEOSException

from genad_data.convert.vector_map import LocalPatch, global_polygons, strictly_inside, to_local_each
from genad_data.frames import ground_pose, wrap_angle
from genad_data.nuscenes.arcline import discretize_lane
from genad_data.nuscenes.map_expansion import MapExpansion
from genad_data.shards.schema import PDMS_PATCH_X_M, PDMS_PATCH_Y_M

DRIVABLE_LAYERS: Final[tuple[str, ...]] = ("drivable_area", "road_segment", "lane", "lane_connector", "carpark_area")
LANE_SIMPLIFY_M: Final[float] = 0.02
ROUTE_RESOLUTION_M: Final[float] = 1.0
ROUTE_BEHIND_M: Final[float] = 20.0
ROUTE_AHEAD_M: Final[float] = 120.0
ROUTE_MAX_HEADING_RAD: Final[float] = np.pi / 3
#: Lanes searched between two lanes of the logged path.
_MAX_GAP_LANES = 4
#: Unions kept per layer group (``_UnionCache``) and poses kept by the ``lane_at`` memo.
_UNION_CACHE_SIZE = 16
_LANE_MEMO_SIZE = 1 << 16
_CHAIN_MEMO_SIZE = 256


@dataclass(frozen=True)
class _Lane:
    token: str
    polygon: shapely.Polygon
    centreline: np.ndarray      # (N, 3) x, y, yaw (global)
    is_connector: bool


class RouteMap:
    """One location's drivable area, intersections and lane graph, indexed for per-keyframe patches."""

    def __init__(self, map_expansion: MapExpansion):
        self.path = map_expansion.path
        #: records left out at load: "pdms.<layer>.invalid_polygon" (invalid, empty or unbuildable polygons),
        #: "pdms.<layer>.no_centreline" (a lane without arcline records)
        self.skipped: Counter[str] = Counter()
        drivable = []
        for layer in DRIVABLE_LAYERS:
            for record in map_expansion.data.get(layer, []):
                tokens = record.get("polygon_tokens") or [record.get("polygon_token")]
                drivable += [g for g in (self._polygon(map_expansion, layer, t) for t in tokens) if g is not None]
        self._drivable = np.array(drivable, dtype=object)
        self._drivable_tree = shapely.STRtree(self._drivable)
        segments = map_expansion.data.get("road_segment", [])
        crossings = [self._polygon(map_expansion, "road_segment", r.get("polygon_token"))
                     for r in segments if r.get("is_intersection")]
        self._intersections = np.array([g for g in crossings if g is not None], dtype=object)
        self._intersection_tree = shapely.STRtree(self._intersections)
        arclines = map_expansion.data.get("arcline_path_3", {})
        connectivity = map_expansion.data.get("connectivity", {})
        lanes = []
        for layer, is_connector in (("lane", False), ("lane_connector", True)):
            for record in map_expansion.data.get(layer, []):
                records = arclines.get(record["token"], [])
                polygon = self._polygon(map_expansion, layer, record.get("polygon_token"), count=False)
                if polygon is None:
                    continue
                if not records:
                    self.skipped[f"pdms.{layer}.no_centreline"] += 1
                    continue
                lanes.append(_Lane(record["token"], polygon, discretize_lane(records, ROUTE_RESOLUTION_M),
                                   is_connector))
        self._lanes = lanes
        self._index = {lane.token: i for i, lane in enumerate(lanes)}
        self._lane_polygons = np.array([lane.polygon for lane in lanes], dtype=object)
        self._lane_tree = shapely.STRtree(self._lane_polygons)
        self._lane_connector = np.array([lane.is_connector for lane in lanes], dtype=bool)
        self._lane_bounds = shapely.bounds(self._lane_polygons).reshape(-1, 4)
        self._lane_alone = np.full(len(lanes), None, dtype=object)
        self._drivable_unions = _UnionCache(self._drivable)
        self._intersection_unions = _UnionCache(self._intersections)
        self._lane_memo: dict[tuple[float, float, float], int | None] = {}
        self._chains: dict[tuple[int, ...], _Chain] = {}
        self._outgoing = [[self._index[t] for t in connectivity.get(lane.token, {}).get("outgoing", [])
                           if t in self._index] for lane in lanes]
        self._incoming = [[] for _ in lanes]
        for i, successors in enumerate(self._outgoing):
            for j in successors:
                self._incoming[j].append(i)

    def _polygon(self, map_expansion: MapExpansion, layer: str, token: str | None,
                 count: bool = True) -> shapely.Polygon | None:
        """The valid, non-empty polygon of a token, or None (counted in ``skipped`` unless ``count`` is False:
        a record read twice is counted once)."""
        try:
            polygon = map_expansion.polygon(token) if token else None
        except (GEOSException, ValueError):
            polygon = None
        if polygon is None or not polygon.is_valid or polygon.is_empty:
            if count:
                self.skipped[f"pdms.{layer}.invalid_polygon"] += 1
            return None
        return polygon

    # ------------------------------------------------------------------------------------------------ columns

    def columns(self, ego2global_scene: Sequence[np.ndarray], k: int) -> dict:
        """The ``pdms_*`` columns of keyframe ``k`` of a scene whose keyframe ego poses (4x4, ego→global) are
        ``ego2global_scene`` (all of them, in time order: the route follows the logged path to the scene's end).

        ``scene_columns`` gives every keyframe's columns at once (the same values, faster: the scene's poses are
        placed on the lanes once, and the map is clipped for all the keyframes together)."""
        poses = np.array([ground_pose(m) for m in ego2global_scene[k:]])
        return self._columns_many(poses, [self._lane_at_memo(*p) for p in poses], [0])[0]

    def scene_columns(self, ego2global_scene: Sequence[np.ndarray],
                      keyframes: Sequence[int] | None = None, as_arrays: bool = False) -> list[dict]:
        """``columns(ego2global_scene, k)`` for each ``k`` of ``keyframes`` (default: every keyframe of the scene),
        in that order. ``as_arrays``: ``pdms_route_m`` as a float64 (N, 2) array (the same values; what
        ``genad_data.convert.shard_table`` builds a column from without Python floats)."""
        poses = np.array([ground_pose(m) for m in ego2global_scene]).reshape(-1, 3)
        found = [self._lane_at_memo(*p) for p in poses]
        return self._columns_many(poses, found, range(len(poses)) if keyframes is None else keyframes, as_arrays)

    def _columns_many(self, poses: np.ndarray, found: list[int | None], keyframes: Sequence[int],
                      as_arrays: bool = False) -> list[dict]:
        """The columns of each of ``keyframes`` (indices into ``poses``: x, y, yaw of a scene's keyframes in time
        order; ``found``: the lane of each, ``lane_at``); ``as_arrays`` as in ``scene_columns``."""
        keyframes = list(keyframes)
        if not keyframes:
            return []
        patches = [LocalPatch((float(poses[k, 0]), float(poses[k, 1])), float(poses[k, 2]), PDMS_PATCH_X_M,
                              PDMS_PATCH_Y_M) for k in keyframes]
        areas = global_polygons(patches)
        drivable = self._clipped_unions(self._drivable_unions, self._drivable_tree, areas, patches)
        intersections = self._clipped_unions(self._intersection_unions, self._intersection_tree, areas, patches)
        lanes = self._clipped_lanes(areas, patches)
        out = []
        for j, k in enumerate(keyframes):
            lane_wkb, lane_connector, kept = lanes[j]
            route, route_lanes = self._route(poses[k:], found[k:])
            out.append({"pdms_drivable_wkb": drivable[j], "pdms_intersection_wkb": intersections[j],
                        "pdms_lane_wkb": lane_wkb, "pdms_lane_is_connector": lane_connector,
                        "pdms_lane_on_route": [i in route_lanes for i in kept],
                        "pdms_route_m": _route_value(patches[j], route, as_arrays)})
        return out

    def _clipped_lanes(self, areas: np.ndarray,
                       patches: list[LocalPatch]) -> list[tuple[list[bytes], list[bool], list[int]]]:
        """Per patch (``areas``: their global rectangles): WKB (local frame, simplified), is-connector and index of
        every lane meeting it, clipped to it, in index order; lanes whose clipped, simplified polygon is empty are
        left out."""
        out: list[tuple[list[bytes], list[bool], list[int]]] = [([], [], []) for _ in patches]
        if not self._lanes:
            return out
        pairs = self._lane_tree.query(areas, predicate="intersects")
        order = np.lexsort((pairs[1], pairs[0]))
        owner, lanes = pairs[0][order], pairs[1][order]
        if not len(lanes):
            return out
        clipped = np.empty(len(lanes), dtype=object)
        inside = strictly_inside(self._lane_bounds[lanes], owner, patches)
        clipped[inside] = self._lane_clipped_alone(lanes[inside])
        clipped[~inside] = shapely.intersection(self._lane_polygons[lanes[~inside]], areas[owner[~inside]])
        local = shapely.simplify(to_local_each(clipped, owner, patches), LANE_SIMPLIFY_M, preserve_topology=True)
        keep = ~shapely.is_empty(local)
        owner, lanes, wkb = owner[keep], lanes[keep], shapely.to_wkb(local[keep])
        connector = self._lane_connector[lanes].tolist()
        ends = np.cumsum(np.bincount(owner, minlength=len(patches))).tolist()
        lanes, wkb = lanes.tolist(), wkb.tolist()
        for j, (a, b) in enumerate(zip([0] + ends[:-1], ends)):
            out[j] = (wkb[a:b], connector[a:b], lanes[a:b])
        return out

    def _lane_clipped_alone(self, lanes: np.ndarray) -> np.ndarray:
        """A lane polygon clipped to any area that holds it strictly inside (the lane, as GEOS's overlay rebuilds it:
        its own edges are the only ones in the result, so the result does not depend on the area), built once."""
        missing = [i for i in set(lanes.tolist()) if self._lane_alone[i] is None]
        if missing:
            x0, y0, x1, y1 = self._lane_bounds[missing].T
            self._lane_alone[missing] = shapely.intersection(self._lane_polygons[missing],
                                                             shapely.box(x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0))
        return self._lane_alone[lanes]

    @staticmethod
    def _clipped_unions(unions: "_UnionCache", tree: shapely.STRtree, areas: np.ndarray,
                        patches: list[LocalPatch]) -> list[bytes]:
        """Per patch (``areas``: their global rectangles): the WKB of the union of the geometries meeting it (whole;
        the union is memoised by that set), clipped to it, in its local frame."""
        empty = shapely.to_wkb(shapely.MultiPolygon())
        out = [empty] * len(patches)
        if not len(unions.geometries):
            return out
        pairs = tree.query(areas, predicate="intersects")
        order = np.lexsort((pairs[1], pairs[0]))
        owner, index = pairs[0][order], pairs[1][order]
        ends = np.cumsum(np.bincount(owner, minlength=len(patches))).tolist()
        met = [j for j, (a, b) in enumerate(zip([0] + ends[:-1], ends)) if b > a]
        if not met:
            return out
        union = np.array([unions.union(index[(ends[j - 1] if j else 0):ends[j]]) for j in met], dtype=object)
        met_owner = np.array(met, dtype=np.intp)
        clipped = shapely.intersection(union, areas[met_owner])
        local = to_local_each(clipped, np.arange(len(met)), [patches[j] for j in met])
        for j, wkb in zip(met, shapely.to_wkb(local).tolist()):
            out[j] = wkb
        return out

    # ------------------------------------------------------------------------------------------------ route

    def _lane_at_memo(self, x: float, y: float, yaw: float) -> int | None:
        """``lane_at``, memoised by pose (a scene's poses are placed once, not once per keyframe)."""
        key = (x, y, yaw)
        if key not in self._lane_memo:
            if len(self._lane_memo) >= _LANE_MEMO_SIZE:
                self._lane_memo.clear()
            self._lane_memo[key] = self.lane_at(x, y, yaw)
        return self._lane_memo[key]

    def lane_at(self, x: float, y: float, yaw: float) -> int | None:
        """The lane (index) containing the point whose centreline heading is within ROUTE_MAX_HEADING_RAD of
        ``yaw``, nearest centreline first; None if there is none."""
        if not self._lanes:
            return None
        best, best_d = None, np.inf
        for i in self._lane_tree.query(shapely.Point(x, y), predicate="intersects"):
            c = self._lanes[i].centreline
            d2 = (c[:, 0] - x) ** 2 + (c[:, 1] - y) ** 2
            j = int(np.argmin(d2))
            if abs(wrap_angle(c[j, 2] - yaw)) <= ROUTE_MAX_HEADING_RAD and d2[j] < best_d:
                best, best_d = int(i), float(d2[j])
        return best

    def _path_between(self, a: int, b: int) -> list[int] | None:
        """The lanes strictly between ``a`` and ``b`` on a shortest path of the lane graph (≤ _MAX_GAP_LANES)."""
        queue, previous = deque([(a, 0)]), {a: -1}
        while queue:
            node, depth = queue.popleft()
            if node == b:
                path = []
                while previous[node] != a:
                    node = previous[node]
                    path.append(node)
                return path[::-1]
            if depth > _MAX_GAP_LANES:
                continue
            for n in self._outgoing[node]:
                if n not in previous:
                    previous[n] = node
                    queue.append((n, depth + 1))
        return None

    def _straightest(self, candidates: list[int], heading: float, at_start: bool, used: set[int]) -> int | None:
        options = [c for c in candidates if c not in used]
        if not options:
            return None
        end = 0 if at_start else -1
        return min(options, key=lambda c: abs(wrap_angle(self._lanes[c].centreline[end, 2] - heading)))

    def _route(self, poses: np.ndarray, found: list[int | None] | None = None) -> tuple[np.ndarray, set[int]]:
        """(N, 2) route centreline (global) around the first of ``poses`` (x, y, yaw on the map) and the route's
        lanes (indices); empty if the ego is on no lane. ``found``: the lane of each pose (``lane_at``), if known."""
        if found is None:
            found = [self.lane_at(*p) for p in poses]
        if found[0] is None:
            return np.zeros((0, 2)), set()
        sequence = [found[0]]
        for lane in found[1:]:
            if lane is None or lane == sequence[-1] or lane in sequence:
                continue
            if lane not in self._outgoing[sequence[-1]]:
                between = self._path_between(sequence[-1], lane)
                if between is None:
                    break              # the log leaves the lane graph: the route ends where it was followed
                sequence += [b for b in between if b not in sequence]
            sequence.append(lane)
        used = set(sequence)
        chain = self._chain(sequence)
        s_ego = chain.arc_position(poses[0, :2])
        while chain.length - s_ego < ROUTE_AHEAD_M:
            nxt = self._straightest(self._outgoing[sequence[-1]], self._lanes[sequence[-1]].centreline[-1, 2],
                                    True, used)
            if nxt is None:
                break
            sequence.append(nxt)
            used.add(nxt)
            chain = self._chain(sequence)
        while s_ego < ROUTE_BEHIND_M:
            prev = self._straightest(self._incoming[sequence[0]], self._lanes[sequence[0]].centreline[0, 2],
                                     False, used)
            if prev is None:
                break
            sequence.insert(0, prev)
            used.add(prev)
            chain = self._chain(sequence)
            s_ego = chain.arc_position(poses[0, :2])
        return chain.window(s_ego - ROUTE_BEHIND_M, s_ego + ROUTE_AHEAD_M), set(sequence)

    def _chain(self, sequence: list[int]) -> "_Chain":
        """The centrelines of ``sequence`` chained (``_points``), memoised by sequence (the keyframes of a scene
        mostly share their route)."""
        key = tuple(sequence)
        chain = self._chains.get(key)
        if chain is None:
            if len(self._chains) >= _CHAIN_MEMO_SIZE:
                self._chains.clear()
            chain = self._chains[key] = _Chain(self._points(sequence))
        return chain

    def _points(self, sequence: list[int]) -> np.ndarray:
        """The centrelines of ``sequence`` chained (x, y), repeated joints dropped."""
        pts = np.concatenate([self._lanes[i].centreline[:, :2] for i in sequence])
        keep = np.r_[True, np.any(np.abs(np.diff(pts, axis=0)) > 1e-6, axis=1)]
        return pts[keep]


def _route_value(patch: LocalPatch, route: np.ndarray, as_array: bool) -> np.ndarray | list:
    """The route (global (N, 2)) in the patch's local frame: a (N, 2) array, or nested lists."""
    if not len(route):
        return np.zeros((0, 2)) if as_array else []
    local = patch.to_local(route)
    return local if as_array else local.tolist()


class _Chain:
    """A route polyline (global, metres) and what the route asks of it: its length (``_length``), the arc position
    of a point (the nearest point's, GEOS's ``line_locate_point``) and windows sampled along it
    (``_ArcLengths.window``)."""

    def __init__(self, points: np.ndarray):
        self.points = points
        self.length = _length(points)
        self._line = shapely.LineString(points) if len(points) > 1 else None
        self._arc = _ArcLengths(points) if len(points) > 1 else None

    def arc_position(self, xy: np.ndarray) -> float:
        if self._line is None:
            return 0.0
        return float(shapely.line_locate_point(self._line, shapely.Point(*xy)))

    def window(self, s0: float, s1: float) -> np.ndarray:
        if self._arc is None:
            return np.zeros((0, 2))
        return self._arc.window(s0, s1)


def _length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def interpolate_points(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The points (M, 2) at arc lengths ``s`` (M,) along the polyline ``points`` (N ≥ 2, 2): the values of
    ``shapely.line_interpolate_point(LineString(points), s)``, computed at once for all ``s`` instead of walking the
    line once per point (``_ArcLengths``)."""
    return _ArcLengths(points).at(np.asarray(s, dtype=np.float64))


class _ArcLengths:
    """A polyline (N ≥ 2, 2) with its segment lengths summed as GEOS sums them (``LineString.length``,
    ``LengthIndexedLine``): sqrt(dx² + dy²) per segment, added in order."""

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64)
        self.delta = self.points[1:] - self.points[:-1]
        self.segment = np.sqrt(self.delta[:, 0] * self.delta[:, 0] + self.delta[:, 1] * self.delta[:, 1])
        self.end = np.cumsum(self.segment)                # sequential sums (np.cumsum adds in order)
        self.start = np.concatenate([[0.0], self.end[:-1]])
        self.length = float(self.end[-1])

    def window(self, s0: float, s1: float) -> np.ndarray:
        """The polyline between arc lengths s0 and s1 (clipped to the line), sampled every ROUTE_RESOLUTION_M, ends
        included."""
        s0, s1 = max(s0, 0.0), min(s1, self.length)
        n = max(int(np.ceil((s1 - s0) / ROUTE_RESOLUTION_M)) + 1, 2)
        return self.at(np.linspace(s0, s1, n))

    def at(self, s: np.ndarray) -> np.ndarray:
        """GEOS's ``LengthIndexedLine.extractPoint`` at each of ``s``: a negative ``s`` counts from the end; the
        first segment whose end lies beyond ``s``; ``p0 + (p1 - p0) * fraction``, the end points themselves at
        fractions ≤ 0 and ≥ 1; beyond the line's ends, its end points."""
        points, last = self.points, len(self.segment) - 1
        s = np.where(s < 0.0, self.length + s, s)
        i = np.minimum(np.searchsorted(self.end, s, side="right"), last)
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = (s - self.start[i]) / self.segment[i]
            out = self.delta[i] * frac[:, None] + points[i]
        low, high = frac <= 0.0, frac >= 1.0
        if low.any():
            out[low] = points[i[low]]
        if high.any():
            out[high] = points[i[high] + 1]
        out[s >= self.length] = points[-1]
        out[s <= 0.0] = points[0]
        return out


class _UnionCache:
    """Unions of subsets of ``geometries`` (given by sorted indices), the most recent ``_UNION_CACHE_SIZE`` kept:
    neighbouring keyframes mostly meet the same polygons, and a union depends only on its inputs."""

    def __init__(self, geometries: np.ndarray):
        self.geometries = geometries
        self._unions: OrderedDict[bytes, shapely.Geometry] = OrderedDict()

    def union(self, index: np.ndarray) -> shapely.Geometry:
        key = np.asarray(index, dtype=np.int64).tobytes()
        union = self._unions.get(key)
        if union is None:
            union = shapely.unary_union(self.geometries[index])
            self._unions[key] = union
            if len(self._unions) > _UNION_CACHE_SIZE:
                self._unions.popitem(last=False)
        else:
            self._unions.move_to_end(key)
        return union
