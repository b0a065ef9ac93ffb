"""The skeleton reader of one sample (genad_eval/prediction_skeleton.py) gives exactly the arrays of the plain
route (orjson + ``prediction_format._sample``) or declines; it never accepts a text the plain route refuses or
reads differently. Checked on valid samples in many layouts and on thousands of random mutations of them."""
from __future__ import annotations

import json
import random

import numpy as np
import orjson
import pytest

from genad_eval.prediction_format import PredictionError, _loads, _sample, _tables
from genad_eval.prediction_skeleton import packed_from_bytes

TABLES = _tables()
LABELS = ["car", "truck", "bus", "pedestrian", "traffic_cone", "barrier", "bicycle"]
ATTRIBUTES = [None, "vehicle.moving", "pedestrian.standing", "cycle.without_rider"]


def _agent(rng: np.random.Generator, modes: int, order: list[str] | None = None) -> dict:
    a = {"center": rng.normal(0, 20, 3).tolist(), "size": rng.uniform(0.2, 5, 3).tolist(),
         "yaw": float(rng.uniform(-3, 3)), "velocity": rng.normal(0, 3, 2).tolist(),
         "label": LABELS[int(rng.integers(len(LABELS)))], "score": float(rng.uniform()),
         "trajectories": rng.normal(0, 20, (modes, 6, 2)).tolist(), "trajectory_scores": rng.uniform(size=modes).tolist()}
    attribute = ATTRIBUTES[int(rng.integers(len(ATTRIBUTES)))]
    if attribute is not None:
        a["attribute"] = attribute
    if order:
        a = {k: a[k] for k in order if k in a} | {k: v for k, v in a.items() if k not in order}
    return a


def _entry(seed: int, agents: int = 5, elements: int = 4, modes: int = 3, shuffle: bool = False) -> dict:
    rng = np.random.default_rng(seed)
    order = None
    if shuffle:
        order = ["center", "size", "yaw", "velocity", "label", "score", "attribute", "trajectories",
                 "trajectory_scores"]
        random.Random(seed).shuffle(order)
    entry = {"plan": rng.normal(0, 5, (6, 2)).tolist(),
             "agents": [_agent(rng, modes, order) for _ in range(agents)],
             "map": [{"label": ["divider", "ped_crossing", "boundary"][j % 3], "score": float(rng.normal()),
                      "points": rng.normal(0, 10, (1 + j % 5, 2)).tolist()} for j in range(elements)]}
    if shuffle:
        keys = list(entry)
        random.Random(seed + 1).shuffle(keys)
        entry = {k: entry[k] for k in keys}
        for e in entry["map"]:
            if seed % 2:
                e["score"] = e.pop("score")          # score before points, label first
                e["points"] = e.pop("points")
            else:
                e.pop("label")
                e["label"] = "divider"                # label after score: points must stay last
                e["points"] = e.pop("points")
    return entry


def _plain(text: bytes):
    """The plain route: the packed arrays or the PredictionError message; "not JSON" where it is not JSON."""
    try:
        entry = _loads(text)
    except ValueError:
        return "not JSON"
    try:
        return _sample(entry, "x", TABLES)
    except PredictionError as exc:
        return str(exc)


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
            and np.array_equal(np.signbit(a), np.signbit(b)))


def _dumps(entry, style: str) -> bytes:
    if style == "orjson":
        return orjson.dumps(entry)
    if style == "compact":
        return json.dumps(entry, separators=(",", ":")).encode()
    if style == "default":
        return json.dumps(entry).encode()
    return json.dumps(entry, indent=2).encode()


@pytest.mark.parametrize("style", ["orjson", "compact", "default", "indent"])
@pytest.mark.parametrize("seed", range(6))
def test_valid_samples_are_read_exactly_as_the_plain_route_reads_them(style, seed):
    for entry in (_entry(seed), _entry(seed, shuffle=True), _entry(seed, agents=1, elements=1, modes=1),
                  _entry(seed, modes=6)):
        text = _dumps(entry, style)
        fast = packed_from_bytes(text, TABLES)
        assert fast is not None, text[:200]
        assert _same(fast, _plain(text))


def test_sections_may_be_absent_and_numbers_written_in_every_json_form():
    entry = _entry(3)
    for keep in ([], ["plan"], ["agents"], ["map"], ["map", "plan"]):
        text = orjson.dumps({k: entry[k] for k in keep})
        assert _same(packed_from_bytes(text, TABLES), _plain(text))
    # integers (-0 is the integer 0: +0.0 as in the plain route), exponents, -0.0, many digits
    text = (b'{"plan":[[-0,0],[-0.0,1E2],[1e-3,-2.5E+1],[3,4],[12345678901234567890e-20,0.1000000000000000055511],'
            b'[5,6]]}')
    fast = packed_from_bytes(text, TABLES)
    assert fast is not None and _same(fast, _plain(text))
    assert not np.signbit(fast[0][0, 0]) and np.signbit(fast[0][1, 0])


@pytest.mark.parametrize("text", [
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,"12"]]}',                       # a string
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,true]]}',                       # a boolean
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,null]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,NaN]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1e400]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1e5]]}',                        # beyond MAX_COORDINATE
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,123456789012345678901234567890]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11]]}',                            # shapes
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10]]}',
    b'{"plan":[[1,2,3],[4],[5,6],[7,8],[9,10],[11,12]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[[11,12]]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]],"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}',
    b'{"pl\\u0061n":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}',                   # an escape
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]],"extra":1}',
    b'{"agents":[],"map":[]}',
    b'[{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}]',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1 2]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}x',
])
def test_unusual_or_invalid_texts_go_the_plain_route(text):
    assert packed_from_bytes(text, TABLES) is None


def test_agents_and_elements_out_of_the_usual_are_left_to_the_plain_route():
    base = _entry(1)
    cases = []
    for change in ("null attribute", "extra field", "repeated key", "mixed modes", "unknown label", "bool score",
                   "points first", "no points", "huge yaw", "score above 1"):
        e = json.loads(json.dumps(base))
        a, m = e["agents"][0], e["map"][0]
        if change == "null attribute":
            a["attribute"] = None
        elif change == "extra field":
            a["note"] = "x"
        elif change == "mixed modes":
            a["trajectories"], a["trajectory_scores"] = a["trajectories"][:1], a["trajectory_scores"][:1]
        elif change == "unknown label":
            a["label"] = "cart"
        elif change == "bool score":
            a["score"] = True
        elif change == "points first":
            e["map"][0] = {"points": m["points"], "label": m["label"], "score": m["score"]}
        elif change == "no points":
            m["points"] = []
        elif change == "huge yaw":
            a["yaw"] = 1e3
        elif change == "score above 1":
            a["score"] = 1.5
        text = orjson.dumps(e)
        if change == "repeated key":
            text = text.replace(b'"yaw":', b'"yaw":0.5,"yaw":', 1)
        cases.append(text)
    for text in cases:
        assert packed_from_bytes(text, TABLES) is None, text[:300]


_INSERTS = [b"0", b"1", b"-", b"+", b".", b"e", b"E", b",", b"[", b"]", b"{", b"}", b":", b'"', b" ", b"\n",
            b"true", b"null", b"1e400", b"-0", b"x", b"\\", b"00", b"9.", b"a"]


def check_random_mutations(read, seed: int, trials: int) -> None:
    """Mutate small valid samples at random (inserted, deleted, replaced bytes): ``read(text)`` must either decline
    (None) or give exactly what the plain route reads; enough mutations inside numbers stay valid to be read."""
    rng = random.Random(seed)
    texts = [orjson.dumps(_entry(s, agents=2, elements=2, modes=1 + s % 2, shuffle=s % 3 == 0)) for s in range(8)]
    accepted = 0
    for trial in range(trials):
        text = bytearray(texts[trial % len(texts)])
        for _ in range(rng.choice((1, 1, 2, 3))):
            i = rng.randrange(len(text) + 1)
            kind = rng.random()
            if kind < 0.4:
                text[i:i] = rng.choice(_INSERTS)
            elif kind < 0.7 and i < len(text):
                del text[i:i + rng.choice((1, 1, 2))]
            elif i < len(text):
                text[i:i + 1] = rng.choice(_INSERTS)
        text = bytes(text)
        fast = read(text)
        if fast is not None:
            accepted += 1
            plain = _plain(text)
            assert not isinstance(plain, str), (text, plain)
            assert _same(fast, plain), text
    assert accepted > 100            # mutations inside numbers that leave valid numbers are read


def test_random_mutations_are_read_exactly_or_declined():
    check_random_mutations(lambda text: packed_from_bytes(text, TABLES), seed=7, trials=6000)
