"""Reading a JSON array a block at a time gives exactly what one parse of the whole file gives."""
from __future__ import annotations

import json

import pytest

from genad_data.nuscenes.json_chunks import JSONFileError, NotSplittable, iter_range_chunks, iter_record_chunks, record_ranges


def _read(path, chunk_bytes):
    records, passes = [], 0
    for restart, block in iter_record_chunks(path, chunk_bytes):
        if restart:
            records, passes = [], passes + 1
        records.extend(block)
    return records, passes


RECORDS = [{"token": f"t{i}", "xyz": [i, 0.5, -1e-3], "name": "plain"} for i in range(300)]


@pytest.mark.parametrize("indent", [None, 2])
@pytest.mark.parametrize("chunk_bytes", [16, 700, 1 << 20])
def test_blocks_join_to_the_whole_array(tmp_path, indent, chunk_bytes):
    path = tmp_path / "t.json"
    path.write_text(json.dumps(RECORDS, indent=indent))
    records, passes = _read(path, chunk_bytes)
    assert records == RECORDS and passes == 1
    assert len(list(iter_record_chunks(path, chunk_bytes))) > (1 if chunk_bytes < 1000 else 0)


def test_a_separator_inside_a_string_falls_back_to_one_parse(tmp_path):
    """A string holding '}, {' makes a block end inside it: that block cannot parse, so the file is read whole."""
    records = [dict(r, name="a}, {b" if i % 7 == 0 else "plain") for i, r in enumerate(RECORDS)]
    path = tmp_path / "t.json"
    path.write_text(json.dumps(records))
    got, passes = _read(path, 64)
    assert got == records and passes == 2        # the second pass is the whole file


def test_nested_objects_are_not_cut(tmp_path):
    records = [{"token": f"t{i}", "nested": [{"a": 1}, {"b": [2, {"c": 3}]}]} for i in range(200)]
    path = tmp_path / "t.json"
    path.write_text(json.dumps(records))
    assert _read(path, 50)[0] == records


@pytest.mark.parametrize(("text", "message"), [
    ("{}", "expected a JSON list"), ("[1, 2,]", "not valid JSON"), ('[{"a": 1}, {"a": 2},]', "not valid JSON"),
    ('[{"a": 1}', "not valid JSON"), ("", "not valid JSON"), ("[{\"a\": 1}] x", "not valid JSON")])
def test_what_is_not_an_array_names_the_file(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(JSONFileError, match=message) as exc:
        _read(path, 4)
    assert str(path) in str(exc.value)


def test_empty_array_and_python_nan(tmp_path):
    path = tmp_path / "t.json"
    path.write_text(" [ ] ")
    assert _read(path, 4) == ([], 0)
    path.write_text(json.dumps([{"x": float("nan")}, {"x": 1}]))   # Python's json writes NaN; orjson refuses it
    records, _ = _read(path, 4)
    assert records[1] == {"x": 1} and records[0]["x"] != records[0]["x"]


def test_a_missing_file_names_it(tmp_path):
    with pytest.raises(JSONFileError, match="cannot read"):
        _read(tmp_path / "nope.json", 4)


@pytest.mark.parametrize("parts", [1, 2, 5, 40])
def test_ranges_read_one_by_one_join_to_the_whole_array(tmp_path, monkeypatch, parts):
    monkeypatch.setattr("genad_data.nuscenes.json_chunks._SEARCH_BYTES", 256)
    path = tmp_path / "t.json"
    path.write_text(json.dumps(RECORDS, indent=1))
    ranges = record_ranges(path, parts)
    assert 1 <= len(ranges) <= parts and ranges[-1][1] == path.stat().st_size
    assert all(a < b for (a, _), (b, _) in zip(ranges, ranges[1:]))
    records = [r for byte_range in ranges for block in iter_range_chunks(path, byte_range, 100) for r in block]
    assert records == RECORDS


def test_a_range_that_starts_inside_a_string_does_not_parse(tmp_path, monkeypatch):
    monkeypatch.setattr("genad_data.nuscenes.json_chunks._SEARCH_BYTES", 64)
    records = [{"token": f"t{i}", "name": 'x}, {"token": 1' * 3} for i in range(50)]
    path = tmp_path / "t.json"
    path.write_text(json.dumps(records))
    with pytest.raises(NotSplittable):
        for byte_range in record_ranges(path, 7):
            list(iter_range_chunks(path, byte_range, 64))
