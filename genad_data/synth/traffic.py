"""Vehicle traffic on the lane graph: car following (IDM), all-way-stop intersections, yielding at crosswalks.

Every vehicle drives along a :class:`Route`; its state is the route coordinate ``s_m`` of its reference
point, the speed ``v_mps`` and, over each simulation step, a constant acceleration ``a_mps2`` — so its
position at any instant inside a step follows exactly from ``s + v τ + a τ² / 2``. The reference point is
the box centre for agents and the rear axle for the ego; ``front_m`` / ``rear_m`` are the distances from it
to the front and rear bumpers.

Rules, in the order a vehicle applies them:
* follow the nearest vehicle ahead on its route (IDM);
* slow for curves (lateral acceleration at most ``LATERAL_ACCEL_MPS2``);
* stop at the stop line of every intersection, wait, and enter once no vehicle on a conflicting connector
  is inside and no earlier arrival with a conflicting connector is waiting (first come, first served);
* stop before a crosswalk on its route while a pedestrian is crossing it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from genad_data.synth.catalog import COMFORT_DECEL_MPS2, LATERAL_ACCEL_MPS2, MAX_DECEL_MPS2
from genad_data.synth.routes import Route
from genad_data.synth.town import Lane, Town

LOOKAHEAD_M = 80.0
STOP_WAIT_S = 1.0
STOPPED_SPEED_MPS = 0.3


@dataclass
class Vehicle:
    """A vehicle on a route. Units: metres, seconds. ``script`` (t → acceleration) overrides the driver."""

    id: int
    category: str
    size_wlh_m: tuple[float, float, float]
    route: Route
    s_m: float
    v_mps: float
    v_desired_mps: float
    front_m: float
    rear_m: float
    a_max_mps2: float = 1.5
    headway_s: float = 1.4
    min_gap_m: float = 2.0
    a_mps2: float = 0.0
    is_ego: bool = False
    hitched_to: "Vehicle | None" = None   # a trailer or a bendy-bus rear section follows this vehicle
    hitch_gap_m: float = 0.0
    script: Callable[[float], float] | None = None
    cleared: set = field(default_factory=set)       # connector tokens this vehicle may enter
    ready_since_s: float | None = None
    waiting_for: str | None = None                  # connector token it waits to enter
    alive: bool = True
    stop_wait_s: float = STOP_WAIT_S
    stopped_time_s: float = 0.0                     # how long it has been (nearly) stationary

    def lane_index(self) -> int:
        return self.route.index_at(self.s_m)


def idm_accel(v: float, v0: float, gap_m: float, dv: float, a_max: float, headway_s: float,
              min_gap_m: float, b: float = COMFORT_DECEL_MPS2) -> float:
    """Intelligent Driver Model acceleration (m/s²) for speed v, desired v0, gap to the obstacle and closing speed dv."""
    v0 = max(v0, 0.1)
    free = 1.0 - (v / v0) ** 4
    if gap_m == math.inf:
        return a_max * free
    s_star = min_gap_m + max(0.0, v * headway_s + v * dv / (2.0 * math.sqrt(a_max * b)))
    return a_max * (free - (s_star / max(gap_m, 0.05)) ** 2)


def lane_speed_cap(lane: Lane) -> float:
    """Highest comfortable speed (m/s) on a lane: its limit, and the curve limit of its tightest arc."""
    cap = lane.speed_limit_mps
    for piece in lane.path.pieces:
        if piece.kind != "S":
            cap = min(cap, math.sqrt(LATERAL_ACCEL_MPS2 * piece.radius_m))
    return cap


class Traffic:
    """All vehicles of a scene, the intersection bookkeeping and the crosswalk state."""

    def __init__(self, town: Town):
        self.town = town
        self.vehicles: list[Vehicle] = []
        self._speed_cap = {t: lane_speed_cap(l) for t, l in town.lanes.items()}
        self._conflicts = _connector_conflicts(town)  # connector → conflicting connector → exit arc length
        self.occupants: dict[int, dict[int, str]] = {i: {} for i in range(len(town.intersections))}
        #: crosswalk index → positions of the walkers on it (set by the scene before every step)
        self.crosswalk_busy: dict[int, list[tuple[float, float]]] = {}

    # ------------------------------------------------------------------ geometry helpers
    @staticmethod
    def stop_position(lane: Lane) -> float:
        """Lane coordinate (m) where a vehicle's front stops: the near edge of the stop line."""
        return lane.stop_s_m

    def crossing_blocked(self, lane: Lane, cw: int, s0: float, s1: float) -> bool:
        """Whether a walker on crosswalk ``cw`` is near where ``lane`` crosses it (within the lane ± 2 m)."""
        walkers = self.crosswalk_busy.get(cw)
        if not walkers:
            return False
        x, y, _ = lane.path.pose_at((s0 + s1) / 2.0)
        reach = lane.width_m / 2.0 + 2.0
        return any(math.hypot(wx - x, wy - y) < reach for wx, wy in walkers)

    def exit_blocked(self, connector: Lane) -> bool:
        """Whether a crosswalk between the stop line and the connector, or right after the connector, is
        blocked by walkers (entering now would stall in front of them)."""
        for token in connector.incoming:
            lane = self.town.lanes[token]
            for cw, s0, s1 in lane.crossings:
                if s0 > lane.path.length_m - 10.0 and self.crossing_blocked(lane, cw, s0, s1):
                    return True
        for token in connector.outgoing:
            lane = self.town.lanes[token]
            for cw, s0, s1 in lane.crossings:
                if s0 < 10.0 and self.crossing_blocked(lane, cw, s0, s1):
                    return True
        return False

    def conflicts(self, a: str, b: str) -> bool:
        """Whether connectors a and b (of one intersection) have overlapping swept areas."""
        return b in self._conflicts.get(a, ())

    def holds(self, occupant: Vehicle, its_connector: str, other_connector: str) -> bool:
        """Whether a vehicle on ``its_connector`` still blocks entry to ``other_connector``: they conflict
        and the rear of the vehicle (and of anything it tows) has not yet left the shared area."""
        exit_s = self._conflicts.get(its_connector, {}).get(other_connector)
        if exit_s is None:
            return False
        route = occupant.route
        for i, lane in enumerate(route.lanes):
            if lane.token == its_connector:
                rear = min([occupant.s_m - occupant.rear_m] +
                           [v.s_m - v.rear_m for v in self.vehicles if v.hitched_to is not None and _root(v) is occupant])
                return rear - route.offsets_m[i] < exit_s + 0.5
        return False

    # ------------------------------------------------------------------ one step
    def step(self, t_s: float, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds from time ``t_s``."""
        occupancy = self._occupancy()
        self._update_intersections(t_s)
        for veh in self.vehicles:
            if veh.hitched_to is None:
                veh.a_mps2 = self._acceleration(veh, occupancy, t_s)
        for veh in self.vehicles:
            if veh.hitched_to is None:
                self._integrate(veh, occupancy, dt_s)
        for veh in self.vehicles:
            if veh.hitched_to is not None:
                lead = veh.hitched_to
                veh.v_mps, veh.a_mps2 = lead.v_mps, lead.a_mps2
                veh.s_m = lead.s_m - veh.hitch_gap_m
        for veh in self.vehicles:
            veh.stopped_time_s = veh.stopped_time_s + dt_s if veh.v_mps < STOPPED_SPEED_MPS else 0.0

    def _occupancy(self) -> dict[str, list[tuple[float, Vehicle]]]:
        """lane token → [(vehicle reference coordinate in that lane's frame, vehicle)] for every lane it touches."""
        occ: dict[str, list[tuple[float, Vehicle]]] = {}
        for veh in self.vehicles:
            lo = veh.route.index_at(veh.s_m - veh.rear_m)
            hi = veh.route.index_at(veh.s_m + veh.front_m)
            for i in range(lo, hi + 1):
                occ.setdefault(veh.route.lanes[i].token, []).append((veh.s_m - veh.route.offsets_m[i], veh))
        return occ

    def _leader(self, veh: Vehicle, occupancy) -> tuple[float, float]:
        """(gap in m from my front to the leader's rear, leader speed) for the nearest vehicle ahead."""
        best_gap, best_v = math.inf, 0.0
        route = veh.route
        i0 = veh.lane_index()
        for i in range(i0, len(route.lanes)):
            off = route.offsets_m[i]
            if off - veh.s_m > LOOKAHEAD_M:
                break
            for s_local, other in occupancy.get(route.lanes[i].token, ()):
                if other is veh or other.hitched_to is veh and other.s_m < veh.s_m:
                    continue
                ds = off + s_local - veh.s_m
                if ds <= 0.0:
                    continue
                gap = ds - veh.front_m - other.rear_m
                if gap < best_gap:
                    best_gap, best_v = gap, other.v_mps
            if best_gap < math.inf:
                break
        return best_gap, best_v

    def _acceleration(self, veh: Vehicle, occupancy, t_s: float) -> float:
        if veh.script is not None:
            return veh.script(t_s)
        v0 = self._desired_speed(veh)
        gap, v_lead = self._leader(veh, occupancy)
        acc = idm_accel(veh.v_mps, v0, gap, veh.v_mps - v_lead, veh.a_max_mps2, veh.headway_s, veh.min_gap_m)
        for stop_s in self._stop_obstacles(veh):
            gap_stop = stop_s - (veh.s_m + veh.front_m)
            acc = min(acc, idm_accel(veh.v_mps, v0, max(gap_stop, 0.05), veh.v_mps, veh.a_max_mps2,
                                     0.5, 0.3))
        return float(np.clip(acc, -MAX_DECEL_MPS2, veh.a_max_mps2))

    def _desired_speed(self, veh: Vehicle) -> float:
        """Desired speed capped by the speed caps of the lanes ahead, reachable with comfortable braking."""
        v0 = veh.v_desired_mps
        route = veh.route
        front = veh.s_m + veh.front_m
        for i in range(veh.route.index_at(veh.s_m - veh.rear_m), len(route.lanes)):
            dist = max(0.0, route.offsets_m[i] - front)
            if dist > 50.0:
                break
            cap = self._speed_cap[route.lanes[i].token]
            v0 = min(v0, math.sqrt(cap * cap + 2.0 * 1.0 * dist))
        return v0

    def _stop_obstacles(self, veh: Vehicle) -> list[float]:
        """Route coordinates where the front bumper must stop: uncleared stop lines and busy crosswalks."""
        stops = []
        route = veh.route
        front = veh.s_m + veh.front_m
        for i in range(veh.lane_index(), len(route.lanes)):
            lane = route.lanes[i]
            off = route.offsets_m[i]
            if off - front > LOOKAHEAD_M:
                break
            for cw, s0, s1 in lane.crossings:
                if off + s0 - front > -0.2 and self.crossing_blocked(lane, cw, s0, s1):
                    stops.append(off + s0 - 1.0)
            if lane.ends_at_intersection and i + 1 < len(route.lanes):
                nxt = route.lanes[i + 1]
                if nxt.token not in veh.cleared:
                    stop_s = off + self.stop_position(lane)
                    if stop_s - front > -1.5:
                        stops.append(stop_s)
                    return stops  # nothing beyond an uncleared stop line matters
        return stops

    def _integrate(self, veh: Vehicle, occupancy, dt_s: float) -> None:
        a = veh.a_mps2
        if veh.v_mps + a * dt_s < 0.0:
            a = -veh.v_mps / dt_s
        ds = veh.v_mps * dt_s + 0.5 * a * dt_s * dt_s
        gap, _ = self._leader(veh, occupancy)
        if gap < math.inf and ds > gap - 0.3:  # never close the gap below 0.3 m
            ds = max(0.0, gap - 0.3)
            a = 2.0 * (ds - veh.v_mps * dt_s) / (dt_s * dt_s)
            if veh.v_mps + a * dt_s < 0.0:  # stop within the step: constant deceleration to rest
                a = -veh.v_mps / dt_s
                ds = veh.v_mps * dt_s + 0.5 * a * dt_s * dt_s
        veh.a_mps2 = a
        veh.s_m += ds
        veh.v_mps = max(0.0, veh.v_mps + a * dt_s)

    # ------------------------------------------------------------------ intersections
    def _update_intersections(self, t_s: float) -> None:
        # Leave: a vehicle is out once its rear has passed the connector's end.
        for inter, occ in self.occupants.items():
            for vid in list(occ):
                veh = self._by_id(vid)
                if veh is None or not veh.alive or not self._on_or_before(veh, occ[vid]):
                    del occ[vid]
        # Arrive and request.
        waiting: list[tuple[float, Vehicle, str, int]] = []
        for veh in self.vehicles:
            if veh.hitched_to is not None:
                continue
            nxt = self._next_uncleared_connector(veh)
            if nxt is None:
                veh.ready_since_s, veh.waiting_for = None, None
                continue
            lane_i, conn = nxt
            lane = veh.route.lanes[lane_i]
            stop_s = veh.route.offsets_m[lane_i] + self.stop_position(lane)
            at_line = abs(stop_s - (veh.s_m + veh.front_m)) < 2.5 and veh.v_mps < STOPPED_SPEED_MPS
            if not at_line:
                if veh.waiting_for != conn.token:
                    veh.ready_since_s = None
                continue
            if veh.waiting_for != conn.token or veh.ready_since_s is None:
                veh.waiting_for, veh.ready_since_s = conn.token, t_s
            if t_s - veh.ready_since_s >= veh.stop_wait_s:
                waiting.append((veh.ready_since_s, veh, conn.token, conn.intersection))
        # First come, first served among conflicting movements; a vehicle whose exit is blocked by walkers
        # neither goes nor holds up the others.
        waiting = [w for w in waiting if not self.exit_blocked(self.town.lanes[w[2]])]
        waiting.sort(key=lambda w: (w[0], w[1].id))
        granted: list[tuple[str, int]] = []
        for ready, veh, token, inter in waiting:
            occ = self.occupants[inter]
            blocked = any(self.holds(self._by_id(vid), other, token) for vid, other in occ.items())
            blocked = blocked or any(g_inter == inter and self.conflicts(token, g) for g, g_inter in granted)
            earlier = any(w[0] < ready and w[3] == inter and self.conflicts(token, w[2]) for w in waiting)
            if blocked or earlier:
                continue
            veh.cleared.add(token)
            occ[veh.id] = token
            granted.append((token, inter))
            veh.waiting_for, veh.ready_since_s = None, None

    def _next_uncleared_connector(self, veh: Vehicle) -> tuple[int, Lane] | None:
        route = veh.route
        for i in range(veh.lane_index(), len(route.lanes) - 1):
            lane = route.lanes[i]
            if lane.ends_at_intersection:
                nxt = route.lanes[i + 1]
                if nxt.token in veh.cleared:
                    continue
                return i, nxt
            if route.offsets_m[i] - veh.s_m > LOOKAHEAD_M:
                break
        return None

    def _on_or_before(self, veh: Vehicle, connector: str) -> bool:
        """Whether the vehicle's rear has not yet passed the end of ``connector`` on its route."""
        for i, lane in enumerate(veh.route.lanes):
            if lane.token == connector:
                return veh.s_m - veh.rear_m < veh.route.offsets_m[i] + lane.path.length_m + 0.5
        return False

    def _by_id(self, vid: int) -> Vehicle | None:
        for veh in self.vehicles:
            if veh.id == vid:
                return veh
        return None

    def remove(self, veh: Vehicle) -> None:
        veh.alive = False
        self.vehicles.remove(veh)
        for occ in self.occupants.values():
            occ.pop(veh.id, None)


def _connector_conflicts(town: Town, half_width_m: float = 1.6) -> dict[str, dict[str, float]]:
    """For connectors a, b of one intersection whose swept areas overlap: ``out[a][b]`` is the arc length on
    a (m) past which a vehicle on a no longer overlaps b's swept area (so a's rear beyond it frees b)."""
    out: dict[str, dict[str, float]] = {}
    for inter in town.intersections:
        samples = {tok: town.lanes[tok].path.polyline(0.25) for tok in inter.connectors}
        arclen = {tok: np.linspace(0.0, town.lanes[tok].path.length_m, len(p)) for tok, p in samples.items()}
        toks = list(samples)
        for a in toks:
            out.setdefault(a, {})
        for i, a in enumerate(toks):
            for b in toks[i + 1:]:
                pa, pb = samples[a][:, :2], samples[b][:, :2]
                close = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2) < 2.0 * half_width_m
                shared_exit = bool(set(town.lanes[a].outgoing) & set(town.lanes[b].outgoing))
                if not close.any() and not shared_exit:
                    continue
                la, lb = town.lanes[a].path.length_m, town.lanes[b].path.length_m
                out[a][b] = la if shared_exit else float(arclen[a][np.flatnonzero(close.any(axis=1)).max()])
                out[b][a] = lb if shared_exit else float(arclen[b][np.flatnonzero(close.any(axis=0)).max()])
    return out


def _root(veh: Vehicle) -> Vehicle:
    """The vehicle that tows ``veh`` (itself if it is not towed)."""
    while veh.hitched_to is not None:
        veh = veh.hitched_to
    return veh
