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

PERSONAL_SPACE_M = 1.05
TAPER_M = 2.0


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
    prev_node: int = -1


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

    def busy_crosswalks(self) -> set[int]:
        """Crosswalks with a walker on them (walking or about to step on)."""
        busy = set()
        for w in self.walkers:
            cw = self.town.ped_edges[w.edge].crosswalk
            if cw is not None and not w.waiting:
                busy.add(cw)
        return busy

    def step(self, dt_s: float, rng: np.random.Generator, crosswalk_blocked) -> None:
        """Advance all walkers; ``crosswalk_blocked(cw) -> bool`` says whether traffic forbids stepping on."""
        if not self.walkers:
            return
        xy = np.array([w.xy for w in self.walkers])
        head = np.array([[math.cos(w.heading_rad), math.sin(w.heading_rad)] for w in self.walkers])
        ids = np.array([w.id for w in self.walkers])
        diff = xy[None, :, :] - xy[:, None, :]            # [i, j] = xy_j - xy_i
        dist = np.linalg.norm(diff, axis=2)
        ahead = np.einsum("ijk,ik->ij", diff, head) > 0.1 * dist
        near = (dist < PERSONAL_SPACE_M) & ~np.eye(len(xy), dtype=bool)
        mutual = ahead & ahead.T
        blocked_by = near & ahead & (~mutual | (ids[:, None] > ids[None, :]))
        blocked = blocked_by.any(axis=1)
        for k, w in enumerate(self.walkers):
            if blocked[k]:
                w.v_mps = 0.0
                continue
            self._advance(w, dt_s, rng, crosswalk_blocked)

    def _advance(self, w: Walker, dt_s: float, rng, crosswalk_blocked) -> None:
        geom = self.geoms[w.edge]
        w.s_m += w.speed_mps * dt_s
        w.v_mps = w.speed_mps
        if w.s_m >= geom.length_m:
            node = self.town.ped_edges[w.edge].b if w.forward else self.town.ped_edges[w.edge].a
            nxt = self._choose_next(w, node, rng)
            if nxt is None:
                w.s_m = geom.length_m
                w.v_mps = 0.0
            else:
                edge = self.town.ped_edges[nxt]
                cw = edge.crosswalk
                if cw is not None and crosswalk_blocked(cw):
                    w.s_m, w.v_mps, w.waiting = geom.length_m, 0.0, True
                    w._pending = nxt  # type: ignore[attr-defined]
                else:
                    w.waiting = False
                    w.prev_node = node
                    w.s_m -= geom.length_m
                    w.edge, w.forward = nxt, edge.a == node
                    w.__dict__.pop("_pending", None)
        w.xy, w.heading_rad = self.geoms[w.edge].at(w.s_m, w.forward, w.offset_m)

    def _choose_next(self, w: Walker, node: int, rng) -> int | None:
        pending = w.__dict__.get("_pending")
        if pending is not None:
            return pending
        options = [e for e in self.node_edges.get(node, []) if e != w.edge]
        if not options:
            return w.edge if self.node_edges.get(node) else None
        return options[int(rng.integers(len(options)))]


def vehicle_blocks_crosswalk(crosswalk_zone: shapely.Polygon, crosswalk_index: int, vehicles,
                             vehicle_polygons) -> bool:
    """Whether a walker must not step on the crosswalk: a vehicle is on it or cannot stop before it."""
    for veh, poly in zip(vehicles, vehicle_polygons):
        if poly.intersects(crosswalk_zone):
            return True
        route = veh.route
        front = veh.s_m + veh.front_m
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
                if d < veh.v_mps ** 2 / (2.0 * COMFORT_DECEL_MPS2) + 1.5:
                    return True
    return False
