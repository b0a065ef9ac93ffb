"""Pedestrians on the pedestrian network: walking sidewalks, waiting at and crossing crosswalks.

A walker moves along an edge of ``Town.ped_edges`` (``s_m`` from the edge start when ``forward``, from its
end otherwise) at a lateral offset to the right of its walking direction, tapered to zero near the nodes.
Walkers keep personal space (they stop while another walker is close in front; of two facing each other
the one with the larger id yields) and only step onto a crosswalk when no vehicle is on it or too close to
stop comfortably before it. Units: metres, seconds; global frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from genad_data.synth.catalog import COMFORT_DECEL_MPS2
from genad_data.synth.town import PedEdge, Town

PERSONAL_SPACE_M = 1.0
#: Walkers pass each other side by side when their paths are at least this far apart laterally (m).
LATERAL_CLEARANCE_M = 0.78
TAPER_M = 1.0
#: Where a walker waits before stepping onto a crosswalk: this far back from the node, off the crossing's path.
WAIT_BACK_M = 2.0
#: A walker lets a vehicle go first when it could not stop this far before the crosswalk (a vehicle already
#: waiting at the crosswalk therefore gets its turn once the crosswalk is clear).
YIELD_MARGIN_M = 3.0
#: Relative weight of a crosswalk among the edges a walker can take at a node (sidewalks weigh 1).
CROSSING_PREFERENCE = 0.4


@dataclass
class Walker:
    """A pedestrian (or animal, stroller, wheelchair ...) on the pedestrian network."""

    id: int
    category: str
    size_wlh_m: tuple[float, float, float]
    edge: int
    forward: bool
    s_m: float
    speed_mps: float
    offset_m: float
    v_mps: float = 0.0
    heading_rad: float = 0.0
    xy: np.ndarray | None = None
    waiting: bool = False
    alive: bool = True
    next_edge: int | None = None     # the edge chosen for after the next node
    granted: bool = False            # may step onto ``next_edge`` (a crosswalk) without checking again


class EdgeGeometry:
    """Arc-length parametrisation of one pedestrian edge polyline."""

    def __init__(self, edge: PedEdge):
        pts = np.asarray(edge.polyline, dtype=np.float64)
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        keep = seg_len > 1e-9
        self.points = np.vstack([pts[:1], pts[1:][keep]])
        self.seg = seg[keep]
        self.seg_len = seg_len[keep]
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length_m = float(self.cum[-1])

    def at(self, s_m: float, forward: bool, offset_m: float) -> tuple[np.ndarray, float]:
        """Position (2,) and walking heading at distance ``s_m`` walked from the start of the walk."""
        s_geom = s_m if forward else self.length_m - s_m
        s_geom = min(max(s_geom, 0.0), self.length_m)
        i = min(int(np.searchsorted(self.cum, s_geom, side="right")) - 1, len(self.seg) - 1)
        d = self.seg[i] / self.seg_len[i]
        p = self.points[i] + d * (s_geom - self.cum[i])
        if not forward:
            d = -d
        taper = min(1.0, s_m / TAPER_M, (self.length_m - s_m) / TAPER_M)
        right = np.array([d[1], -d[0]])
        return p + right * offset_m * max(taper, 0.0), math.atan2(d[1], d[0])


class Walkers:
    """All walkers of a scene."""

    def __init__(self, town: Town):
        self.town = town
        self.geoms = [EdgeGeometry(e) for e in town.ped_edges]
        self.walkers: list[Walker] = []
        self.node_edges: dict[int, list[int]] = {}
        for i, e in enumerate(town.ped_edges):
            self.node_edges.setdefault(e.a, []).append(i)
            self.node_edges.setdefault(e.b, []).append(i)
        self._crosswalk_zones = [cw.polygon.buffer(1.0) for cw in town.crosswalks]

    def place(self, walker: Walker) -> None:
        walker.xy, walker.heading_rad = self.geoms[walker.edge].at(walker.s_m, walker.forward, walker.offset_m)
        self.walkers.append(walker)

    def busy_crosswalks(self) -> dict[int, list[tuple[float, float]]]:
        """Crosswalk index → positions (global, m) of the walkers on it."""
        busy: dict[int, list[tuple[float, float]]] = {}
        for w in self.walkers:
            cw = self.town.ped_edges[w.edge].crosswalk
            if cw is not None and not w.waiting:
                busy.setdefault(cw, []).append((float(w.xy[0]), float(w.xy[1])))
        return busy

    def step(self, dt_s: float, rng: np.random.Generator, crosswalk_blocked) -> None:
        """Advance all walkers; ``crosswalk_blocked(cw) -> bool`` says whether traffic forbids stepping on."""
        if not self.walkers:
            return
        xy = np.array([w.xy for w in self.walkers])
        head = np.array([[math.cos(w.heading_rad), math.sin(w.heading_rad)] for w in self.walkers])
        speed = np.array([w.speed_mps for w in self.walkers])
        ids = np.array([w.id for w in self.walkers])
        diff = xy[None, :, :] - xy[:, None, :]                     # [i, j] = xy_j - xy_i
        along = np.einsum("ijk,ik->ij", diff, head)                # j's distance ahead of i
        across = np.abs(np.einsum("ijk,ik->ij", diff, head[:, ::-1] * [1.0, -1.0]))
        # Where i would be after this step, and how close that is to j.
        reach = np.linalg.norm(diff - (head * (speed * dt_s)[:, None])[:, None, :], axis=2)
        ahead = along > 0.05
        in_path = ahead & (across < LATERAL_CLEARANCE_M) & (reach < PERSONAL_SPACE_M)
        np.fill_diagonal(in_path, False)
        mutual = in_path & in_path.T
        blocked_by = in_path & (~mutual | (ids[:, None] > ids[None, :]))
        # Walkers on a crosswalk always get off the road: walkers waiting to cross stand aside for them.
        crossing = np.array([self.town.ped_edges[w.edge].crosswalk is not None for w in self.walkers])
        waiting = np.array([w.waiting for w in self.walkers])
        blocked_by &= ~(crossing[:, None] & waiting[None, :])
        blocked = blocked_by.any(axis=1)
        for k, w in enumerate(self.walkers):
            if blocked[k]:
                w.v_mps = 0.0
                continue
            before = (w.edge, w.forward, w.s_m, w.next_edge, w.granted, w.waiting, w.xy, w.heading_rad)
            self._advance(w, dt_s, rng, crosswalk_blocked)
            xy[k] = w.xy
            if self._overlaps_any(k, xy):  # a last guard: never step into someone else's footprint
                (w.edge, w.forward, w.s_m, w.next_edge, w.granted, w.waiting, w.xy, w.heading_rad) = before
                w.v_mps = 0.0
                xy[k] = w.xy

    def _overlaps_any(self, k: int, xy: np.ndarray) -> bool:
        me = self.walkers[k]
        near = np.flatnonzero(np.linalg.norm(xy - xy[k], axis=1) < 1.6)
        return any(j != k and footprints_overlap(me.xy, me.size_wlh_m, me.heading_rad, self.walkers[j].xy,
                                                 self.walkers[j].size_wlh_m, self.walkers[j].heading_rad)
                   for j in near)

    def _advance(self, w: Walker, dt_s: float, rng, crosswalk_blocked) -> None:
        """Walk on; pick the next edge ``WAIT_BACK_M`` before the node and wait there while a crosswalk is blocked."""
        geom = self.geoms[w.edge]
        edge = self.town.ped_edges[w.edge]
        node = edge.b if w.forward else edge.a
        decision_s = max(geom.length_m - WAIT_BACK_M, 0.0)
        w.s_m += w.speed_mps * dt_s
        w.v_mps = w.speed_mps
        if w.s_m >= decision_s and w.next_edge is None:
            w.next_edge = self._choose_next(w, node, rng)
            w.granted = False
        nxt = w.next_edge
        if nxt is not None and w.s_m >= decision_s and not w.granted:
            cw = self.town.ped_edges[nxt].crosswalk
            if cw is not None and crosswalk_blocked(cw):
                w.s_m, w.v_mps, w.waiting = decision_s, 0.0, True
            else:
                w.granted, w.waiting = True, False
        if w.s_m >= geom.length_m:
            if nxt is None:  # a dead end: stand still
                w.s_m, w.v_mps = geom.length_m, 0.0
            else:
                w.s_m -= geom.length_m
                w.edge, w.forward = nxt, self.town.ped_edges[nxt].a == node
                w.next_edge, w.granted = None, False
        w.xy, w.heading_rad = self.geoms[w.edge].at(w.s_m, w.forward, w.offset_m)

    def _choose_next(self, w: Walker, node: int, rng) -> int | None:
        """A random next edge at ``node`` (no U-turn unless it is a dead end); crossings are chosen less often."""
        options = [e for e in self.node_edges.get(node, []) if e != w.edge]
        if not options:
            return w.edge if self.node_edges.get(node) else None
        weights = np.array([CROSSING_PREFERENCE if self.town.ped_edges[e].crosswalk is not None else 1.0
                            for e in options])
        return options[int(rng.choice(len(options), p=weights / weights.sum()))]


def vehicle_blocks_crosswalk(crosswalk_zone: shapely.Polygon, crosswalk_index: int, vehicles,
                             vehicle_polygons) -> bool:
    """Whether a walker must not step on the crosswalk: a vehicle is on it or cannot stop before it."""
    for veh, poly in zip(vehicles, vehicle_polygons):
        if poly.intersects(crosswalk_zone):
            return True
        if veh.waiting_for is not None and crosswalk_index in _exit_crossings(veh, veh.waiting_for):
            return True  # a vehicle waits at the stop line for this crosswalk to clear: it goes first
        route = veh.route
        front = veh.s_m + veh.front_m
        inside_intersection = route.lanes[veh.lane_index()].is_connector
        for i in range(veh.lane_index(), len(route.lanes)):
            off = route.offsets_m[i]
            if off - front > 60.0:
                break
            for cw, s0, s1 in route.lanes[i].crossings:
                if cw != crosswalk_index:
                    continue
                d = off + s0 - front
                if off + s1 < veh.s_m - veh.rear_m:
                    continue  # already past it
                if d < veh.v_mps ** 2 / (2.0 * COMFORT_DECEL_MPS2) + YIELD_MARGIN_M:
                    return True
                if inside_intersection and d < 30.0:  # let vehicles clear the intersection
                    return True
                lane = route.lanes[i]
                if (lane.ends_at_intersection and i + 1 < len(route.lanes) and d < 12.0
                        and route.lanes[i + 1].token in veh.cleared):
                    return True  # it has been given its turn at the intersection behind this crosswalk
    return False


def _exit_crossings(veh, connector_token: str) -> set[int]:
    """Crosswalks within 10 m after ``connector_token`` on the vehicle's route."""
    route = veh.route
    for i, lane in enumerate(route.lanes[:-1]):
        if lane.token == connector_token:
            return {cw for cw, s0, _ in route.lanes[i + 1].crossings if s0 < 10.0}
    return set()


def footprints_overlap(xy_a, wlh_a, yaw_a: float, xy_b, wlh_b, yaw_b: float) -> bool:
    """Whether two oriented footprints (centre (2,), size (w, l, h), yaw) overlap (separating-axis test)."""
    def corners(xy, wlh, yaw):
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = np.array([c, s]) * wlh[1] / 2, np.array([-s, c]) * wlh[0] / 2
        p = np.asarray(xy, dtype=np.float64)
        return np.array([p + u + v, p - u + v, p - u - v, p + u - v])

    ca, cb = corners(xy_a, wlh_a, yaw_a), corners(xy_b, wlh_b, yaw_b)
    for yaw in (yaw_a, yaw_b):
        for axis in (np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])):
            pa, pb = ca @ axis, cb @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True
