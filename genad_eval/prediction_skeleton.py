"""A fast, exact reader of one sample's JSON text: the *skeleton* reader.

``packed_from_bytes(text, tables)`` returns the ``_Packed`` arrays of a sample's entry in ``results`` (the bytes
of its value, ``{"plan": ..., "agents": [...], "map": [...]}``), exactly those that ``orjson.loads`` followed by
``prediction_format._sample`` gives, or None where it cannot tell; the caller then takes that plain route, which
gives the same arrays or the error message. It never accepts a text that the plain route refuses.

Why: the plain route builds every list of the entry as a Python object (≈ 15 000 lists and 30 000 numbers for
300 agents × 6 modes × 6 steps) and then walks them to check the shapes and types; walking and freeing them
costs twice the parse. Here the text is read in two byte-level passes (C loops, no Python objects) and one parse
of a flat form of it:

* **T**, the *flat* text: ``{`` → ``[``, ``}`` → ``]``, ``:`` → ``,``, ``[`` and ``]`` → a space. The entry
  becomes one JSON list ``["plan", x, y, ..., "agents", [<agent>], [<agent>], ..., "map", [<element>], ...]``
  where each agent or element is the flat list of its keys, strings and numbers in text order. orjson parses it
  with ≈ 400 lists instead of ≈ 15 000, and every number token is parsed by the same parser as in the plain
  route (so ``-0`` is the integer 0 there as here, a huge integer is refused there as here).
* **S**, the *skeleton*: the text without the characters of numbers (``0-9 . e E + -``) and JSON whitespace.
  It must equal, byte for byte, the compact skeleton of a valid entry with the keys, labels and sizes that T
  shows (strings without those characters, numbers as empty slots): ``{"plan":[[,],...],"agnts":[{"cntr":[,,],...``.

Why that is exact. Equal skeletons mean: the text is that valid skeleton with runs of number characters and
whitespace inserted somewhere. A run inside a string changes the string, and every string (keys, labels,
attributes) is compared in T with the exact name expected. A run outside strings sits between two characters of
the skeleton; in T it is a token between ``,`` / ``[`` / ``]`` / ``"`` / spaces, which orjson accepts only as a
whole JSON number in a slot where the skeleton has one (between a comma or bracket and the next; ``[`` and ``]``
became spaces, so a run beside them without a comma is two adjacent values: invalid; an empty slot is ``,,``:
invalid). Whitespace is insignificant outside strings and tokens, splits a token (invalid) and changes a string.
So an accepted text is valid JSON of exactly the expected structure, and T's numbers are its numbers in order.
Backslashes (escapes) are never accepted, nor are repeated keys (the plain route keeps the last), extra fields
(the plain route ignores them), null, a different number of modes per agent, empty lists, or anything else
unusual: all of those go the plain route.

The values are then checked on whole arrays with the same bounds as the plain route (``Bound.holds``); any
violation goes the plain route too, which names the field.
"""
from __future__ import annotations

import operator
from itertools import chain, repeat

import numpy as np
import orjson

from genad_eval.prediction_format import FINITE, NUM_STEPS, POSITION, SCORE, SIZE, SPEED, YAW, _Packed, _Tables

#: T: objects become lists, keys become items, arrays dissolve into their parent (``[``/``]`` → a space).
_FLAT = bytes.maketrans(b"{}:[]", b"[], " + b" ")
#: S: what is deleted from the text: the characters numbers are written with, and JSON whitespace.
_NUMBER_OR_SPACE = b"0123456789.eE+- \t\n\r"

_AGENT_NUMBERS = {"center": 3, "size": 3, "yaw": 1, "velocity": 2, "score": 1}
_AGENT_REQUIRED = frozenset(("center", "size", "yaw", "velocity", "label", "score", "trajectories",
                             "trajectory_scores"))
_SECTIONS = frozenset(("plan", "agents", "map"))
_PAIR = b"[,]"
_STEPS = b"[" + b",".join([_PAIR] * NUM_STEPS) + b"]"
_PLAN_SKELETON = _STEPS


def _strip(name: str) -> bytes:
    """A string as the skeleton shows it: quoted, without the characters of numbers."""
    return b'"' + name.encode().translate(None, _NUMBER_OR_SPACE) + b'"'


def _is_str(x) -> bool:
    return type(x) is str


class _AgentLayout:
    """Where each field of an agent sits in its flat list (T), for one key order and one number of modes."""

    def __init__(self, keys: tuple[str, ...], starts: dict[str, int], modes: int, length: int):
        self.keys, self.modes, self.length = keys, modes, length
        self.key_positions = tuple(starts[k] - 1 for k in keys)
        self.get_keys = operator.itemgetter(*self.key_positions)
        box = [starts["center"] + i for i in range(3)] + [starts["size"] + i for i in range(3)] + \
              [starts["velocity"] + i for i in range(2)] + [starts["yaw"], starts["score"]]
        self.get_box = operator.itemgetter(*box)                   # 10 numbers: centre, size, velocity, yaw, score
        self.get_label = operator.itemgetter(starts["label"])
        self.get_attribute = operator.itemgetter(starts["attribute"]) if "attribute" in starts else None
        t = starts["trajectories"]
        self.get_trajectories = operator.itemgetter(slice(t, t + modes * NUM_STEPS * 2))
        s = starts["trajectory_scores"]
        self.get_scores = operator.itemgetter(slice(s, s + modes))
        self._skeletons: dict[tuple[str, str | None], bytes] = {}

    def skeleton(self, label: str, attribute: str | None) -> bytes:
        key = (label, attribute)
        found = self._skeletons.get(key)
        if found is None:
            parts = []
            for k in self.keys:
                if k == "label":
                    value = _strip(label)
                elif k == "attribute":
                    value = _strip(attribute)
                elif k == "trajectories":
                    value = b"[" + b",".join([_STEPS] * self.modes) + b"]"
                elif k == "trajectory_scores":
                    value = b"[" + b"," * (self.modes - 1) + b"]"
                else:
                    n = _AGENT_NUMBERS[k]
                    value = b"" if n == 1 else b"[" + b"," * (n - 1) + b"]"
                parts.append(_strip(k) + b":" + value)
            found = self._skeletons[key] = b"{" + b",".join(parts) + b"}"
        return found


def _agent_layout(agent: list) -> _AgentLayout | None:
    """The layout of one agent's flat list, or None where it is not an agent with exactly the known fields."""
    starts: dict[str, int] = {}
    keys = []
    i, n = 0, len(agent)
    while i < n:
        key = agent[i]
        if not _is_str(key) or key in starts:
            return None
        keys.append(key)
        i += 1
        starts[key] = i
        if key in _AGENT_NUMBERS:
            i += _AGENT_NUMBERS[key]
        elif key in ("label", "attribute"):
            if i >= n or not _is_str(agent[i]):
                return None
            i += 1
        elif key in ("trajectories", "trajectory_scores"):
            while i < n and not _is_str(agent[i]):
                i += 1
        else:
            return None
    if not _AGENT_REQUIRED <= starts.keys() or i != n:
        return None
    t = starts["trajectories"]
    traj_len = _next_key(keys, starts, "trajectories", n) - t
    modes, rest = divmod(traj_len, NUM_STEPS * 2)
    if rest or modes < 1 or _next_key(keys, starts, "trajectory_scores", n) - starts["trajectory_scores"] != modes:
        return None
    key = (tuple(keys), modes)
    layout = _LAYOUTS.get(key)
    if layout is None:
        if len(_LAYOUTS) > 64:
            _LAYOUTS.clear()
        layout = _LAYOUTS[key] = _AgentLayout(tuple(keys), starts, modes, n)
    return layout


#: The agent layouts met so far, by (key order, modes): their skeletons are built once per label.
_LAYOUTS: dict[tuple[tuple[str, ...], int], _AgentLayout] = {}


def _next_key(keys: list[str], starts: dict[str, int], key: str, n: int) -> int:
    """Where the field after ``key`` starts (its key's position), or ``n`` for the last field."""
    i = keys.index(key)
    return starts[keys[i + 1]] - 1 if i + 1 < len(keys) else n


def _agents(agents: list, tables: _Tables) -> tuple[_Packed, bytes] | None:
    """The packed agents and their skeleton, or None."""
    k = len(agents)
    first = _agent_layout(agents[0])
    if first is None:
        return None
    layouts = {first.length: first}
    lengths = list(map(len, agents))
    for length in set(lengths) - layouts.keys():
        layout = _agent_layout(agents[lengths.index(length)])
        if layout is None or layout.modes != first.modes:
            return None
        layouts[length] = layout
    m = first.modes
    if len(layouts) == 1:
        groups = [(first, agents, None)]
    else:
        index: dict[int, list[int]] = {n: [] for n in layouts}
        for i, n in enumerate(lengths):
            index[n].append(i)
        groups = [(layouts[n], [agents[i] for i in idx], np.array(idx)) for n, idx in index.items()]
    box = np.empty((k, 10))
    traj = np.empty((k, m * NUM_STEPS * 2))
    traj_scores = np.empty((k, m))
    label_ids = np.empty(k, dtype=np.int64)
    attr_ids = np.empty(k, dtype=np.int64)
    skeletons = np.empty(k, dtype=object)
    codes = {name: i for i, name in enumerate(tables.attribute_names[:-1])}
    for layout, members, idx in groups:
        keys = layout.keys
        if not all(map(keys.__eq__, map(layout.get_keys, members))):
            return None
        n = len(members)
        rows = np.fromiter(chain.from_iterable(map(layout.get_box, members)), np.float64, count=n * 10)
        t = np.fromiter(chain.from_iterable(map(layout.get_trajectories, members)), np.float64,
                        count=n * m * NUM_STEPS * 2)
        s = np.fromiter(chain.from_iterable(map(layout.get_scores, members)), np.float64, count=n * m)
        labels = list(map(layout.get_label, members))
        lid = list(map(tables.labels.get, labels))
        if layout.get_attribute is not None:
            attrs = list(map(layout.get_attribute, members))
            aid = list(map(codes.get, attrs))
        else:
            attrs, aid = repeat(None, n), -1
        if None in lid or (aid != -1 and None in aid):
            return None
        sk = list(map(layout.skeleton, labels, attrs))
        if idx is None:
            box, traj, traj_scores = rows.reshape(k, 10), t.reshape(k, -1), s.reshape(k, m)
            label_ids[:], attr_ids[:], skeletons[:] = lid, aid, sk
        else:
            box[idx], traj[idx], traj_scores[idx] = rows.reshape(n, 10), t.reshape(n, -1), s.reshape(n, m)
            label_ids[idx], attr_ids[idx], skeletons[idx] = lid, aid, sk
    center, size, velocity = box[:, 0:3].copy(), box[:, 3:6].copy(), box[:, 6:8].copy()
    yaw, score = box[:, 8].copy(), box[:, 9].copy()
    traj = traj.reshape(k * m, NUM_STEPS, 2)
    traj_scores = traj_scores.reshape(k * m)
    if not (POSITION.holds(center) and SIZE.holds(size) and SPEED.holds(velocity) and YAW.holds(yaw)
            and SCORE.holds(score) and POSITION.holds(traj) and FINITE.holds(traj_scores)):
        return None
    skeleton = b",".join(skeletons.tolist())
    packed = (center, size, yaw, velocity, label_ids, score, attr_ids, np.full(k, m, dtype=np.int64), traj,
              traj_scores)
    return packed, skeleton


_ELEMENT_KEYS = frozenset(("label", "score", "points"))
#: (key order, label, number of points) → an element's skeleton.
_ELEMENT_SKELETONS: dict[tuple[tuple[str, ...], str, int], bytes] = {}


def _map(elements: list, tables: _Tables) -> tuple[_Packed, bytes] | None:
    """The packed map elements and their skeleton, or None. Each element's flat list must hold its label and
    score first (in either order) and its points last."""
    first = elements[0]
    if len(first) < 7 or first[4] != "points" or not (_is_str(first[0]) and _is_str(first[2])):
        return None
    keys = (first[0], first[2], "points")
    if frozenset(keys) != _ELEMENT_KEYS:
        return None
    label_at = 1 if keys[0] == "label" else 3
    score_at = 4 - label_at
    get_keys = operator.itemgetter(0, 2, 4)
    if not all(map(keys.__eq__, map(get_keys, elements))):
        return None
    n = len(elements)
    labels = list(map(operator.itemgetter(label_at), elements))
    if not all(map(_is_str, labels)):
        return None
    label_ids = list(map(tables.map_labels.get, labels))
    if None in label_ids:
        return None
    score = np.fromiter(map(operator.itemgetter(score_at), elements), np.float64, count=n)
    counts = [(len(e) - 5) // 2 for e in elements]
    total = sum(counts)
    points = np.fromiter(chain.from_iterable(map(operator.itemgetter(slice(5, None)), elements)), np.float64,
                         count=2 * total) if all(len(e) == 5 + 2 * c for e, c in zip(elements, counts)) else None
    if points is None or min(counts) < 1 or not (FINITE.holds(score) and POSITION.holds(points)):
        return None
    cache = _ELEMENT_SKELETONS
    if len(cache) > 4096:
        cache.clear()
    parts = []
    for lab, c in zip(labels, counts):
        s = cache.get((keys, lab, c))
        if s is None:
            fields = {"label": _strip(lab), "score": b"", "points": b"[" + b",".join([_PAIR] * c) + b"]"}
            s = cache[(keys, lab, c)] = b"{" + b",".join(_strip(key) + b":" + fields[key] for key in keys) + b"}"
        parts.append(s)
    packed = (np.array(label_ids, dtype=np.int64), score, np.array(counts, dtype=np.int64), points.reshape(-1, 2))
    return packed, b",".join(parts)


def packed_from_bytes(text, tables: _Tables) -> _Packed | None:
    """The ``_Packed`` arrays of one sample's entry (its JSON text), or None where the plain route must decide
    (module docstring)."""
    if text.find(b"\\") >= 0:
        return None
    try:
        flat = orjson.loads(text.translate(_FLAT))
    except orjson.JSONDecodeError:
        return None
    try:
        return _packed(text, flat, tables)
    except (TypeError, ValueError, OverflowError, IndexError):
        # a value of another type where a number or a list sits in valid text (e.g. null, true): the
        # skeleton would not match either
        return None


def _packed(text, flat, tables: _Tables) -> _Packed | None:
    if type(flat) is not list:
        return None
    keys = [i for i, x in enumerate(flat) if type(x) is str]
    names = [flat[i] for i in keys]
    if len(set(names)) != len(names) or not _SECTIONS.issuperset(names):
        return None
    bounds = dict(zip(names, zip(keys, [*keys[1:], len(flat)])))
    if keys and keys[0] != 0 or (not keys and flat):
        return None
    plan = agents = elements = None
    skeleton = []
    for name in names:
        a, b = bounds[name]
        items = flat[a + 1:b]
        if name == "plan":
            if len(items) != NUM_STEPS * 2 or not all(type(x) in (int, float) for x in items):
                return None
            plan = np.fromiter(items, np.float64, count=NUM_STEPS * 2).reshape(NUM_STEPS, 2)
            if not POSITION.holds(plan):
                return None
            skeleton.append(b'"plan":' + _PLAN_SKELETON)
        else:
            if not items or set(map(type, items)) != {list} or not all(items):
                return None
            found = _agents(items, tables) if name == "agents" else _map(items, tables)
            if found is None:
                return None
            if name == "agents":
                agents = found[0]
            else:
                elements = found[0]
            skeleton.append(_strip(name) + b":[" + found[1] + b"]")
    expected = b"{" + b",".join(skeleton) + b"}"
    if text.translate(None, _NUMBER_OR_SPACE) != expected:
        return None
    return plan, agents, elements
