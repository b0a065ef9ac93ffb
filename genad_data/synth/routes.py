"""Routes: chains of consecutive lanes and connectors that a vehicle drives, with one arc-length coordinate.

Route coordinate ``s`` (metres) runs along the concatenated lane centrelines (global frame).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from genad_data.synth.town import Lane, Town

#: Relative weights of the manoeuvres chosen at an intersection.
DEFAULT_TURN_WEIGHTS: dict[str, float] = {"straight": 0.5, "left": 0.25, "right": 0.25}


@dataclass
class Route:
    """Consecutive lanes; ``offsets_m[i]`` is the route coordinate where ``lanes[i]`` starts."""

    lanes: list[Lane]
    offsets_m: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.offsets_m:
            acc, self.offsets_m = 0.0, []
            for lane in self.lanes:
                self.offsets_m.append(acc)
                acc += lane.path.length_m

    @property
    def length_m(self) -> float:
        return self.offsets_m[-1] + self.lanes[-1].path.length_m

    def index_at(self, s_m: float) -> int:
        """Index of the lane that contains route coordinate ``s_m`` (clamped to the route)."""
        i = bisect.bisect_right(self.offsets_m, s_m) - 1
        return min(max(i, 0), len(self.lanes) - 1)

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """Pose (x, y, yaw) at one route coordinate; extrapolated straight past the ends."""
        i = self.index_at(s_m)
        lane = self.lanes[i]
        local = s_m - self.offsets_m[i]
        clipped = min(max(local, 0.0), lane.path.length_m)
        x, y, yaw = lane.path.pose_at(clipped)
        extra = local - clipped
        if extra:
            x, y = x + extra * math.cos(yaw), y + extra * math.sin(yaw)
        return x, y, yaw

    def poses_at(self, s_m) -> np.ndarray:
        """Poses (N, 3) [x, y, yaw] (global) at route coordinates ``s_m`` (N,); extrapolated straight past the ends."""
        s = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        out = np.empty((s.size, 3))
        idx = np.clip(np.searchsorted(self.offsets_m, s, side="right") - 1, 0, len(self.lanes) - 1)
        for i in np.unique(idx):
            sel = idx == i
            lane = self.lanes[i]
            local = s[sel] - self.offsets_m[i]
            clipped = np.clip(local, 0.0, lane.path.length_m)
            poses = lane.path.poses_at(clipped)
            extra = local - clipped  # only non-zero before the first or after the last lane
            poses[:, 0] += extra * np.cos(poses[:, 2])
            poses[:, 1] += extra * np.sin(poses[:, 2])
            out[sel] = poses
        return out

    def extend(self, town: Town, rng: np.random.Generator, min_length_m: float,
               turn_weights: dict[str, float] | None = None) -> None:
        """Append random successors until the route is at least ``min_length_m`` long or reaches a dead end."""
        while self.length_m < min_length_m:
            nxt = choose_successor(town, self.lanes[-1], rng, turn_weights)
            if nxt is None:
                return
            self.offsets_m.append(self.length_m)
            self.lanes.append(nxt)

    def drop_before(self, s_m: float) -> float:
        """Forget lanes that end before ``s_m`` (keeping the current one); returns the shift applied to s."""
        i = self.index_at(s_m)
        if i <= 1:
            return 0.0
        shift = self.offsets_m[i - 1]
        self.lanes = self.lanes[i - 1:]
        self.offsets_m = [o - shift for o in self.offsets_m[i - 1:]]
        return shift


def choose_successor(town: Town, lane: Lane, rng: np.random.Generator,
                     turn_weights: dict[str, float] | None = None) -> Lane | None:
    """A random outgoing lane or connector of ``lane`` weighted by manoeuvre, or None at a dead end."""
    options = [town.lanes[t] for t in lane.outgoing]
    if not options:
        return None
    weights = turn_weights or DEFAULT_TURN_WEIGHTS
    # Prefer successors that do not run into a dead end soon.
    alive = [o for o in options if _continues(town, o, 250.0)]
    options = alive or options
    w = np.array([weights.get(o.turn, 0.0) + 1e-6 for o in options])
    return options[int(rng.choice(len(options), p=w / w.sum()))]


def _continues(town: Town, lane: Lane, distance_m: float) -> bool:
    """Whether some chain of successors of ``lane`` is at least ``distance_m`` long."""
    stack = [(lane, lane.path.length_m)]
    seen = 0
    while stack and seen < 64:
        seen += 1
        cur, dist = stack.pop()
        if dist >= distance_m:
            return True
        for t in cur.outgoing:
            nxt = town.lanes[t]
            stack.append((nxt, dist + nxt.path.length_m))
    return False


def random_route(town: Town, start: Lane, rng: np.random.Generator, min_length_m: float,
                 turn_weights: dict[str, float] | None = None) -> Route:
    """A route starting on ``start``, extended at random to ``min_length_m`` where the map allows."""
    route = Route([start])
    route.extend(town, rng, min_length_m, turn_weights)
    return route
