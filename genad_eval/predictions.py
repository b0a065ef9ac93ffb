"""``predictions.json``: the one definition of the format the evaluator reads (see docs/predictions.md).

    {"meta": {"format": "genad.predictions", "version": 1, "method": "...", "frame": "ego" | "lidar",
              "uses_ego_status": false, "uses_gt_command": true},
     "results": {"<sample_token>": {"plan": [[x, y] × 6],
                                    "agents": [{"center": [x, y, z], "size": [w, l, h], "yaw": ..., "velocity": [vx, vy],
                                                "label": "car", "score": 0.9, "attribute": "vehicle.moving" (optional),
                                                "trajectories": [[[x, y] × 6] × K], "trajectory_scores": [K]}],
                                    "map": [{"label": "divider", "score": 0.8, "points": [[x, y], ...]}]}}}

``frame`` ``"ego"``: positions of the ego origin's path and everything else in the keyframe's ego frame;
``"lidar"``: the LiDAR origin's path and everything in the keyframe's LIDAR_TOP frame (as VAD/GenAD/UniAD
output). Positions are absolute in that frame; yaw counter-clockwise from the frame's +x; ``plan``,
``agents`` and ``map`` are each optional (the evaluator scores what is present).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FORMAT = "genad.predictions"
VERSION = 1
FRAMES = ("ego", "lidar")
NUM_STEPS = 6
SECTIONS = ("plan", "agents", "map")
#: Optional meta entry naming the shards the predictions were made from: {"path": "<as given>",
#: "manifest_sha256": "<hex of manifest.json's bytes>"} (``genad-eval score`` without ``--gt`` uses it).
META_SHARDS = "shards"


class PredictionError(ValueError):
    """An invalid predictions file; the message names the file, the sample token and the field."""


@dataclass(frozen=True)
class AgentPredictions:
    """The agents predicted for one sample (K agents) in the file's frame."""

    center: np.ndarray                   # (K, 3) m
    size_wlh: np.ndarray                 # (K, 3) m
    yaw: np.ndarray                      # (K,) rad
    velocity: np.ndarray                 # (K, 2) m/s
    label: np.ndarray                    # (K,) detection class id (genad_data.classes.DETECTION_CLASSES)
    score: np.ndarray                    # (K,)
    attribute: tuple[str | None, ...]    # (K,) nuScenes attribute name or None (assigned by the evaluator)
    trajectories: tuple[np.ndarray, ...]  # K arrays (modes, 6, 2): absolute positions
    trajectory_scores: tuple[np.ndarray, ...]  # K arrays (modes,)


@dataclass(frozen=True)
class MapPredictions:
    """The map elements predicted for one sample (L elements) in the file's frame."""

    label: np.ndarray                    # (L,) map class id (genad_data.classes.MAP_CLASSES)
    score: np.ndarray                    # (L,)
    points: tuple[np.ndarray, ...]       # L arrays (P_i, 2)


@dataclass(frozen=True)
class SamplePrediction:
    """What was predicted for one sample; a section that was not submitted is None."""

    plan: np.ndarray | None              # (6, 2) absolute positions
    agents: AgentPredictions | None
    map: MapPredictions | None


@dataclass(frozen=True)
class Predictions:
    """A validated predictions file."""

    meta: dict
    frame: str
    results: dict[str, SamplePrediction]
    sections: tuple[str, ...]            # the sections present in every sample


# ---------------------------------------------------------------------------------------------- loading
#
# Two readers give the same result (tested): the *chunked* reader cuts ``results`` into its members by scanning
# the bytes (genad_eval.json_members), parses and validates the members in ``workers`` forked processes (each
# member on its own, so no process ever holds the whole file as Python objects) and sends back only compact
# arrays (``_Packed``, through a file in shared memory where there is one); the *plain* reader parses the whole file at once. The chunked reader is used whenever it
# applies; the plain one when it does not (a file laid out otherwise, e.g. ``results`` before ``meta``, escaped
# tokens, or anything that is not valid JSON) and produces every error about the file as a whole. A sample is
# validated by the same function (``_sample``) in both, and errors are raised in the same order: the JSON, the
# document (meta), unknown tokens, missing tokens, then the first invalid sample in sorted token order.

#: A sample's predictions as compact arrays (what the chunked reader's workers send back): plan (6, 2) or None;
#: agents (center (K, 3), size (K, 3), yaw (K,), velocity (K, 2), label (K,), score (K,), attribute code (K,)
#: (-1 none), modes (K,), trajectories (sum modes, 6, 2), trajectory scores (sum modes,)) or None;
#: map (label (L,), score (L,), points per element (L,), points (sum points, 2)) or None.
_Packed = tuple

_AGENT_FIELDS = ("center", "size", "yaw", "velocity", "label", "score", "trajectories", "trajectory_scores")
_MAP_FIELDS = ("label", "score", "points")


@dataclass(frozen=True)
class _Tables:
    """Name → id lookups for validation."""

    labels: dict
    attributes: dict
    attribute_names: tuple      # code → name; code -1 (the last entry) → None
    map_labels: dict


def _tables() -> _Tables:
    from genad_data.classes import ATTRIBUTES, DETECTION_CLASSES, MAP_CLASSES

    return _Tables(labels={c: i for i, c in enumerate(DETECTION_CLASSES)}, attributes=ATTRIBUTES,
                   attribute_names=(*ATTRIBUTES, None), map_labels={c: i for i, c in enumerate(MAP_CLASSES)})


def _loads(data):
    """Parse JSON fast (orjson when installed); the standard library also reads the NaN / Infinity tokens
    that Python's json.dump writes, so that they are reported as NaN values in a named field."""
    import json
    try:
        import orjson
    except ImportError:
        return json.loads(data)
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(bytes(data) if isinstance(data, memoryview) else data)


class _NoGC:
    """Suspend the cyclic garbage collector: parsing creates millions of lists, and each collection would
    walk all of them (it triples the parse time); nothing parsed here forms cycles."""

    def __enter__(self):
        import gc
        self._was = gc.isenabled()
        gc.disable()

    def __exit__(self, *exc):
        import gc
        if self._was:
            gc.enable()


def load_predictions(path, known_tokens: set[str], evaluated_tokens: set[str], allow_partial: bool = False,
                     workers: int = 1, chunk_bytes: int | None = None) -> tuple[Predictions, dict]:
    """Read and validate a predictions file.

    ``known_tokens``: every sample token of the shards (a token outside them is an error);
    ``evaluated_tokens``: the tokens being scored (a missing one is an error unless ``allow_partial``).
    ``workers``: processes that parse and validate the samples; ``chunk_bytes``: bytes of the file per task
    (default: a quarter of the file per worker, 1 to 64 MiB). Returns the predictions of the evaluated tokens and
    a report {"missing": n, "ignored": n}. Errors (``PredictionError``) name the file, the sample token and the
    field; nothing is scored then.
    """
    from pathlib import Path

    path = Path(path)
    read = _read_chunked(path, evaluated_tokens, workers, chunk_bytes)
    if read is None:
        read = _read_plain(path, known_tokens, evaluated_tokens, allow_partial)
    head, keys, packed = read
    meta, frame, _ = _check_document(path, head)
    missing = _check_tokens(path, keys, known_tokens, evaluated_tokens, allow_partial)
    tables = _tables()
    parsed: dict[str, SamplePrediction] = {}
    present: dict[str, int] = {s: 0 for s in SECTIONS}
    with _NoGC():
        for token in sorted(evaluated_tokens & keys.keys()):
            p = packed[token]
            if isinstance(p, str):
                raise PredictionError(p)
            parsed[token] = sample = _unpack(p, tables)
            for s in SECTIONS:
                present[s] += getattr(sample, s) is not None
    n = len(parsed)
    partial = [s for s, c in present.items() if 0 < c < n]
    if partial:
        lacking = next(t for t, p in parsed.items() if getattr(p, partial[0]) is None)
        raise PredictionError(f"{path}: results[{lacking!r}]: no {partial[0]!r} although other samples have one")
    sections = tuple(s for s in SECTIONS if n and present[s] == n)
    return (Predictions(meta=meta, frame=frame, results=parsed, sections=sections),
            {"missing": len(missing), "ignored": len(keys.keys() - evaluated_tokens)})


def _check_document(path, doc) -> tuple[dict, str, dict]:
    """(meta, frame, results) of a parsed document, or the PredictionError of its first problem."""
    if not isinstance(doc, dict) or "meta" not in doc or "results" not in doc:
        raise PredictionError(f"{path}: expected an object with 'meta' and 'results'")
    meta, results = doc["meta"], doc["results"]
    if not isinstance(meta, dict):
        raise PredictionError(f"{path}: field 'meta' must be an object")
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise PredictionError(f"{path}: meta.format/version must be {FORMAT!r}/{VERSION}, got "
                              f"{meta.get('format')!r}/{meta.get('version')!r}")
    frame = meta.get("frame")
    if frame not in FRAMES:
        raise PredictionError(f"{path}: meta.frame must be one of {FRAMES}, got {frame!r}")
    if not isinstance(results, dict):
        raise PredictionError(f"{path}: field 'results' must be an object keyed by sample token")
    return meta, frame, results


def _check_tokens(path, keys: dict, known_tokens: set[str], evaluated_tokens: set[str],
                  allow_partial: bool) -> list[str]:
    """The evaluated tokens missing from ``keys`` (the file's tokens in file order), sorted; a PredictionError
    for an unknown token, or for a missing one unless ``allow_partial``."""
    unknown = [t for t in keys if t not in known_tokens]
    if unknown:
        raise PredictionError(f"{path}: results[{unknown[0]!r}]: unknown sample token (not in the shards)"
                              + (f"; {len(unknown) - 1} more" if len(unknown) > 1 else ""))
    missing = sorted(evaluated_tokens - keys.keys())
    if missing and not allow_partial:
        raise PredictionError(f"{path}: results[{missing[0]!r}]: missing ({len(missing)} of {len(evaluated_tokens)} "
                              f"evaluated samples are missing; --allow-partial scores the present ones)")
    return missing


def _read_plain(path, known_tokens: set[str], evaluated_tokens: set[str], allow_partial: bool
                ) -> tuple[dict, dict, dict]:
    """Parse the whole file; (the document without its results, the tokens in file order, token → ``_Packed``
    of every evaluated token). Raises as soon as something is wrong (the JSON, the document, the tokens, then
    the samples in sorted token order)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise PredictionError(f"{path}: no such file") from None
    if not data.rstrip().endswith(b"}"):
        # A truncated file fails only at its end; parsing it first would build nearly the whole document
        # (≈ 6 times the file size in memory) for nothing.
        raise PredictionError(f"{path}: not a JSON file of a predictions document (it does not end with the "
                              f"closing '}}' of an object; truncated?)")
    with _NoGC():
        try:
            doc = _loads(data)
        except ValueError as exc:
            raise PredictionError(f"{path}: not a JSON file ({exc})") from None
        del data
        _, _, results = _check_document(path, doc)
        keys = dict.fromkeys(results)
        _check_tokens(path, keys, known_tokens, evaluated_tokens, allow_partial)
        tables = _tables()
        packed = {}
        for token in sorted(evaluated_tokens & keys.keys()):
            packed[token] = _sample(results[token], f"{path}: results[{token!r}]", tables)
            results[token] = None       # free the parsed objects as we go
        head = {k: ({} if k == "results" else v) for k, v in doc.items()}
        del doc, results
    return head, keys, packed


#: (file name as errors print it, evaluated tokens, shared-memory folder or None) of the chunked read in
#: progress, read by forked workers.
_TASK: tuple[str, set[str], str | None] | None = None


def _read_chunked(path, evaluated_tokens: set[str], workers: int, chunk_bytes: int | None
                  ) -> tuple[dict, dict, dict] | None:
    """Like ``_read_plain`` (errors of a sample are returned as its message instead of raised), or None when
    the file cannot be read member by member (the caller then reads it plainly)."""
    from genad_eval import json_members

    buf = json_members.open_map(path)
    if buf is None:
        return None
    try:
        size, found = len(buf), json_members.read_head(buf)
    finally:
        buf.close()
    if found is None:
        return None
    head_bytes, first = found
    try:
        head = _loads(head_bytes + b"}}")
    except ValueError:
        return None
    if chunk_bytes is None:     # 4 tasks per worker (balance), 1 to 64 MiB each (a small file: one, here)
        chunk_bytes = max(1 << 20, min(64 << 20, -(-(size - first) // (4 * max(1, workers)))))
    spans = json_members.ranges(first, size, -(-(size - first) // chunk_bytes))
    with _NoGC():
        return _run_spans(spans, workers, evaluated_tokens, str(path), head)


def _run_spans(spans: list[tuple[int, int]], workers: int, evaluated_tokens: set[str], name: str, head: dict
               ) -> tuple[dict, dict, dict] | None:
    """``_read_chunked``'s result from reading ``spans`` of the file in ``workers`` processes (their arrays
    come back through files in shared memory where there is one, else pickled)."""
    import multiprocessing
    import os
    import tempfile

    global _TASK
    packed: dict[str, _Packed | str | None] = {}
    shared = None
    try:
        if workers > 1 and len(spans) > 1 and "fork" in multiprocessing.get_all_start_methods():
            if os.path.isdir(_SHARED_MEMORY) and os.access(_SHARED_MEMORY, os.W_OK):
                shared = tempfile.TemporaryDirectory(dir=_SHARED_MEMORY, prefix="genad-eval-")
            _TASK = (name, evaluated_tokens, shared.name if shared else None)
            with multiprocessing.get_context("fork").Pool(min(workers, len(spans))) as pool:
                for members in pool.imap(_read_span_for_parent, spans):
                    if members is None:
                        return None
                    packed.update(_received(members))
        else:
            _TASK = (name, evaluated_tokens, None)
            for span in spans:
                members = _read_span(span)
                if members is None:
                    return None
                packed.update(members)
    finally:
        _TASK = None
        if shared is not None:
            shared.cleanup()
    keys = dict.fromkeys(packed)
    return head, keys, {t: p for t, p in packed.items() if p is not None}


#: Where workers leave their arrays for the parent (a memory file system; absent outside Linux).
_SHARED_MEMORY = "/dev/shm"
_ALIGN = 64


def _read_span_for_parent(span: tuple[int, int]):
    """``_read_span`` in a worker: the arrays written to one file in the shared-memory folder of ``_TASK``
    and replaced by (offset, dtype, shape), so that the parent maps them instead of unpickling copies; the
    plain result where there is no such folder or the file cannot be written."""
    import os
    import tempfile

    members = _read_span(span)
    folder = _TASK[2]
    if members is None or folder is None:
        return members
    arrays: list[np.ndarray] = []

    def ref(a: np.ndarray) -> tuple:
        arrays.append(np.ascontiguousarray(a))
        return ("array", len(arrays) - 1)

    encoded = [(t, p if p is None or isinstance(p, str) else _map_arrays(p, ref)) for t, p in members]
    layout, offset = [], 0
    for a in arrays:
        layout.append((offset, a.dtype.str, a.shape))
        offset += -(-a.nbytes // _ALIGN) * _ALIGN
    try:
        fd, path = tempfile.mkstemp(dir=folder)
        with os.fdopen(fd, "wb") as fh:
            for (start, _, _), a in zip(layout, arrays):
                fh.seek(start)
                fh.write(memoryview(a).cast("B") if a.nbytes else b"")
            fh.truncate(offset)
    except OSError:                      # e.g. the memory file system is full: send the arrays themselves
        return members
    return ("shared", path, offset, layout, encoded)


def _received(result) -> list[tuple[str, _Packed | str | None]]:
    """A worker's ``_read_span_for_parent`` result with its arrays mapped from the shared-memory file (the
    file is removed at once; the memory stays until the arrays are freed)."""
    import mmap
    import os

    if not (isinstance(result, tuple) and result and result[0] == "shared"):
        return result
    _, path, size, layout, encoded = result
    buf = None
    if size:
        with open(path, "rb") as fh:
            buf = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY)    # private: writable arrays, no copy
    os.unlink(path)

    def array(ref: tuple) -> np.ndarray:
        start, dtype, shape = layout[ref[1]]
        count = int(np.prod(shape, dtype=np.int64))
        if count == 0:
            return np.empty(shape, dtype=dtype)
        return np.frombuffer(buf, dtype=dtype, count=count, offset=start).reshape(shape)

    return [(t, p if p is None or isinstance(p, str) else _map_arrays(p, array, encoded_refs=True))
            for t, p in encoded]


def _map_arrays(obj, fn, encoded_refs: bool = False):
    """``obj`` (nested tuples of arrays and None, as ``_Packed``) with ``fn`` applied to each array (to each
    ("array", index) reference when ``encoded_refs``)."""
    if obj is None:
        return None
    if encoded_refs and isinstance(obj, tuple) and len(obj) == 2 and obj[0] == "array":
        return fn(obj)
    if isinstance(obj, tuple):
        return tuple(_map_arrays(x, fn, encoded_refs) for x in obj)
    return fn(obj) if not encoded_refs else obj


def _read_span(span: tuple[int, int]) -> list[tuple[str, _Packed | str | None]] | None:
    """(token, ``_Packed`` or the error message; None for a token that is not evaluated) of every member whose
    key starts in the byte range ``span`` of the file of ``_TASK``; None when the range cannot be read member
    by member."""
    from genad_eval import json_members

    name, evaluated, _ = _TASK
    tables = _tables()
    out: list[tuple[str, _Packed | str | None]] = []
    buf = json_members.open_map(name)
    if buf is None:
        return None
    try:
        with _NoGC(), memoryview(buf) as whole:
            for member in json_members.member_values(buf, *span):
                if member is None:
                    return None
                token, start, end = member
                with whole[start:end] as value:
                    try:
                        entry = _loads(value)
                    except ValueError:
                        return None
                json_members.release(buf, start, end)
                if token not in evaluated:
                    out.append((token, None))
                    continue
                try:
                    out.append((token, _sample(entry, f"{name}: results[{token!r}]", tables)))
                except PredictionError as exc:
                    out.append((token, str(exc)))
                del entry
    finally:
        buf.close()
    return out


# ---------------------------------------------------------------------------------------------- one sample

def _sample(entry, where: str, tables: _Tables) -> _Packed:
    """The ``_Packed`` arrays of one sample's entry, or the PredictionError of its first problem."""
    if not isinstance(entry, dict):
        raise PredictionError(f"{where}: expected an object")
    extra = set(entry) - set(SECTIONS)
    if extra:
        raise PredictionError(f"{where}: unknown field {min(extra)!r} (expected {', '.join(SECTIONS)})")
    return (_plan(entry["plan"], f"{where}.plan") if "plan" in entry else None,
            _agents(entry["agents"], f"{where}.agents", tables) if "agents" in entry else None,
            _map(entry["map"], f"{where}.map", tables) if "map" in entry else None)


def _unpack(p: _Packed, tables: _Tables) -> SamplePrediction:
    """The SamplePrediction of ``_Packed`` arrays (the per-agent / per-element arrays are views)."""
    plan, agents, elements = p
    a = m = None
    if agents is not None:
        center, size, yaw, velocity, label, score, attr, modes, traj, traj_scores = agents
        k = len(modes)
        if k and modes.min() == modes.max():
            trajectories, scores = tuple(traj.reshape(k, -1, NUM_STEPS, 2)), tuple(traj_scores.reshape(k, -1))
        else:
            trajectories, scores = _split(traj, modes), _split(traj_scores, modes)
        a = AgentPredictions(center, size, yaw, velocity, label, score,
                             tuple(map(tables.attribute_names.__getitem__, attr.tolist())), trajectories, scores)
    if elements is not None:
        label, score, counts, points = elements
        m = MapPredictions(label, score, _split(points, counts))
    return SamplePrediction(plan=plan, agents=a, map=m)


def _split(flat: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, ...]:
    """``flat`` (sum counts, ...) cut into len(counts) consecutive views of ``counts`` rows."""
    ends = np.cumsum(counts).tolist()
    return tuple(flat[a:b] for a, b in zip([0, *ends[:-1]], ends))


def _array(value, shape: tuple, where: str) -> np.ndarray:
    """A finite float array of ``shape`` (-1 = any length) or a PredictionError naming ``where``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PredictionError(f"{where}: expected numbers of shape {_fmt(shape)}") from None
    if arr.ndim != len(shape) or any(s != -1 and a != s for a, s in zip(arr.shape, shape)):
        raise PredictionError(f"{where}: expected shape {_fmt(shape)}, got {list(arr.shape)}")
    if not np.isfinite(arr).all():
        raise PredictionError(f"{where}: NaN or inf")
    return arr


def _fmt(shape: tuple) -> str:
    return "[" + ", ".join("N" if s == -1 else str(s) for s in shape) + "]"


def _plan(value, where: str) -> np.ndarray:
    return _array(value, (NUM_STEPS, 2), where)


def _numbers(leaves, count: int) -> np.ndarray | None:
    """``count`` finite float64 numbers from an iterable of JSON leaves, or None when a leaf is not a number
    or not finite (the exact path then names the field)."""
    try:
        arr = np.fromiter(leaves, dtype=np.float64, count=count)
    except (TypeError, ValueError, OverflowError):
        return None
    return arr if np.isfinite(arr).all() else None


def _lists_of(items: list, length: int | None) -> bool:
    """Every item a JSON array (of ``length`` entries when given, of at least one otherwise)."""
    if set(map(type, items)) != {list}:
        return False
    lengths = set(map(len, items))
    return lengths == {length} if length is not None else 0 not in lengths


def _agents(value, where: str, tables: _Tables) -> _Packed:
    """The packed agents of a sample: all at once where every check passes on whole arrays (the usual case),
    else agent by agent, which names the first agent and field at fault."""
    fast = _agents_fast(value, tables) if isinstance(value, list) and value else None
    return fast if fast is not None else _agents_exact(value, where, tables)


def _agents_fast(value: list, tables: _Tables) -> _Packed | None:
    """The packed agents, or None unless every agent is valid and has the same number of modes (it accepts
    nothing that ``_agents_exact`` rejects, and gives the same arrays)."""
    from itertools import chain

    k = len(value)
    if set(map(type, value)) != {dict} or not all(map(set(_AGENT_FIELDS).issubset, value)):
        return None
    try:
        center = _array([a["center"] for a in value], (k, 3), "")
        size = _array([a["size"] for a in value], (k, 3), "")
        yaw = _array([a["yaw"] for a in value], (k,), "")
        velocity = _array([a["velocity"] for a in value], (k, 2), "")
        score = _array([a["score"] for a in value], (k,), "")
        label = np.fromiter((tables.labels.get(a["label"], -1) for a in value), dtype=np.int64, count=k)
        codes = {name: i for i, name in enumerate(tables.attribute_names)}    # None → the last code
        attr = np.fromiter((codes.get(a.get("attribute"), -2) for a in value), dtype=np.int64, count=k)
    except (PredictionError, TypeError):      # TypeError: an unhashable label or attribute
        return None
    if (label < 0).any() or (attr == -2).any() or (size <= 0).any() or (score < 0).any() or (score > 1).any():
        return None
    attr[attr == len(tables.attribute_names) - 1] = -1
    trajs = [a["trajectories"] for a in value]
    if not _lists_of(trajs, None) or len(set(map(len, trajs))) != 1:
        return None
    m = len(trajs[0])
    modes = list(chain.from_iterable(trajs))
    if not _lists_of(modes, NUM_STEPS):
        return None
    steps = list(chain.from_iterable(modes))
    if not _lists_of(steps, 2):
        return None
    traj = _numbers(chain.from_iterable(steps), k * m * NUM_STEPS * 2)
    scores = [a["trajectory_scores"] for a in value]
    if traj is None or not _lists_of(scores, m):
        return None
    traj_scores = _numbers(chain.from_iterable(scores), k * m)
    if traj_scores is None:
        return None
    return (center, size, yaw, velocity, label, score, attr, np.full(k, m, dtype=np.int64),
            traj.reshape(k * m, NUM_STEPS, 2), traj_scores)


def _check_objects(value, where: str, what: str, fields: tuple[str, ...]) -> None:
    """``value`` is a list of objects that each carry ``fields``; else the error naming the item and the field."""
    if not isinstance(value, list):
        raise PredictionError(f"{where}: expected a list of {what}")
    for i, item in enumerate(value):
        if not isinstance(item, dict):
            raise PredictionError(f"{where}[{i}]: expected an object")
        for f in fields:
            if f not in item:
                raise PredictionError(f"{where}[{i}].{f}: missing")


def _agents_exact(value, where: str, tables: _Tables) -> _Packed:
    """The packed agents, checked agent by agent (the messages name the agent and the field)."""
    _check_objects(value, where, "agents", _AGENT_FIELDS)
    k = len(value)
    center = _array([a["center"] for a in value], (k, 3), f"{where}[*].center") if k else np.zeros((0, 3))
    size = _array([a["size"] for a in value], (k, 3), f"{where}[*].size") if k else np.zeros((0, 3))
    yaw = _array([a["yaw"] for a in value], (k,), f"{where}[*].yaw") if k else np.zeros(0)
    velocity = _array([a["velocity"] for a in value], (k, 2), f"{where}[*].velocity") if k else np.zeros((0, 2))
    score = _array([a["score"] for a in value], (k,), f"{where}[*].score") if k else np.zeros(0)
    label = np.empty(k, dtype=np.int64)
    attr = np.empty(k, dtype=np.int64)
    codes = {name: i for i, name in enumerate(tables.attribute_names[:-1])}
    for i, a in enumerate(value):
        if not _hashable(a["label"]) or a["label"] not in tables.labels:
            raise PredictionError(f"{where}[{i}].label: unknown label {a['label']!r}")
        label[i] = tables.labels[a["label"]]
        name = a.get("attribute")
        if name is not None and (not _hashable(name) or name not in tables.attributes):
            raise PredictionError(f"{where}[{i}].attribute: unknown attribute {name!r}")
        attr[i] = -1 if name is None else codes[name]
    trajectories, traj_scores = _trajectories(value, where)
    if k:  # locate the offending agent for a clearer message
        for field, arr in (("size", size), ("score", score)):
            bad = np.flatnonzero((arr <= 0).any(axis=-1) if field == "size" else (arr < 0) | (arr > 1))
            if bad.size:
                raise PredictionError(f"{where}[{bad[0]}].{field}: "
                                      + ("sizes must be positive" if field == "size" else "scores must be in [0, 1]"))
    modes = np.array([len(t) for t in trajectories], dtype=np.int64)
    return (center, size, yaw, velocity, label, score, attr, modes,
            np.concatenate(trajectories) if k else np.zeros((0, NUM_STEPS, 2)),
            np.concatenate(traj_scores) if k else np.zeros(0))


def _hashable(x) -> bool:
    return not isinstance(x, (list, dict))


def _trajectories(agents: list, where: str) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Every agent's (modes, 6, 2) trajectories and (modes,) scores; all agents at once when they have the
    same number of modes (the usual case), agent by agent otherwise or to name the agent at fault."""
    if not agents:
        return (), ()
    try:
        traj = np.asarray([a["trajectories"] for a in agents], dtype=np.float64)
        scores = np.asarray([a["trajectory_scores"] for a in agents], dtype=np.float64)
        uniform = (traj.ndim == 4 and traj.shape[2:] == (NUM_STEPS, 2) and scores.shape == traj.shape[:2]
                   and np.isfinite(traj).all() and np.isfinite(scores).all())
    except (TypeError, ValueError):
        uniform = False
    if uniform:
        return tuple(traj), tuple(scores)
    trajectories, traj_scores = [], []
    for i, a in enumerate(agents):
        t = _array(a["trajectories"], (-1, NUM_STEPS, 2), f"{where}[{i}].trajectories")
        trajectories.append(t)
        traj_scores.append(_array(a["trajectory_scores"], (len(t),), f"{where}[{i}].trajectory_scores"))
    return tuple(trajectories), tuple(traj_scores)


def _map(value, where: str, tables: _Tables) -> _Packed:
    """The packed map elements of a sample: all at once where every check passes on whole arrays, else
    element by element, which names the first element and field at fault."""
    fast = _map_fast(value, tables) if isinstance(value, list) and value else None
    return fast if fast is not None else _map_exact(value, where, tables)


def _map_fast(value: list, tables: _Tables) -> _Packed | None:
    """The packed map elements, or None unless every element is valid (accepts nothing that ``_map_exact``
    rejects, and gives the same arrays)."""
    from itertools import chain

    n = len(value)
    if set(map(type, value)) != {dict} or not all(map(set(_MAP_FIELDS).issubset, value)):
        return None
    try:
        label = np.fromiter((tables.map_labels.get(e["label"], -1) for e in value), dtype=np.int64, count=n)
        score = _array([e["score"] for e in value], (n,), "")
    except (PredictionError, TypeError):
        return None
    if (label < 0).any():
        return None
    lines = [e["points"] for e in value]
    if not _lists_of(lines, None):
        return None
    points = list(chain.from_iterable(lines))
    if not _lists_of(points, 2):
        return None
    flat = _numbers(chain.from_iterable(points), 2 * len(points))
    if flat is None:
        return None
    return label, score, np.fromiter(map(len, lines), dtype=np.int64, count=n), flat.reshape(-1, 2)


def _map_exact(value, where: str, tables: _Tables) -> _Packed:
    """The packed map elements, checked element by element (the messages name the element and the field)."""
    _check_objects(value, where, "map elements", _MAP_FIELDS)
    label = np.empty(len(value), dtype=np.int64)
    score = np.empty(len(value))
    points = []
    for i, e in enumerate(value):
        if not _hashable(e["label"]) or e["label"] not in tables.map_labels:
            raise PredictionError(f"{where}[{i}].label: unknown label {e['label']!r}")
        label[i] = tables.map_labels[e["label"]]
        score[i] = _array(e["score"], (), f"{where}[{i}].score")
        points.append(_array(e["points"], (-1, 2), f"{where}[{i}].points"))
    counts = np.array([len(p) for p in points], dtype=np.int64)
    return label, score, counts, np.concatenate(points) if points else np.zeros((0, 2))
