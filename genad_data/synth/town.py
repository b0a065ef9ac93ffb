"""A procedural town: roads, intersections, lanes, crossings, sidewalks and blocks, in the global frame.

INTERFACE NOTE (shared by traffic.py, render.py, lidar.py, map_expansion.py): the dataclasses below are the
contract. Fields may be added; existing fields keep their names and meaning.
All coordinates are in the global (map) frame: metres, x east, y north; yaw in radians CCW from +x.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from genad_data.synth.arcline import ArcPath


@dataclass(frozen=True)
class Lane:
    """A lane (on a road) or a lane connector (inside an intersection), in its driving direction.

    Attributes:
        token: the map-expansion token of the lane / lane_connector record.
        path: centreline as an arcline path (global frame).
        width_m: lane width.
        is_connector: True for lane connectors inside an intersection.
        intersection: index into ``Town.intersections`` for connectors, else None.
        turn: 'straight' | 'left' | 'right' (connectors; ordinary lanes are 'straight').
        incoming / outgoing: tokens of the lanes/connectors before / after this one.
        speed_limit_mps: speed limit.
        road: index into ``Town.roads`` for ordinary lanes, else None.
        lane_index: 0 = kerb-side (rightmost) lane of its direction, 1 = next one towards the centre ...
        ends_at_intersection: the lane ends at an intersection entry (a stop line lies at its end).
        crossings: (crosswalk index, s_start_m, s_end_m) for every crosswalk the centreline crosses,
            s measured along ``path``.
    """

    token: str
    path: ArcPath
    width_m: float
    is_connector: bool
    intersection: int | None
    turn: str
    incoming: tuple[str, ...]
    outgoing: tuple[str, ...]
    speed_limit_mps: float
    road: int | None
    lane_index: int
    ends_at_intersection: bool
    crossings: tuple[tuple[int, float, float], ...]
    stop_s_m: float | None = None
    """s along ``path`` of the stop line's near edge (where a car stops), for lanes ending at an intersection."""
    side_offset_m: float = 0.0
    """offset of the centreline to the right of its road's reference line (road lanes; 0 for connectors)."""


@dataclass(frozen=True)
class Road:
    """A two-way road between two intersections (or an intersection and the town edge).

    ``centerline`` (N, 2) runs from the start end to the end end; ``polygon`` is the carriageway
    (kerb to kerb, including any median); ``median`` is the raised median island or None.
    """

    centerline: np.ndarray
    polygon: shapely.Polygon
    lanes_forward: tuple[str, ...]
    lanes_backward: tuple[str, ...]
    median: shapely.Polygon | None
    curved: bool
    path: ArcPath | None = None
    """reference line (road centre) as an arcline path, from the start end to the end end."""
    half_width_m: float = 0.0
    lanes_per_direction: int = 1
    median_width_m: float = 0.0
    start_intersection: int | None = None
    end_intersection: int | None = None
    """index into ``Town.intersections`` at each end, None for a dead end at the canvas edge."""


@dataclass(frozen=True)
class Intersection:
    """An intersection: its drivable polygon, its arms (number of roads meeting) and its connectors."""

    center: np.ndarray
    polygon: shapely.Polygon
    num_arms: int
    connectors: tuple[str, ...]
    signalised: bool = False
    half_size_m: float = 0.0
    """the intersection is the square ``center`` ± ``half_size_m`` (axis-aligned); lanes end on its edges."""


@dataclass(frozen=True)
class Crosswalk:
    """A pedestrian crossing: its polygon and the walking axis (2, 2) from one kerb to the other."""

    polygon: shapely.Polygon
    axis: np.ndarray
    intersection: int | None


@dataclass(frozen=True)
class PedEdge:
    """An edge of the pedestrian network: a walkable polyline (N, 2) between nodes ``a`` and ``b``.

    ``crosswalk`` is the index into ``Town.crosswalks`` when the edge crosses a road, else None;
    ``width_m`` is the walkable width around the polyline.
    """

    a: int
    b: int
    polyline: np.ndarray
    crosswalk: int | None
    width_m: float


@dataclass(frozen=True)
class Marking:
    """A painted line: polyline (N, 2), style 'solid' | 'dashed' | 'double', colour 'white' | 'yellow'."""

    points: np.ndarray
    style: str
    color: str
    width_m: float


@dataclass(frozen=True)
class Block:
    """The land between roads, inside the sidewalks. ``kind``: building | carpark | construction | plaza | park."""

    polygon: shapely.Polygon
    kind: str


@dataclass(frozen=True)
class Building:
    """A static building: footprint polygon (global) and height in metres. Not annotated."""

    footprint: shapely.Polygon
    height_m: float


@dataclass(frozen=True)
class Town:
    """The whole static world of one location."""

    location: str
    canvas_edge_m: tuple[float, float]
    lanes: dict[str, Lane]
    roads: tuple[Road, ...]
    intersections: tuple[Intersection, ...]
    crosswalks: tuple[Crosswalk, ...]
    sidewalks: tuple[shapely.Polygon, ...]
    blocks: tuple[Block, ...]
    buildings: tuple[Building, ...]
    markings: tuple[Marking, ...]
    ped_nodes: np.ndarray
    ped_edges: tuple[PedEdge, ...]
    extras: dict = field(default_factory=dict)
    stop_lines: tuple[StopLine, ...] = ()
    seed: int = 0


@dataclass(frozen=True)
class StopLine:
    """A stop line across the incoming half of an intersection arm, just before its crosswalk.

    ``lanes``: tokens of the lanes that stop at it (their ``stop_s_m``); ``kind``: 'PED_CROSSING' or
    'TRAFFIC_LIGHT' (signalised intersections; ``light_pose`` is then the light's [x, y, yaw]).
    """

    polygon: shapely.Polygon
    intersection: int
    road: int
    crosswalk: int
    lanes: tuple[str, ...]
    kind: str
    light_pose: tuple[float, float, float] | None = None


# ----------------------------------------------------------------------------------------------------
# The builder. Layout: a 4 × 4 grid of axis-aligned intersections (irregular spacings), two grid corners
# replaced by quarter-circle roads, a few straight edges replaced by gentle double S-bends, some edges
# removed (T intersections), dead-end stubs from boundary intersections to the canvas edge.
# ----------------------------------------------------------------------------------------------------
import hashlib  # noqa: E402
import math  # noqa: E402

from shapely import ops as shapely_ops  # noqa: E402

from genad_data.frames import wrap_angle  # noqa: E402
from genad_data.synth.arcline import PathPiece  # noqa: E402

GRID_N = 4
SPACING_RANGE_M = (150.0, 190.0)
MARGIN_M = 75.0
LANE_WIDTH_M = 3.5
MEDIAN_WIDTH_M = 1.8
BOX_CLEARANCE_M = 4.0
CROSSWALK_GAP_M = 0.5
CROSSWALK_WIDTH_M = 4.0
STOP_LINE_GAP_M = 1.0
STOP_LINE_WIDTH_M = 0.5
SIDEWALK_WIDTH_M = 4.5
WALK_OFFSET_M = 1.75
WALK_WIDTH_M = 2.5
CORNER_RADIUS_M = 70.0
BUMP_RADIUS_M = 70.0
BUMP_ANGLE_RAD = 0.3
MEDIAN_END_GAP_M = 12.0
SPEED_ROAD_MPS = 13.9
SPEED_TURN_MPS = 8.0
_DIRS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # E, N, W, S (compass index 0..3)


def make_token(*key) -> str:
    """Deterministic 32-hex token of a descriptive key."""
    return hashlib.md5("/".join(str(k) for k in key).encode()).hexdigest()


def offset_path(path: ArcPath, left_m: float) -> ArcPath:
    """The concentric path ``left_m`` metres to the left of ``path`` (negative = right); arcs stay exact."""
    x, y, yaw = path.start_pose
    start = (x - left_m * math.sin(yaw), y + left_m * math.cos(yaw), yaw)
    pieces = []
    for p in path.pieces:
        if p.kind == "S":
            pieces.append(p)
        else:
            radius = p.radius_m - left_m if p.kind == "L" else p.radius_m + left_m
            pieces.append(PathPiece(p.kind, p.length_m * radius / p.radius_m, radius))
    return ArcPath(start, tuple(pieces))


def reverse_path(path: ArcPath) -> ArcPath:
    """The same curve driven the other way."""
    x, y, yaw = path.end_pose
    flip = {"S": "S", "L": "R", "R": "L"}
    pieces = tuple(PathPiece(flip[p.kind], p.length_m, p.radius_m) for p in reversed(path.pieces))
    return ArcPath((x, y, float(wrap_angle(yaw + math.pi))), pieces)


def band_polygon(path: ArcPath, right_m: float, left_m: float, s0: float = 0.0, s1: float | None = None,
                 step_m: float = 1.0) -> shapely.Polygon:
    """Polygon between the offsets ``right_m`` (to the right, as a left offset) and ``left_m`` of ``path`` over [s0, s1]."""
    s1 = path.length_m if s1 is None else s1
    s = np.linspace(s0, s1, max(int(math.ceil((s1 - s0) / step_m)) + 1, 2))
    poses = path.poses_at(s)
    normal = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], axis=1)
    left = poses[:, :2] + left_m * normal
    right = poses[:, :2] + right_m * normal
    return shapely.Polygon(np.concatenate([left, right[::-1]]))


def offset_points(path: ArcPath, left_m: float, step_m: float = 1.0, s0: float = 0.0, s1: float | None = None) -> np.ndarray:
    """Points (N, 2) of the offset curve ``left_m`` to the left of ``path`` over [s0, s1]."""
    s1 = path.length_m if s1 is None else s1
    s = np.linspace(s0, s1, max(int(math.ceil((s1 - s0) / step_m)) + 1, 2))
    poses = path.poses_at(s)
    return poses[:, :2] + left_m * np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], axis=1)


def lane_offset_m(lane_index: int, n_lanes: int, median_m: float) -> float:
    """Distance of lane ``lane_index`` (0 = kerb side) to the right of the road reference line."""
    return median_m / 2.0 + (n_lanes - lane_index - 0.5) * LANE_WIDTH_M


class _Builder:
    """Mutable state of one town build (see ``build_town``)."""

    def __init__(self, location: str, seed: int):
        self.location, self.seed = location, seed
        self.rng = np.random.default_rng(int(make_token(location, seed)[:8], 16))
        self.tok = lambda *key: make_token(location, seed, *key)

    # --- layout --------------------------------------------------------------------------------------
    def layout(self) -> None:
        """Grid positions, line configs, edges, corners, bumps, stubs."""
        rng = self.rng
        self.xs = MARGIN_M + np.concatenate([[0.0], np.cumsum(rng.uniform(*SPACING_RANGE_M, GRID_N - 1))])
        self.ys = MARGIN_M + np.concatenate([[0.0], np.cumsum(rng.uniform(*SPACING_RANGE_M, GRID_N - 1))])
        self.canvas = (float(self.xs[-1] + MARGIN_M), float(self.ys[-1] + MARGIN_M))
        last = GRID_N - 1
        # line configs (n lanes, median): outer lines 1+1; column 1 is 2+2 with median; row 1 has no median
        self.col_cfg = [(1, 0.0)] * GRID_N
        self.row_cfg = [(1, 0.0)] * GRID_N
        for k in range(1, last):
            n = int(rng.integers(1, 3))
            self.row_cfg[k] = (n, MEDIAN_WIDTH_M if (n == 2 and k != 1 and rng.random() < 0.5) else 0.0)
            n = int(rng.integers(1, 3))
            self.col_cfg[k] = (n, MEDIAN_WIDTH_M if n == 2 and rng.random() < 0.5 else 0.0)
        self.col_cfg[1] = (2, MEDIAN_WIDTH_M)
        corners = [(0, 0), (last, 0), (0, last), (last, last)]
        picked = rng.choice(4, size=2, replace=False)
        self.curved_corners = [corners[i] for i in sorted(picked)]
        self.nodes = [(i, j) for j in range(GRID_N) for i in range(GRID_N) if (i, j) not in self.curved_corners]
        self.node_index = {n: k for k, n in enumerate(self.nodes)}
        edges = []
        for (i, j) in self.nodes:
            for (di, dj) in ((1, 0), (0, 1)):
                if (i + di, j + dj) in self.node_index:
                    edges.append(((i, j), (i + di, j + dj)))
        self.edges = edges
        self._remove_edges()
        self._pick_bumps()
        self._add_stubs()

    def node_xy(self, node) -> np.ndarray:
        return np.array([self.xs[node[0]], self.ys[node[1]]])

    def arms_of(self, node) -> set[int]:
        """Compass directions of the grid edges, corner roads and stubs at ``node``."""
        arms = set()
        for a, b in self.edges:
            if node in (a, b):
                other = b if node == a else a
                arms.add(_direction_index(np.subtract(other, node)))
        for corner in self.curved_corners:
            for nb in _corner_neighbours(corner):
                if nb == node:
                    arms.add(_direction_index(np.subtract(corner, node)))
        for stub_node, d in getattr(self, "stubs", []):
            if stub_node == node:
                arms.add(d)
        return arms

    def _remove_edges(self) -> None:
        """Remove up to two interior edges (T intersections), keeping ≥ 3 arms at both ends."""
        last = GRID_N - 1
        candidates = [e for e in self.edges if all(0 < v < last for v in (*e[0], *e[1])) or
                      (e[0][0] == e[1][0] and 0 < e[0][0] < last) or (e[0][1] == e[1][1] and 0 < e[0][1] < last)]
        order = self.rng.permutation(len(candidates))
        removed = 0
        for k in order:
            e = candidates[k]
            if removed == 2:
                break
            self.edges.remove(e)
            if len(self.arms_of(e[0])) < 3 or len(self.arms_of(e[1])) < 3:
                self.edges.append(e)
            else:
                removed += 1
        self.edges.sort()

    def _pick_bumps(self) -> None:
        """Two straight edges on lines without median become double S-bends."""
        options = []
        for e in self.edges:
            (i0, j0), (i1, j1) = e
            cfg = self.row_cfg[j0] if j0 == j1 else self.col_cfg[i0]
            if cfg[1] == 0.0:
                options.append(e)
        order = self.rng.permutation(len(options))
        self.bumps = {options[k] for k in order[:2]}

    def _add_stubs(self) -> None:
        """Dead-end roads from boundary intersections straight out to the canvas edge."""
        last = GRID_N - 1
        self.stubs = []
        for node in self.nodes:
            i, j = node
            outward = [d for d, cond in ((0, i == last), (1, j == last), (2, i == 0), (3, j == 0)) if cond]
            if not outward:
                continue
            is_corner = len(outward) == 2
            if is_corner:
                self.stubs.append((node, outward[int(self.rng.integers(0, 2))]))
            elif self.rng.random() < 0.5 and len(self.arms_of(node)) == 3:
                self.stubs.append((node, outward[0]))
        # at least one stub per side with a boundary node, so the town reaches the canvas edge everywhere
        for side in range(4):
            if not any(d == side for _, d in self.stubs):
                side_nodes = [n for n in self.nodes if _on_side(n, side) and len(self.arms_of(n)) == 3
                              and all(s[0] != n for s in self.stubs)]
                if side_nodes:
                    self.stubs.append((side_nodes[len(side_nodes) // 2], side))

    # --- geometry of roads ---------------------------------------------------------------------------
    def line_cfg(self, node, direction: int) -> tuple[int, float]:
        """(lanes per direction, median width) of the grid line leaving ``node`` in ``direction``."""
        return self.row_cfg[node[1]] if direction in (0, 2) else self.col_cfg[node[0]]

    def half_size(self, node) -> float:
        """Half size of the square intersection box at ``node``."""
        widths = [self.line_cfg(node, d)[0] * LANE_WIDTH_M + self.line_cfg(node, d)[1] / 2 for d in self.arms_of(node)]
        return max(widths) + BOX_CLEARANCE_M

    def build_roads(self) -> None:
        """Road reference paths with their end nodes: grid edges, corner curves, stubs."""
        self.road_specs = []  # (path, start_node|None, end_node|None, start_dir, end_dir, cfg, curved)
        for a, b in self.edges:
            d = _direction_index(np.subtract(b, a))
            cfg = self.line_cfg(a, d)
            ha, hb = self.half_size(a), self.half_size(b)
            start = self.node_xy(a) + ha * _DIRS[d]
            length = float(np.linalg.norm(self.node_xy(b) - self.node_xy(a))) - ha - hb
            yaw = math.atan2(_DIRS[d][1], _DIRS[d][0])
            pieces = _bump_pieces(length) if (a, b) in self.bumps else (PathPiece("S", length),)
            path = ArcPath((float(start[0]), float(start[1]), yaw), pieces)
            self.road_specs.append((path, a, b, d, (d + 2) % 4, cfg, (a, b) in self.bumps))
        for corner in self.curved_corners:
            self.road_specs.append(self._corner_road(corner))
        for node, d in self.stubs:
            h = self.half_size(node)
            start = self.node_xy(node) + h * _DIRS[d]
            edge = {0: self.canvas[0] - start[0], 1: self.canvas[1] - start[1], 2: start[0], 3: start[1]}[d]
            yaw = math.atan2(_DIRS[d][1], _DIRS[d][0])
            path = ArcPath((float(start[0]), float(start[1]), yaw), (PathPiece("S", float(edge)),))
            self.road_specs.append((path, node, None, d, None, self.line_cfg(node, d), False))

    def _corner_road(self, corner):
        """Quarter-circle road replacing a grid corner: from its x-neighbour to its y-neighbour."""
        p_node, q_node = _corner_neighbours(corner)
        d_out = _direction_index(np.subtract(corner, p_node))  # leaving P towards the corner
        d_in = _direction_index(np.subtract(q_node, corner))  # heading when arriving at Q
        hp, hq = self.half_size(p_node), self.half_size(q_node)
        corner_xy = np.array([self.xs[corner[0]], self.ys[corner[1]]])
        a1 = float(np.linalg.norm(corner_xy - self.node_xy(p_node))) - hp - CORNER_RADIUS_M
        a2 = float(np.linalg.norm(self.node_xy(q_node) - corner_xy)) - hq - CORNER_RADIUS_M
        cross = _DIRS[d_out][0] * _DIRS[d_in][1] - _DIRS[d_out][1] * _DIRS[d_in][0]
        kind = "L" if cross > 0 else "R"
        start = self.node_xy(p_node) + hp * _DIRS[d_out]
        yaw = math.atan2(_DIRS[d_out][1], _DIRS[d_out][0])
        pieces = (PathPiece("S", a1), PathPiece(kind, CORNER_RADIUS_M * math.pi / 2, CORNER_RADIUS_M), PathPiece("S", a2))
        path = ArcPath((float(start[0]), float(start[1]), yaw), pieces)
        return path, p_node, q_node, d_out, (d_in + 2) % 4, self.line_cfg(p_node, d_out), True


def _direction_index(delta) -> int:
    """Compass index (0 E, 1 N, 2 W, 3 S) of an axis-aligned grid step."""
    dx, dy = float(np.sign(delta[0])), float(np.sign(delta[1]))
    return {(1.0, 0.0): 0, (0.0, 1.0): 1, (-1.0, 0.0): 2, (0.0, -1.0): 3}[(dx, dy)]


def _corner_neighbours(corner) -> tuple[tuple[int, int], tuple[int, int]]:
    """(x-neighbour, y-neighbour) of a grid corner."""
    i, j = corner
    return (i + (1 if i == 0 else -1), j), (i, j + (1 if j == 0 else -1))


def _on_side(node, side: int) -> bool:
    last = GRID_N - 1
    return {0: node[0] == last, 1: node[1] == last, 2: node[0] == 0, 3: node[1] == 0}[side]


def _bump_pieces(length: float) -> tuple[PathPiece, ...]:
    """Straight, two opposite S-bends (L R R L, gentle), straight: returns to the same line."""
    arc = BUMP_RADIUS_M * BUMP_ANGLE_RAD
    along = 4 * BUMP_RADIUS_M * math.sin(BUMP_ANGLE_RAD)
    straight = (length - along) / 2
    r = BUMP_RADIUS_M
    return (PathPiece("S", straight), PathPiece("L", arc, r), PathPiece("R", arc, r), PathPiece("R", arc, r),
            PathPiece("L", arc, r), PathPiece("S", straight))


class _TownAssembler(_Builder):
    """Turns the layout into the Town dataclasses."""

    def assemble(self) -> Town:
        self.layout()
        self.build_roads()
        self.lanes: dict[str, dict] = {}
        self._make_roads()
        self._make_crosswalks_and_stop_lines()
        self._make_intersections()
        self._link_and_cross()
        drivable = shapely.union_all([r.polygon for r in self.roads] + [i.polygon for i in self.intersections])
        sidewalks, blocks = self._sidewalks_and_blocks(drivable)
        buildings = self._buildings(blocks)
        ped_nodes, ped_edges = self._ped_network(drivable)
        lanes = {t: Lane(**d) for t, d in self.lanes.items()}
        return Town(location=self.location, canvas_edge_m=self.canvas, lanes=lanes, roads=tuple(self.roads),
                    intersections=tuple(self.intersections), crosswalks=tuple(self.crosswalks),
                    sidewalks=tuple(sidewalks), blocks=tuple(blocks), buildings=tuple(buildings),
                    markings=tuple(self.markings), ped_nodes=ped_nodes, ped_edges=tuple(ped_edges),
                    extras={"drivable": drivable}, stop_lines=tuple(self.stop_lines), seed=self.seed)

    # --- roads and their lanes -----------------------------------------------------------------------
    def _make_roads(self) -> None:
        self.roads, self.markings = [], []
        self.arm_road: dict[tuple[int, int], tuple[int, bool]] = {}  # (node idx, dir) -> (road idx, road starts here)
        for r, (path, a, b, d_a, d_b, (n, median), curved) in enumerate(self.road_specs):
            ia = self.node_index[a]
            ib = self.node_index[b] if b is not None else None
            self.arm_road[(ia, d_a)] = (r, True)
            if ib is not None:
                self.arm_road[(ib, d_b)] = (r, False)
            half = n * LANE_WIDTH_M + median / 2
            back = reverse_path(path)
            fwd = tuple(self._add_lane(path, r, k, n, median, "fwd", ib is not None) for k in range(n))
            bwd = tuple(self._add_lane(back, r, k, n, median, "bwd", True) for k in range(n))
            med_poly = None
            if median > 0:
                med_poly = band_polygon(path, -median / 2, median / 2, MEDIAN_END_GAP_M, path.length_m - MEDIAN_END_GAP_M)
            self.roads.append(Road(centerline=path.polyline(1.0)[:, :2], polygon=band_polygon(path, -half, half),
                                   lanes_forward=fwd, lanes_backward=bwd, median=med_poly, curved=curved, path=path,
                                   half_width_m=half, lanes_per_direction=n, median_width_m=median,
                                   start_intersection=ia, end_intersection=ib))
            self._road_markings(path, n, median, half)

    def _add_lane(self, ref: ArcPath, road: int, k: int, n: int, median: float, way: str, ends_at_node: bool) -> str:
        offset = lane_offset_m(k, n, median)
        token = self.tok("lane", road, way, k)
        path = offset_path(ref, -offset)
        self.lanes[token] = dict(token=token, path=path, width_m=LANE_WIDTH_M, is_connector=False, intersection=None,
                                 turn="straight", incoming=(), outgoing=(), speed_limit_mps=SPEED_ROAD_MPS, road=road,
                                 lane_index=k, ends_at_intersection=ends_at_node, crossings=(),
                                 stop_s_m=None, side_offset_m=offset)
        return token

    def _road_markings(self, path: ArcPath, n: int, median: float, half: float) -> None:
        self.markings.append(Marking(offset_points(path, 0.0), "double", "yellow", 0.3))
        for side in (-1.0, 1.0):
            self.markings.append(Marking(offset_points(path, side * (half - 0.3)), "solid", "white", 0.15))
            if n == 2:
                self.markings.append(Marking(offset_points(path, side * (median / 2 + LANE_WIDTH_M)), "dashed", "white", 0.15))

    # --- crosswalks, stop lines ----------------------------------------------------------------------
    def _make_crosswalks_and_stop_lines(self) -> None:
        """Per intersection arm: a crosswalk just outside the box and a stop line before it (incoming half)."""
        self.crosswalks, self.stop_lines, self.arm_crosswalk = [], [], {}
        signalised = {k for k, n in enumerate(self.nodes) if len(self.arms_of(n)) == 4 and self.rng.random() < 0.4}
        self.signalised = signalised
        for (ni, d), (r, starts) in sorted(self.arm_road.items()):
            road = self.roads[r]
            h = self.half_size(self.nodes[ni])
            # arm frame: origin at the node centre, u along the arm (outward), v to its left
            u = _DIRS[d]
            v = np.array([-u[1], u[0]])
            c = np.array([self.xs[self.nodes[ni][0]], self.ys[self.nodes[ni][1]]])
            half = road.half_width_m
            s0, s1 = h + CROSSWALK_GAP_M, h + CROSSWALK_GAP_M + CROSSWALK_WIDTH_M
            poly = shapely.Polygon([c + s0 * u - half * v, c + s1 * u - half * v, c + s1 * u + half * v, c + s0 * u + half * v])
            mid = (s0 + s1) / 2
            axis = np.array([c + mid * u - half * v, c + mid * u + half * v])
            cw = len(self.crosswalks)
            self.crosswalks.append(Crosswalk(polygon=poly, axis=axis, intersection=ni))
            self.arm_crosswalk[(ni, d)] = cw
            # incoming lanes drive towards the node: along -u, their right is +v... the incoming half is +v side
            t0 = s1 + STOP_LINE_GAP_M
            t1 = t0 + STOP_LINE_WIDTH_M
            inner = road.median_width_m / 2
            stop = shapely.Polygon([c + t0 * u + inner * v, c + t1 * u + inner * v, c + t1 * u + half * v, c + t0 * u + half * v])
            incoming = road.lanes_forward if not starts else road.lanes_backward
            for tok in incoming:
                lane = self.lanes[tok]
                lane["stop_s_m"] = lane["path"].length_m - (t1 - h)
            kind = "TRAFFIC_LIGHT" if ni in signalised else "PED_CROSSING"
            light = None
            if kind == "TRAFFIC_LIGHT":
                p = c + (h - 1.0) * u - (half + 1.0) * v  # far-side right corner, facing the incoming traffic
                light = (float(p[0]), float(p[1]), float(math.atan2(u[1], u[0])))
            self.stop_lines.append(StopLine(polygon=stop, intersection=ni, road=r, crosswalk=cw, lanes=incoming,
                                            kind=kind, light_pose=light))
            self.markings.append(Marking(np.array([c + (t0 + t1) / 2 * u + inner * v, c + (t0 + t1) / 2 * u + half * v]),
                                         "solid", "white", STOP_LINE_WIDTH_M))

    # --- intersections and connectors ----------------------------------------------------------------
    def _make_intersections(self) -> None:
        self.intersections = []
        for ni, node in enumerate(self.nodes):
            h = self.half_size(node)
            c = self.node_xy(node)
            arms = sorted(self.arms_of(node))
            connectors = []
            for a in arms:
                for b in arms:
                    turn = {0: "straight", 1: "left", 3: "right"}.get((b - (a + 2)) % 4)
                    if turn is not None:
                        connectors.extend(self._connectors(ni, a, b, turn, h))
            self.intersections.append(Intersection(center=c, polygon=shapely.box(c[0] - h, c[1] - h, c[0] + h, c[1] + h),
                                                   num_arms=len(arms), connectors=tuple(connectors),
                                                   signalised=ni in self.signalised, half_size_m=h))

    def _arm_lanes(self, ni: int, d: int, entering: bool) -> tuple[str, ...]:
        """Lanes of the road on arm ``d`` of node ``ni`` that enter (or leave) the intersection."""
        r, starts = self.arm_road[(ni, d)]
        road = self.roads[r]
        return road.lanes_backward if starts == entering else road.lanes_forward

    def _connectors(self, ni: int, a: int, b: int, turn: str, h: float) -> list[str]:
        """Connectors from the lanes entering via arm ``a`` to those leaving via arm ``b``."""
        ins, outs = self._arm_lanes(ni, a, True), self._arm_lanes(ni, b, False)
        if turn == "straight":
            pairs = [(ins[k], outs[k]) for k in range(min(len(ins), len(outs)))]
        elif turn == "right":
            pairs = [(ins[0], outs[0])]
        else:
            pairs = [(ins[-1], outs[-1])]
        tokens = []
        for tin, tout in pairs:
            lin, lout = self.lanes[tin], self.lanes[tout]
            path = _connector_path(lin["path"].end_pose, lin["side_offset_m"], lout["side_offset_m"], h, turn)
            if path is None:
                continue
            token = self.tok("connector", ni, tin, tout)
            self.lanes[token] = dict(token=token, path=path, width_m=LANE_WIDTH_M, is_connector=True, intersection=ni,
                                     turn=turn, incoming=(tin,), outgoing=(tout,),
                                     speed_limit_mps=SPEED_ROAD_MPS if turn == "straight" else SPEED_TURN_MPS,
                                     road=None, lane_index=0, ends_at_intersection=False, crossings=(),
                                     stop_s_m=None, side_offset_m=0.0)
            lin["outgoing"] = lin["outgoing"] + (token,)
            lout["incoming"] = lout["incoming"] + (token,)
            tokens.append(token)
        return tokens

    def _link_and_cross(self) -> None:
        """Crosswalk s-ranges on every lane's centreline."""
        tree = shapely.STRtree([c.polygon for c in self.crosswalks])
        for lane in self.lanes.values():
            path = lane["path"]
            line_pts = path.polyline(0.5)[:, :2]
            line = shapely.LineString(line_pts)
            hits = []
            for ci in tree.query(line, predicate="intersects"):
                inter = line.intersection(self.crosswalks[ci].polygon)
                for g in getattr(inter, "geoms", [inter]):
                    if g.is_empty or g.length < 1e-6:
                        continue
                    coords = np.asarray(g.coords)
                    s = sorted(line.project(shapely.Point(p)) for p in (coords[0], coords[-1]))
                    hits.append((int(ci), float(s[0]), float(s[1])))
            lane["crossings"] = tuple(sorted(hits, key=lambda x: x[1]))

    # --- sidewalks, blocks, buildings ----------------------------------------------------------------
    def _canvas_box(self) -> shapely.Polygon:
        return shapely.box(0.0, 0.0, self.canvas[0], self.canvas[1])

    def _sidewalks_and_blocks(self, drivable) -> tuple[list[shapely.Polygon], list[Block]]:
        grown = drivable.buffer(SIDEWALK_WIDTH_M, join_style="mitre", quad_segs=4)
        sidewalk = grown.difference(drivable).intersection(self._canvas_box())
        sidewalks = [g for g in getattr(sidewalk, "geoms", [sidewalk]) if isinstance(g, shapely.Polygon) and g.area > 1.0]
        land = self._canvas_box().difference(grown)
        polys = [g for g in getattr(land, "geoms", [land]) if isinstance(g, shapely.Polygon) and g.area > 200.0]
        polys.sort(key=lambda p: (round(p.centroid.y, 3), round(p.centroid.x, 3)))
        kinds = ["building"] * len(polys)
        order = list(self.rng.permutation(len(polys)))
        for kind in ("carpark", "construction", "plaza", "park"):
            if order:
                kinds[order.pop()] = kind
        return sidewalks, [Block(polygon=p, kind=k) for p, k in zip(polys, kinds)]

    def _buildings(self, blocks: list[Block]) -> list[Building]:
        """Lots of 20–40 m on building blocks, set back 1.5 m from the sidewalk, 2 m gaps, heights 6–40 m."""
        out = []
        for block in blocks:
            if block.kind != "building":
                continue
            inner = block.polygon.buffer(-1.5, join_style="mitre")
            if inner.is_empty:
                continue
            x0, y0, x1, y1 = inner.bounds
            xs = _cuts(x0, x1, self.rng)
            ys = _cuts(y0, y1, self.rng)
            cells = [shapely.box(xa + 1.0, ya + 1.0, xb - 1.0, yb - 1.0) for xa, xb in zip(xs, xs[1:]) for ya, yb in zip(ys, ys[1:])]
            for cell in cells:
                foot = cell.intersection(inner)
                if isinstance(foot, shapely.Polygon) and foot.area > 80.0:
                    out.append(Building(footprint=foot, height_m=float(self.rng.uniform(6.0, 40.0))))
        return out

    # --- pedestrian network --------------------------------------------------------------------------
    def _ped_network(self, drivable) -> tuple[np.ndarray, list[PedEdge]]:
        """Walk lines 1.75 m outside the kerb, split at crosswalk ends; crosswalk edges across roads."""
        ends = []
        for cw in self.crosswalks:
            a, b = cw.axis
            v = (b - a) / np.linalg.norm(b - a)
            ends.append((a - WALK_OFFSET_M * v, b + WALK_OFFSET_M * v))
        nodes = [p for pair in ends for p in pair]
        walk = drivable.buffer(WALK_OFFSET_M, join_style="mitre")
        rings = [walk.exterior] + list(walk.interiors) if isinstance(walk, shapely.Polygon) else \
            [r for g in walk.geoms for r in [g.exterior, *g.interiors]]
        inner_box = self._canvas_box().buffer(-0.5)
        edges: list[PedEdge] = []
        for ring in rings:
            pieces = shapely.LineString(ring.coords).intersection(inner_box)
            for piece in getattr(pieces, "geoms", [pieces]):
                if isinstance(piece, shapely.LineString) and piece.length > 1.0:
                    self._split_walk(piece, nodes, edges)
        for ci, (a, b) in enumerate(ends):
            edges.append(PedEdge(a=2 * ci, b=2 * ci + 1, polyline=np.array([a, b]), crosswalk=ci, width_m=CROSSWALK_WIDTH_M))
        return np.asarray(nodes), edges

    def _split_walk(self, line: shapely.LineString, nodes: list, edges: list[PedEdge]) -> None:
        """Split a walk line at the nodes lying on it (adding end nodes for open lines) into PedEdges."""
        closed = line.is_ring
        pts = np.asarray(nodes)
        dist = shapely.distance(shapely.points(pts), line) if len(pts) else np.zeros(0)
        on = [(float(line.project(shapely.Point(pts[k]))), k) for k in np.flatnonzero(dist < 0.05)]
        if not closed:
            for s in (0.0, line.length):
                p = np.asarray(line.interpolate(s).coords[0])
                nodes.append(p)
                on.append((s, len(nodes) - 1))
        if not on:
            nodes.append(np.asarray(line.coords[0]))
            on.append((0.0, len(nodes) - 1))
        on.sort()
        spans = list(zip(on, on[1:]))
        if closed:
            spans.append((on[-1], (on[0][0] + line.length, on[0][1])))
        for (sa, ka), (sb, kb) in spans:
            if sb - sa < 1e-3:
                continue
            sub = _substring(line, sa, sb, closed)
            edges.append(PedEdge(a=int(ka), b=int(kb), polyline=sub, crosswalk=None, width_m=WALK_WIDTH_M))


def _substring(line: shapely.LineString, s0: float, s1: float, closed: bool) -> np.ndarray:
    """Points (N, 2) of ``line`` between arc lengths s0 < s1 (wrapping around for closed lines)."""
    if closed and s1 > line.length:
        a = np.asarray(shapely_ops.substring(line, s0, line.length).coords)
        b = np.asarray(shapely_ops.substring(line, 0.0, s1 - line.length).coords)
        return np.concatenate([a, b[1:]])
    return np.asarray(shapely_ops.substring(line, s0, s1).coords)


def _cuts(lo: float, hi: float, rng: np.random.Generator) -> list[float]:
    """Cut positions from lo to hi with random 20–40 m spacing."""
    cuts = [lo]
    while hi - cuts[-1] > 45.0:
        cuts.append(cuts[-1] + float(rng.uniform(20.0, 40.0)))
    cuts.append(hi)
    return cuts


def _connector_path(entry: tuple[float, float, float], o_in: float, o_out: float, h: float, turn: str) -> ArcPath | None:
    """Connector from an entry pose on the box edge (lane ``o_in`` right of its road centre) to the exit lane.

    Local frame: heading +x, entry at (-h, -o_in). Straight exits at (h, -o_out); left turns exit at
    (o_out, h) heading +y; right turns exit at (-o_out, -h) heading -y. Turns are straight + quarter circle + straight.
    """
    if turn == "straight":
        if abs(o_in - o_out) > 1e-9:
            return None
        return ArcPath(entry, (PathPiece("S", 2 * h),))
    if turn == "left":
        a1, a2 = h + o_out, h + o_in
        kind = "L"
    else:
        a1, a2 = h - o_out, h - o_in
        kind = "R"
    r = min(a1, a2)
    pieces = [PathPiece("S", a1 - r), PathPiece(kind, r * math.pi / 2, r), PathPiece("S", a2 - r)]
    return ArcPath(entry, tuple(p for p in pieces if p.length_m > 1e-9))


def build_town(location: str, seed: int) -> Town:
    """The procedural town of ``location`` for ``seed`` (deterministic); global frame, metres, radians."""
    return _TownAssembler(location, seed).assemble()
