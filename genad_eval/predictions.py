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

def _loads(data: bytes):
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
        return json.loads(data)


def load_predictions(path, known_tokens: set[str], evaluated_tokens: set[str],
                     allow_partial: bool = False) -> tuple[Predictions, dict]:
    """Read and validate a predictions file.

    ``known_tokens``: every sample token of the shards (a token outside them is an error);
    ``evaluated_tokens``: the tokens being scored (a missing one is an error unless ``allow_partial``).
    Returns the predictions of the evaluated tokens and a report {"missing": n, "ignored": n}.
    Errors (``PredictionError``) name the file, the sample token and the field; nothing is scored then.
    """
    from pathlib import Path

    from genad_data.classes import ATTRIBUTES, DETECTION_CLASSES, MAP_CLASSES

    path = Path(path)
    try:
        doc = _loads(path.read_bytes())
    except FileNotFoundError:
        raise PredictionError(f"{path}: no such file") from None
    except ValueError as exc:
        raise PredictionError(f"{path}: not a JSON file ({exc})") from None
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
    unknown = [t for t in results if t not in known_tokens]
    if unknown:
        raise PredictionError(f"{path}: results[{unknown[0]!r}]: unknown sample token (not in the shards)"
                              + (f"; {len(unknown) - 1} more" if len(unknown) > 1 else ""))
    missing = sorted(evaluated_tokens - set(results))
    if missing and not allow_partial:
        raise PredictionError(f"{path}: results[{missing[0]!r}]: missing ({len(missing)} of {len(evaluated_tokens)} "
                              f"evaluated samples are missing; --allow-partial scores the present ones)")
    labels = {c: i for i, c in enumerate(DETECTION_CLASSES)}
    map_labels = {c: i for i, c in enumerate(MAP_CLASSES)}
    parsed: dict[str, SamplePrediction] = {}
    present: dict[str, int] = {s: 0 for s in SECTIONS}
    for token in sorted(evaluated_tokens & set(results)):
        entry = results[token]
        where = f"{path}: results[{token!r}]"
        if not isinstance(entry, dict):
            raise PredictionError(f"{where}: expected an object")
        extra = set(entry) - set(SECTIONS)
        if extra:
            raise PredictionError(f"{where}: unknown field {sorted(extra)[0]!r} (expected {', '.join(SECTIONS)})")
        for s in SECTIONS:
            present[s] += s in entry
        parsed[token] = SamplePrediction(
            plan=_plan(entry["plan"], f"{where}.plan") if "plan" in entry else None,
            agents=_agents(entry["agents"], f"{where}.agents", labels, ATTRIBUTES) if "agents" in entry else None,
            map=_map(entry["map"], f"{where}.map", map_labels) if "map" in entry else None)
    n = len(parsed)
    partial = [s for s, c in present.items() if 0 < c < n]
    if partial:
        lacking = next(t for t, p in parsed.items() if getattr(p, partial[0]) is None)
        raise PredictionError(f"{path}: results[{lacking!r}]: no {partial[0]!r} although other samples have one")
    sections = tuple(s for s in SECTIONS if n and present[s] == n)
    return (Predictions(meta=meta, frame=frame, results=parsed, sections=sections),
            {"missing": len(missing), "ignored": len(set(results) - evaluated_tokens)})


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


def _agents(value, where: str, labels: dict, attributes: dict) -> AgentPredictions:
    if not isinstance(value, list):
        raise PredictionError(f"{where}: expected a list of agents")
    fields = ("center", "size", "yaw", "velocity", "label", "score", "trajectories", "trajectory_scores")
    for i, a in enumerate(value):
        if not isinstance(a, dict):
            raise PredictionError(f"{where}[{i}]: expected an object")
        for f in fields:
            if f not in a:
                raise PredictionError(f"{where}[{i}].{f}: missing")
    k = len(value)
    center = _array([a["center"] for a in value], (k, 3), f"{where}[*].center") if k else np.zeros((0, 3))
    size = _array([a["size"] for a in value], (k, 3), f"{where}[*].size") if k else np.zeros((0, 3))
    yaw = _array([a["yaw"] for a in value], (k,), f"{where}[*].yaw") if k else np.zeros(0)
    velocity = _array([a["velocity"] for a in value], (k, 2), f"{where}[*].velocity") if k else np.zeros((0, 2))
    score = _array([a["score"] for a in value], (k,), f"{where}[*].score") if k else np.zeros(0)
    label = np.empty(k, dtype=np.int64)
    attrs: list[str | None] = []
    for i, a in enumerate(value):
        if a["label"] not in labels:
            raise PredictionError(f"{where}[{i}].label: unknown label {a['label']!r}")
        label[i] = labels[a["label"]]
        attr = a.get("attribute")
        if attr is not None and attr not in attributes:
            raise PredictionError(f"{where}[{i}].attribute: unknown attribute {attr!r}")
        attrs.append(attr)
    trajectories, traj_scores = _trajectories(value, where)
    if k:  # locate the offending agent for a clearer message
        for name, arr in (("size", size), ("score", score)):
            bad = np.flatnonzero((arr <= 0).any(axis=-1) if name == "size" else (arr < 0) | (arr > 1))
            if bad.size:
                raise PredictionError(f"{where}[{bad[0]}].{name}: "
                                      + ("sizes must be positive" if name == "size" else "scores must be in [0, 1]"))
    return AgentPredictions(center, size, yaw, velocity, label, score, tuple(attrs), tuple(trajectories),
                            tuple(traj_scores))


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


def _map(value, where: str, labels: dict) -> MapPredictions:
    if not isinstance(value, list):
        raise PredictionError(f"{where}: expected a list of map elements")
    label = np.empty(len(value), dtype=np.int64)
    score = np.empty(len(value))
    points = []
    for i, e in enumerate(value):
        if not isinstance(e, dict):
            raise PredictionError(f"{where}[{i}]: expected an object")
        for f in ("label", "score", "points"):
            if f not in e:
                raise PredictionError(f"{where}[{i}].{f}: missing")
        if e["label"] not in labels:
            raise PredictionError(f"{where}[{i}].label: unknown label {e['label']!r}")
        label[i] = labels[e["label"]]
        score[i] = _array(e["score"], (), f"{where}[{i}].score")
        points.append(_array(e["points"], (-1, 2), f"{where}[{i}].points"))
    return MapPredictions(label, score, tuple(points))
