"""The compiled reader of one sample (genad_eval/compiled_reader.py, genad_eval/sample_reader.c) gives exactly the
arrays of the plain route (orjson + ``prediction_format._sample``) or declines; it never accepts a text the plain
route refuses or reads differently. Checked on valid samples in many layouts, on numbers written in every JSON
form (correct rounding: halfway cases, many digits, exponents), and on thousands of random mutations."""
from __future__ import annotations

import json
import struct
from decimal import Decimal

import numpy as np
import orjson
import pytest

from genad_eval import compiled_reader
from genad_eval.prediction_reader import read_chunked
from tests.genad_eval.test_prediction_skeleton import TABLES, _dumps, _entry, _plain, _same, check_random_mutations

pytestmark = pytest.mark.skipif(not compiled_reader.available(), reason="no C compiler: the compiled reader is off")


def read(text: bytes):
    return compiled_reader.packed_from_bytes(text, TABLES)


@pytest.mark.parametrize("style", ["orjson", "compact", "default", "indent"])
@pytest.mark.parametrize("seed", range(6))
def test_valid_samples_are_read_exactly_as_the_plain_route_reads_them(style, seed):
    for entry in (_entry(seed), _entry(seed, shuffle=True), _entry(seed, agents=1, elements=1, modes=1),
                  _entry(seed, modes=6)):
        text = _dumps(entry, style)
        fast = read(text)
        assert fast is not None, text[:200]
        assert _same(fast, _plain(text))


def test_sections_may_be_absent_and_agents_may_differ_in_modes_and_key_order():
    entry = _entry(3)
    for keep in (["plan"], ["agents"], ["map"], ["map", "plan"]):
        text = orjson.dumps({k: entry[k] for k in keep})
        assert _same(read(text), _plain(text))
    e = json.loads(json.dumps(entry))
    a = e["agents"][1]
    a["trajectories"], a["trajectory_scores"] = a["trajectories"][:1], a["trajectory_scores"][:1]
    e["agents"][2] = {k: e["agents"][2][k] for k in reversed(list(e["agents"][2]))}    # scores before modes
    e["map"][0] = {"points": e["map"][0]["points"], "label": "boundary", "score": 0.5}
    text = orjson.dumps(e)
    fast = read(text)
    assert fast is not None and _same(fast, _plain(text))
    assert fast[1][7].tolist()[:3] == [3, 1, 3]


def _number_texts(rng: np.random.Generator) -> list[bytes]:
    """Numbers within the coordinate bound written every way: repr, 15–20 significant digits, exponents,
    integers, -0, exact halfway points between two doubles (more than 19 digits: strtod) and their neighbours."""
    values = np.concatenate([rng.normal(0, 50, 400), rng.uniform(-1e4, 1e4, 200), rng.normal(0, 1e-3, 100),
                             np.array([struct.unpack("<d", rng.bytes(8))[0] for _ in range(300)])])
    values = values[np.isfinite(values) & (np.abs(values) <= 1e4)]
    out = []
    for v in values.tolist():
        out += [repr(v), f"{v:.15g}", f"{v:.16g}", f"{v:.17g}", f"{v:.18g}", f"{v:.19g}", f"{v:.20g}", f"{v:.3f}",
                f"{v:.6e}", f"{v:.17e}", f"{v:.17E}".replace("E+", "E"), str(int(v)), f"{v * 1e-3:.16f}e3"]
        up = np.nextafter(v, np.inf)
        half = (Decimal(v) + Decimal(float(up))) / 2                     # exactly halfway
        out += [str(half), str(half + Decimal("1e-40")), str(half - Decimal("1e-40")), f"{half:.19g}",
                f"{half:.18g}"]
    out += ["-0", "0", "-0.0", "0.0", "-0e5", "0E-5", "1e-300", "123456789012345678", "-999999999999999999",
            "0.1000000000000000055511151231257827021181583404541015625", "9999.99999999999999999999", "1e3",
            "1E+3", "1e-0", "10000", "-10000", "0.000000000000000000000000000001", "-1234.5e-100", "2.5e-320"]
    return [s.encode() for s in out]


def test_every_number_is_read_as_orjson_reads_it():
    numbers = _number_texts(np.random.default_rng(5))
    for start in range(0, len(numbers), 2000):          # as map scores (any finite value; every number is parsed
        chunk = numbers[start:start + 2000]             # by the same function)
        elements = b",".join(b'{"label":"divider","score":' + x + b',"points":[[0.5,-1.5]]}' for x in chunk)
        text = b'{"map":[' + elements + b"]}"
        fast, plain = read(text), _plain(text)
        assert fast is not None and not isinstance(plain, str)
        assert _same(fast, plain)
        expected = np.array([float(orjson.loads(x)) for x in chunk])
        got = fast[2][1]
        assert np.array_equal(got, expected) and np.array_equal(np.signbit(got), np.signbit(expected))


@pytest.mark.parametrize("text", [
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,"12"]]}',                       # a string
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,true]]}',                       # a boolean
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,null]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,NaN]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,Infinity]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1e400]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1e5]]}',                        # beyond MAX_COORDINATE
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,123456789012345678901234567890]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,01]]}',                         # not JSON numbers
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1.]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,.5]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,+1]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1e]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,-]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1.2.3]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11]]}',                            # shapes
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12],[13,14]]}',
    b'{"plan":[[1,2,3],[4],[5,6],[7,8],[9,10],[11,12]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[[11,12]]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]],"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}',
    b'{"pl\\u0061n":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}',                   # an escape
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]],"extra":1}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12],]}',                        # a trailing comma
    b'{"agents":[],"map":[]}',
    b'{}',
    b'[{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}]',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,1 2]]}',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]}x',
    b'{"plan":[[1,2],[3,4],[5,6],[7,8],[9,10],[11,12]]',
])
def test_unusual_or_invalid_texts_go_the_other_routes(text):
    assert read(text) is None


def test_agents_and_elements_out_of_the_usual_are_left_to_the_other_routes():
    base = _entry(1)
    for change in ("null attribute", "extra field", "repeated key", "unknown label", "unknown attribute",
                   "bool score", "no points", "no modes", "fewer scores", "huge yaw", "score above 1",
                   "control character", "non-ascii label", "repeated map key"):
        e = json.loads(json.dumps(base))
        a, m = e["agents"][0], e["map"][0]
        if change == "null attribute":
            a["attribute"] = None
        elif change == "extra field":
            a["note"] = "x"
        elif change == "unknown label":
            a["label"] = "cart"
        elif change == "unknown attribute":
            a["attribute"] = "vehicle.flying"
        elif change == "bool score":
            a["score"] = True
        elif change == "no points":
            m["points"] = []
        elif change == "no modes":
            a["trajectories"], a["trajectory_scores"] = [], []
        elif change == "fewer scores":
            a["trajectory_scores"] = a["trajectory_scores"][:-1]
        elif change == "huge yaw":
            a["yaw"] = 1e3
        elif change == "score above 1":
            a["score"] = 1.5
        elif change == "control character":
            a["label"] = "car\t"
        elif change == "non-ascii label":
            a["label"] = "cär"
        text = json.dumps(e, ensure_ascii=False).encode()
        if change == "repeated key":
            text = text.replace(b'"yaw":', b'"yaw": 0.5, "yaw":', 1)
        elif change == "repeated map key":
            text = text.replace(b'"score":', b'"score": 0.5, "score":', 1)
        assert read(text) is None, (change, text[:300])


def test_random_mutations_are_read_exactly_or_declined():
    check_random_mutations(read, seed=11, trials=8000)


def test_a_file_is_read_the_same_with_and_without_the_compiled_reader(tmp_path, monkeypatch):
    entries = {f"{i:032x}": _entry(i, agents=3, elements=2) for i in range(6)}
    path = tmp_path / "p.json"
    path.write_bytes(orjson.dumps({"meta": {"format": "genad.predictions", "version": 1, "frame": "ego"},
                                   "results": entries}))
    compiled = read_chunked(path, set(entries), workers=1, chunk_bytes=None)
    monkeypatch.setattr(compiled_reader, "_LIBRARY", None)
    assert not compiled_reader.available()
    skeleton = read_chunked(path, set(entries), workers=1, chunk_bytes=None)
    assert list(compiled.packed) == list(skeleton.packed) == list(entries)
    for token in entries:
        a, b = compiled.packed[token], skeleton.packed[token]
        for section in ("plan", "agents", "map"):
            x, y = getattr(a, section), getattr(b, section)
            if section == "plan":
                assert np.array_equal(x, y)
                continue
            for field in x.__dataclass_fields__:
                u, v = getattr(x, field), getattr(y, field)
                assert type(u) is type(v)
                if isinstance(u, tuple):
                    assert len(u) == len(v) and all(np.array_equal(p, q) for p, q in zip(u, v))
                else:
                    assert np.array_equal(u, v) and u.dtype == v.dtype


def test_with_the_compiled_code_switched_off_nothing_is_built(monkeypatch):
    from genad_eval import c_build

    monkeypatch.setenv("GENAD_EVAL_COMPILED", "0")
    assert c_build.build("sample_reader") is None


def test_a_build_goes_to_the_cache_whole_or_not_at_all(monkeypatch, tmp_path):
    from genad_eval import c_build

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert c_build.build("member_scan") is not None                      # built into an empty cache
    assert [p.name.split("-")[0] for p in (tmp_path / "genad").iterdir()] == ["member_scan"]
    monkeypatch.setattr(c_build, "_compiler", lambda: ["false"])         # a compiler that fails
    assert c_build.build("map_kernels") is None
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "genad").iterdir()) == ["member_scan"]
