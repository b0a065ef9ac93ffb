"""The chunked predictions reader (members cut from the bytes, parsed in worker processes) gives exactly what the
plain full parse gives: the same arrays, the same errors in the same order, and it falls back where it cannot
apply."""
from __future__ import annotations

import json
import os
import math
import re
from pathlib import Path

import numpy as np
import pytest

from genad_eval import json_members, prediction_reader, predictions
from genad_eval.predictions import PredictionError, load_predictions

TOKENS = [f"{i:032x}" for i in range(1, 8)]          # 32-hex tokens like the shards'
KNOWN = set(TOKENS) | {"f" * 32}
EVALUATED = set(TOKENS)


def _agent(rng: np.random.Generator, modes: int = 3, attribute: str | None = None) -> dict:
    a = {"center": rng.normal(size=3).tolist(), "size": rng.uniform(0.5, 4, 3).tolist(),
         "yaw": float(rng.uniform(-3, 3)), "velocity": rng.normal(size=2).tolist(), "label": "pedestrian",
         "score": float(rng.uniform()), "trajectories": rng.normal(size=(modes, 6, 2)).tolist(),
         "trajectory_scores": rng.uniform(size=modes).tolist()}
    if attribute:
        a["attribute"] = attribute
    return a


def _doc(seed: int = 0, tokens=TOKENS) -> dict:
    rng = np.random.default_rng(seed)
    results = {}
    for i, t in enumerate(tokens):
        agents = [_agent(rng, modes=3, attribute="pedestrian.moving" if j % 2 else None) for j in range(5)]
        if i == 1:
            agents[2] = _agent(rng, modes=1)                  # a different number of modes: the agent-by-agent path
        if i == 2:
            agents = []
        elements = [{"label": ["divider", "boundary", "ped_crossing"][j % 3], "score": 0.5,
                     "points": rng.normal(size=(2 + j, 2)).tolist()} for j in range(4)]
        results[t] = {"plan": rng.normal(size=(6, 2)).tolist(), "agents": agents,
                      "map": [] if i == 3 else elements}
    results["f" * 32] = results[tokens[0]]                     # a known token that is not evaluated: ignored
    return {"meta": {"format": "genad.predictions", "version": 1, "method": "t", "frame": "lidar"}, "results": results}


def _write(tmp_path, doc, **dump) -> str:
    path = tmp_path / "predictions.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc, **dump))
    return str(path)


def _plain(path, **kw):
    """load_predictions through the plain full parse only."""
    chunked = predictions._read_chunked
    predictions._read_chunked = lambda *a, **k: None
    try:
        return load_predictions(path, KNOWN, EVALUATED, **kw)
    finally:
        predictions._read_chunked = chunked


def _chunked(path, workers: int = 2, chunk_bytes: int = 700, **kw):
    """load_predictions with the file cut into many small byte ranges."""
    return load_predictions(path, KNOWN, EVALUATED, workers=workers, chunk_bytes=chunk_bytes, **kw)


def _assert_same(a, b) -> None:
    (pa, ia), (pb, ib) = a, b
    assert ia == ib and pa.meta == pb.meta and pa.frame == pb.frame and pa.sections == pb.sections
    assert list(pa.results) == list(pb.results)
    for t in pa.results:
        x, y = pa.results[t], pb.results[t]
        np.testing.assert_array_equal(x.plan, y.plan)
        for f in ("center", "size_wlh", "yaw", "velocity", "label", "score"):
            u, v = getattr(x.agents, f), getattr(y.agents, f)
            assert u.dtype == v.dtype and u.shape == v.shape
            np.testing.assert_array_equal(u, v)
        assert x.agents.attribute == y.agents.attribute
        for f in ("trajectories", "trajectory_scores"):
            u, v = getattr(x.agents, f), getattr(y.agents, f)
            assert len(u) == len(v) and all(p.dtype == q.dtype and np.array_equal(p, q) for p, q in zip(u, v))
        np.testing.assert_array_equal(x.map.label, y.map.label)
        np.testing.assert_array_equal(x.map.score, y.map.score)
        assert len(x.map.points) == len(y.map.points)
        assert all(p.shape == q.shape and np.array_equal(p, q) for p, q in zip(x.map.points, y.map.points))


@pytest.mark.parametrize("workers, chunk_bytes", [(1, 700), (2, 700), (2, 1 << 20), (3, 97)])
def test_chunked_and_plain_reads_are_identical(tmp_path, workers, chunk_bytes):
    path = _write(tmp_path, _doc())
    assert predictions._read_chunked(Path(path), EVALUATED, workers, chunk_bytes) is not None
    chunked = _chunked(path, workers, chunk_bytes)
    _assert_same(chunked, _plain(path))
    p, info = chunked
    assert all(a.flags.writeable for a in (p.results[TOKENS[0]].plan, p.results[TOKENS[0]].agents.center,
                                           p.results[TOKENS[0]].agents.trajectories[0], p.results[TOKENS[0]].map.points[0]))
    assert info == {"missing": 0, "ignored": 1} and p.sections == ("plan", "agents", "map")
    assert p.results[TOKENS[1]].agents.trajectories[2].shape == (1, 6, 2)
    assert p.results[TOKENS[0]].agents.attribute == (None, "pedestrian.moving", None, "pedestrian.moving", None)
    assert p.results[TOKENS[2]].agents.trajectories == () and p.results[TOKENS[3]].map.points == ()


def test_arrays_come_back_pickled_where_there_is_no_shared_memory(tmp_path, monkeypatch):
    path = _write(tmp_path, _doc())
    shared = _chunked(path)
    monkeypatch.setattr(prediction_reader, "_SHARED_MEMORY", str(tmp_path / "absent"))
    _assert_same(_chunked(path), shared)
    _assert_same(shared, _plain(path))


def test_indented_and_spaced_files_take_the_chunked_path(tmp_path):
    for dump in ({"indent": 2}, {"separators": (" , ", " : ")}, {}):
        path = _write(tmp_path, _doc(), **dump)
        assert predictions._read_chunked(Path(path), EVALUATED, 2, 300) is not None
        _assert_same(_chunked(path, chunk_bytes=300), _plain(path))


@pytest.mark.parametrize("text", [
    lambda d: json.dumps({"results": d["results"], "meta": d["meta"]}),           # results first
    lambda d: json.dumps(d).replace(f'"{TOKENS[0]}"', '"\\u0030' + TOKENS[0][1:] + '"'),  # an escaped token
    lambda d: json.dumps(d).replace(":", ":\f", 1),                             # not JSON whitespace
    lambda d: json.dumps({**d, "extra": {}}),                                   # results not the last key
    lambda d: json.dumps({"meta": d["meta"], "results": {}}),                   # no member at all
])
def test_other_layouts_fall_back_to_the_plain_read(tmp_path, text):
    path = _write(tmp_path, text(_doc()))
    assert predictions._read_chunked(Path(path), EVALUATED, 2, 300) is None
    try:
        expected = _plain(path, allow_partial=True)
    except PredictionError as exc:
        with pytest.raises(PredictionError) as got:
            _chunked(path, chunk_bytes=300, allow_partial=True)
        assert str(got.value) == str(exc)
    else:
        _assert_same(_chunked(path, chunk_bytes=300, allow_partial=True), expected)


def _error(fn, *args, **kw) -> str:
    with pytest.raises(PredictionError) as exc:
        fn(*args, **kw)
    return str(exc.value)


def _mutated(mutate) -> dict:
    doc = _doc()
    mutate(doc["results"])
    return doc


# Each case: what is wrong, and the message both readers must give.
CASES = [
    (lambda r: r[TOKENS[4]].__setitem__("plan", [[0.0, 0.0]] * 5), rf"results\['{TOKENS[4]}'\]\.plan: expected shape \[6, 2\]"),
    (lambda r: r[TOKENS[4]]["agents"][3].__setitem__("label", "spaceship"), r"agents\[3\]\.label: unknown label 'spaceship'"),
    (lambda r: r[TOKENS[4]]["agents"][3].__setitem__("label", ["car"]), r"agents\[3\]\.label: unknown label \['car'\]"),
    (lambda r: r[TOKENS[4]]["agents"][1].__setitem__("trajectories", [[[0.0, 0.0]] * 6, [[0.0, 0.0]] * 5]),
     r"agents\[1\]\.trajectories: expected numbers of shape \[N, 6, 2\]"),
    (lambda r: r[TOKENS[4]]["agents"][1]["trajectories"][0].__setitem__(2, "12"), r"agents\[1\]\.trajectories\[0\]\[2\]: expected a list, got the string '12'"),
    (lambda r: r[TOKENS[4]]["agents"][1]["trajectories"][0][2].__setitem__(0, None), r"agents\[1\]\.trajectories\[0\]\[2\]\[0\]: expected a number, got null"),
    (lambda r: r[TOKENS[4]]["agents"][4].__setitem__("score", -0.1), r"agents\[4\]\.score: scores must be in \[0, 1\]"),
    (lambda r: r[TOKENS[4]]["agents"][4].__setitem__("size", [1.0, 0.0, 1.0]), r"agents\[4\]\.size\[1\]: sizes must be positive, got 0.0$"),
    (lambda r: r[TOKENS[4]]["agents"][0].__setitem__("attribute", "vehicle.flying"), r"agents\[0\]\.attribute: unknown"),
    (lambda r: r[TOKENS[4]]["agents"][0].pop("yaw"), r"agents\[0\]\.yaw: missing"),
    (lambda r: r[TOKENS[4]]["map"][2].__setitem__("points", []), r"map\[2\]\.points: expected shape \[N, 2\], got \[0\]"),
    (lambda r: r[TOKENS[4]]["map"][2].__setitem__("points", [[0.0, math.inf], [1.0, 1.0]]), r"map\[2\]\.points\[0\]\[1\]: NaN or inf"),
    (lambda r: r[TOKENS[4]]["map"][1].__setitem__("score", [0.5]), r"map\[1\]\.score: expected shape \[\]"),
    (lambda r: r[TOKENS[4]].__setitem__("occupancy", {"a" * 32: {}}), rf"results\['{TOKENS[4]}'\]: unknown field 'occupancy'"),
    (lambda r: r[TOKENS[4]].pop("map"), rf"results\['{TOKENS[4]}'\]: no 'map' although other samples have one"),
    (lambda r: r.__setitem__("e" * 32, r[TOKENS[0]]), r"results\['e{32}'\]: unknown sample token"),
    (lambda r: r.pop(TOKENS[5]), rf"results\['{TOKENS[5]}'\]: missing \(1 of 7 evaluated"),
]


@pytest.mark.parametrize("mutate, message", CASES)
def test_errors_from_workers_are_the_plain_read_s(tmp_path, mutate, message):
    path = _write(tmp_path, _mutated(mutate))
    expected = _error(_plain, path)
    assert expected.startswith(f"{path}: ") and re.search(message, expected)
    assert _error(_chunked, path, workers=2) == expected
    assert _error(_chunked, path, workers=1, chunk_bytes=1 << 20) == expected


def test_the_first_invalid_sample_in_token_order_is_reported_and_unknown_tokens_first(tmp_path):
    doc = _doc()
    doc["results"] = dict(reversed(list(doc["results"].items())))            # file order: last token first
    doc["results"][TOKENS[6]]["plan"] = [[math.nan, 0.0]] * 6                 # written as NaN (json.dumps)
    doc["results"][TOKENS[3]]["agents"][0]["label"] = "ufo"
    path = _write(tmp_path, doc)
    assert "NaN" in Path(path).read_text()
    message = _error(_chunked, path)
    assert message == _error(_plain, path) and f"results['{TOKENS[3]}'].agents[0].label" in message
    doc["results"]["e" * 32] = doc["results"][TOKENS[0]]
    path = _write(tmp_path, doc)
    message = _error(_chunked, path)
    assert message == _error(_plain, path) and "results['eeeeeeeeeeeeeeeeeeeeeeeeeeeeeeee']: unknown sample token" in message


@pytest.mark.parametrize("text", [
    lambda s: s[:len(s) // 2] + "]" + s[len(s) // 2 + 1:],                      # broken inside a member
    lambda s: s + " x",                                                         # trailing garbage
    lambda s: s.replace('"version": 1', '"version": 2'),                        # bad meta, valid JSON
    lambda s: s.replace('"version": 1', '"version": 2')[:-1],                   # bad meta and bad JSON: the JSON
])
def test_bad_json_and_meta_give_the_plain_read_s_error(tmp_path, text):
    path = _write(tmp_path, text(json.dumps(_doc())))
    assert _error(_chunked, path) == _error(_plain, path)


def test_allow_partial_and_missing_file(tmp_path):
    doc = _doc()
    del doc["results"][TOKENS[0]]
    path = _write(tmp_path, doc)
    _assert_same(_chunked(path, allow_partial=True), _plain(path, allow_partial=True))
    assert _chunked(path, allow_partial=True)[1] == {"missing": 1, "ignored": 1}
    assert "no such file" in _error(load_predictions, tmp_path / "none.json", KNOWN, EVALUATED, workers=2)


def test_member_values_cut_the_results_object_at_its_members(tmp_path):
    doc = {"meta": {"note": "a \"0123456789abcdef0123456789abcdef\": {"}, "results": {"a" * 32: {"x": [1, {}]},
                                                                                   "b" * 32: {}}}
    path = tmp_path / "d.json"
    path.write_text(json.dumps(doc))
    buf = json_members.open_map(path)
    head, first = json_members.read_head(buf)
    assert json.loads(head + b"}}") == {"meta": doc["meta"], "results": {}}
    pieces = [m for a, b in json_members.ranges(first, len(buf), 5) for m in json_members.member_values(buf, a, b)]
    assert [(t, json.loads(buf[a:b])) for t, a, b in pieces] == list(doc["results"].items())
    buf.close()


def _packed_equal(a, b) -> bool:
    return len(a) == len(b) and all(x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
                                    for x, y in zip(a, b))


@pytest.mark.parametrize("mutate, message", CASES[:13])
def test_whole_array_checks_accept_only_what_the_field_by_field_checks_accept(mutate, message):
    tables = predictions._tables()
    for token, entry in _doc()["results"].items():     # valid: the same arrays either way
        if token == TOKENS[1]:                          # modes differ between agents: agent by agent only
            assert predictions._agents_fast(entry["agents"], tables) is None
        elif entry["agents"]:
            assert _packed_equal(predictions._agents_fast(entry["agents"], tables),
                                 predictions._agents_exact(entry["agents"], "", tables))
        if entry["map"]:
            assert _packed_equal(predictions._map_fast(entry["map"], tables), predictions._map_exact(entry["map"], "", tables))
    entry = _mutated(mutate)["results"][TOKENS[4]]      # invalid: the whole-array check declines
    for section, fast, exact in (("agents", predictions._agents_fast, predictions._agents_exact),
                                 ("map", predictions._map_fast, predictions._map_exact)):
        try:
            exact(entry[section], "x", tables)
        except PredictionError:
            assert fast(entry[section], tables) is None


def test_nan_written_by_python_is_read_in_the_workers(tmp_path):
    doc = _doc()
    doc["results"][TOKENS[6]]["agents"][0]["yaw"] = math.inf
    path = _write(tmp_path, doc)
    read = predictions._read_chunked(Path(path), EVALUATED, 2, 700)
    assert read is not None and read[2][TOKENS[6]].endswith(f"results['{TOKENS[6]}'].agents[0].yaw: NaN or inf")


@pytest.mark.parametrize("workers, plain", [(2, False), (1, False), (2, True)])
def test_meanwhile_is_called_once_whichever_reader_reads(tmp_path, workers, plain):
    path = _write(tmp_path, _doc() if not plain else {"results": _doc()["results"], "meta": _doc()["meta"]})
    calls = []
    got = load_predictions(path, KNOWN, EVALUATED, workers=workers, chunk_bytes=700, meanwhile=lambda: calls.append(1))
    assert calls == [1]
    _assert_same(got, _plain(path))


def test_an_error_of_meanwhile_is_raised_and_leaves_no_shared_memory(tmp_path):
    path = _write(tmp_path, _doc())

    def fail():
        raise RuntimeError("ground truth unreadable")

    with pytest.raises(RuntimeError, match="ground truth unreadable"):
        load_predictions(path, KNOWN, EVALUATED, workers=2, chunk_bytes=700, meanwhile=fail)
    assert not list(Path(prediction_reader._SHARED_MEMORY).glob(f"genad-eval-{os.getpid()}-*"))


@pytest.mark.parametrize("compiled", [True, False])
def test_members_found_from_the_braces_are_those_of_every_colon(compiled, monkeypatch):
    import random

    if not compiled:                                  # the Python loop (no C compiler)
        monkeypatch.setattr(json_members, "_SCANNER", [None])
    rng = random.Random(3)
    pieces = [b"{", b"}", b":", b" ", b"\n", b"\t", b'"', b",", b"[", b"]", b"a", b"0", b"f"]
    for _ in range(3000):
        parts = [(b'"' + bytes(rng.choice(b"0123456789abcdef") for _ in range(32)) + b'"') if rng.random() < 0.2
                 else rng.choice(pieces) for _ in range(rng.randrange(1, 30))]
        text = b"".join(parts)
        start = rng.randrange(len(text) + 1)
        assert list(json_members._members(text, start)) == list(json_members._members_by_colon(text, start))
