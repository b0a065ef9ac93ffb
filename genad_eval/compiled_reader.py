"""The compiled reader of one sample's JSON text: ``genad_eval/sample_reader.c``, built on first use
(``genad_eval.c_build``) and called through ctypes.

``packed_from_bytes(text, tables)`` returns the ``_Packed`` arrays of a sample's entry in ``results``, exactly
those of the plain route (``orjson.loads`` + ``prediction_format._sample``), or None where it cannot tell (the
caller then tries the skeleton reader, then the plain route). The C code parses the text once and writes every
number straight into arrays: no Python object per number or list (the skeleton reader's floor is ≈ 2.3 ms
per 300-agent sample just to make and convert its 30 000 Python floats). What it accepts, and why its numbers
are bit for bit orjson's, is in the C file's opening comment. The values are then checked on whole arrays with
the plain route's bounds (``Bound.holds``); any violation goes the other routes, which name the field.

Where the library cannot be built (no compiler, ``GENAD_EVAL_COMPILED=0``), ``available()`` is False and
``packed_from_bytes`` always returns None: every file is still read, by the skeleton reader and the plain route
(same results, slower). Call ``available()`` before forking workers, so that they inherit the loaded library.
"""
from __future__ import annotations

import ctypes

import numpy as np

from genad_eval import c_build
from genad_eval.prediction_format import FINITE, NUM_STEPS, POSITION, SCORE, SIZE, SPEED, YAW, _Packed, _Tables

_I64 = ctypes.POINTER(ctypes.c_int64)
_F64 = ctypes.POINTER(ctypes.c_double)


class _Vocab(ctypes.Structure):
    _fields_ = [("names", ctypes.c_char_p), ("starts", _I64), ("lengths", _I64), ("count", ctypes.c_int64)]


class _Out(ctypes.Structure):
    _fields_ = [(name, _F64) for name in ("plan", "center", "size", "velocity", "yaw", "score")] + \
               [(name, _I64) for name in ("label", "attribute", "modes")] + \
               [(name, _F64) for name in ("traj", "traj_scores")] + \
               [(name, _I64) for name in ("map_label", "map_count")] + \
               [(name, _F64) for name in ("map_score", "points")] + \
               [(name, ctypes.c_int64) for name in ("agent_cap", "mode_cap", "element_cap", "point_cap", "agents",
                                                    "total_modes", "elements", "total_points", "sections")]


_LIBRARY: ctypes.CDLL | None | bool = False       # False: not tried yet; None: unavailable


def available() -> bool:
    """Whether the compiled reader can be used (built and loaded on the first call)."""
    global _LIBRARY
    if _LIBRARY is False:
        lib = c_build.library("sample_reader")
        if lib is not None:
            lib.read_sample.restype = ctypes.c_int
            lib.read_sample.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.POINTER(_Out),
                                        ctypes.POINTER(_Vocab), ctypes.POINTER(_Vocab), ctypes.POINTER(_Vocab)]
        _LIBRARY = lib
    return _LIBRARY is not None


def _vocab(names) -> tuple[_Vocab, tuple]:
    """A C vocabulary of ``names`` (code i = names[i]) and the Python objects that keep its memory alive."""
    encoded = [n.encode() for n in names]
    joined = b"".join(encoded)
    lengths = np.array([len(e) for e in encoded], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    v = _Vocab(joined, starts.ctypes.data_as(_I64), lengths.ctypes.data_as(_I64), len(encoded))
    return v, (joined, starts, lengths)


class _Scratch:
    """Output buffers for texts of up to ``size`` bytes (reused from sample to sample), and the vocabularies."""

    def __init__(self, size: int, tables: _Tables):
        self.size = size
        doubles = size // 2 + 16           # every number takes at least 2 bytes (a digit and a separator)
        agents, elements = size // 64 + 1, size // 16 + 1
        self.arrays = {
            "plan": np.empty(12), "center": np.empty(3 * agents), "size": np.empty(3 * agents),
            "velocity": np.empty(2 * agents), "yaw": np.empty(agents), "score": np.empty(agents),
            "label": np.empty(agents, np.int64), "attribute": np.empty(agents, np.int64),
            "modes": np.empty(agents, np.int64), "traj": np.empty(doubles), "traj_scores": np.empty(doubles // 6),
            "map_label": np.empty(elements, np.int64), "map_count": np.empty(elements, np.int64),
            "map_score": np.empty(elements), "points": np.empty(doubles)}
        out = _Out()
        for name, a in self.arrays.items():
            setattr(out, name, a.ctypes.data_as(_I64 if a.dtype == np.int64 else _F64))
        out.agent_cap, out.element_cap = agents, elements
        out.mode_cap, out.point_cap = doubles // 12, doubles // 2
        self.out = out
        self.vocabs = [_vocab(sorted(tables.labels, key=tables.labels.get)), _vocab(tables.attribute_names[:-1]),
                       _vocab(sorted(tables.map_labels, key=tables.map_labels.get))]     # name of code i at i
        self.tables = tables


_SCRATCH: _Scratch | None = None


def _scratch(size: int, tables: _Tables) -> _Scratch:
    global _SCRATCH
    if _SCRATCH is None or _SCRATCH.size < size or _SCRATCH.tables != tables:
        _SCRATCH = _Scratch(max(size, 1 << 20), tables)
    return _SCRATCH


def packed_from_bytes(text: bytes, tables: _Tables) -> _Packed | None:
    """The ``_Packed`` arrays of one sample's entry (its JSON text, bytes), or None where the other routes must
    decide (module docstring)."""
    return packed_from_buffer(text, 0, len(text), tables) if type(text) is bytes else None


def packed_from_buffer(buf, start: int, end: int, tables: _Tables) -> _Packed | None:
    """``packed_from_bytes`` of the bytes [``start``, ``end``) of ``buf`` (bytes or a memory map: read in place,
    not copied)."""
    if not available() or not 0 <= start <= end:
        return None
    view = np.frombuffer(buf, dtype=np.uint8)
    if end > len(view):
        return None
    s = _scratch(end - start, tables)
    o, a = s.out, s.arrays
    labels, attributes, map_labels = (v for v, _ in s.vocabs)
    ok = _LIBRARY.read_sample(view.ctypes.data + start, end - start, ctypes.byref(o), ctypes.byref(labels),
                              ctypes.byref(attributes), ctypes.byref(map_labels))
    del view
    if not ok:
        return None
    plan = agents = elements = None
    if o.sections & 1:
        plan = a["plan"].reshape(NUM_STEPS, 2).copy()
        if not POSITION.holds(plan):
            return None
    if o.sections & 2:
        k, modes = o.agents, o.total_modes
        center, size = a["center"][:3 * k].reshape(k, 3).copy(), a["size"][:3 * k].reshape(k, 3).copy()
        velocity = a["velocity"][:2 * k].reshape(k, 2).copy()
        yaw, score = a["yaw"][:k].copy(), a["score"][:k].copy()
        traj = a["traj"][:2 * NUM_STEPS * modes].reshape(modes, NUM_STEPS, 2).copy()
        traj_scores = a["traj_scores"][:modes].copy()
        if not (POSITION.holds(center) and SIZE.holds(size) and SPEED.holds(velocity) and YAW.holds(yaw)
                and SCORE.holds(score) and POSITION.holds(traj) and FINITE.holds(traj_scores)):
            return None
        agents = (center, size, yaw, velocity, a["label"][:k].copy(), score, a["attribute"][:k].copy(),
                  a["modes"][:k].copy(), traj, traj_scores)
    if o.sections & 4:
        n, p = o.elements, o.total_points
        score, points = a["map_score"][:n].copy(), a["points"][:2 * p].reshape(p, 2).copy()
        if not (FINITE.holds(score) and POSITION.holds(points)):
            return None
        elements = (a["map_label"][:n].copy(), score, a["map_count"][:n].copy(), points)
    return plan, agents, elements
