"""Checking a table's records against ``schema.FIELD_KINDS``: each an object with a unique non-empty token, and
every field genad reads present with its kind. Checked in bulk (C-level maps over all records, the fields of
one kind together); record by record only where the bulk check fails, to name the record and the field."""
from __future__ import annotations

from collections import deque
from itertools import chain
from operator import itemgetter
from pathlib import Path

from genad_data.nuscenes.errors import DatasetError
from genad_data.nuscenes.schema import BOOL, FIELD_KINDS, INT, MATRIX, STR, STRS, TOKEN, VALUE

_MISSING = object()
#: kind → the Python types its values may have (bool is its own type: never an int here).
_TYPES: dict[str, frozenset[type]] = {TOKEN: frozenset({str}), STR: frozenset({str}), INT: frozenset({int}),
                                      BOOL: frozenset({bool}), STRS: frozenset({list}), MATRIX: frozenset({list})}
_EXPECTED = {TOKEN: "a non-empty string", STR: "a string", INT: "an integer", BOOL: "true or false",
             STRS: "a list of strings", MATRIX: "a 3x3 matrix of numbers (or [] for a sensor without one)"}


def _kind_ok(kind: str, value: object) -> bool:
    """Whether one value has its field's kind (the slow, per-record form of ``_bad_field``)."""
    if value is _MISSING:
        return False
    if kind == VALUE:
        return True
    if type(value) not in _TYPES[kind]:
        return False
    if kind == TOKEN:
        return value != ""
    if kind == STRS:
        return all(type(v) is str for v in value)
    if kind == MATRIX:
        return value == [] or (len(value) == 3 and all(
            type(row) is list and len(row) == 3 and all(type(v) in (int, float) for v in row) for row in value))
    return True


def _bad_field(kind: str, records: list[dict], fld: str) -> bool:
    """Whether any record lacks the field or has a value not of its kind; checked in bulk (C-level maps)."""
    try:
        if kind == VALUE:                       # present is enough here: the value is checked where it is read
            deque(map(itemgetter(fld), records), maxlen=0)
            return False
        types = set(map(type, map(itemgetter(fld), records)))
    except KeyError:
        return True
    if not types <= _TYPES[kind]:
        return True
    if kind == STRS:
        return not set(map(type, chain.from_iterable(map(itemgetter(fld), records)))) <= {str}
    if kind == MATRIX:
        return not all(_kind_ok(MATRIX, v) for v in map(itemgetter(fld), records))
    return False


def _problem(path: Path, record: dict, fld: str, kind: str) -> str:
    value = record.get(fld, _MISSING)
    what = "is missing" if value is _MISSING else f"must be {_EXPECTED[kind]}, got {value!r}"
    return f"{path}: record {record.get('token')!r}: field {fld!r} {what}"


def check_records(path: Path, table: str, records: list,
                   offset: int = 0) -> tuple[dict[str, dict], list[tuple[dict, str]]]:
    """(token → good record, [(bad record, its first problem)]) of a table against ``FIELD_KINDS``. A record
    that is not an object, has no valid token or repeats a token is an error here (nothing could refer to it)."""
    if not set(map(type, records)) <= {dict}:
        i, rec = next((i, r) for i, r in enumerate(records) if type(r) is not dict)
        raise DatasetError(f"{path}: record {offset + i} is not a JSON object (got {type(rec).__name__} "
                          f"{rec!r:.60})")
    index = {} if _bad_field(TOKEN, records, "token") else dict(zip(map(itemgetter("token"), records), records))
    if len(index) != len(records) or "" in index:
        seen: set[str] = set()
        for i, rec in enumerate(records):
            value = rec.get("token", _MISSING)
            if not _kind_ok(TOKEN, value):
                what = "is missing" if value is _MISSING else f"must be {_EXPECTED[TOKEN]}, got {value!r}"
                raise DatasetError(f"{path}: record {offset + i}: field 'token' {what}")
            if value in seen:
                raise DatasetError(f"{path}: record {value!r}: field 'token' is not unique (record {offset + i} "
                                  f"repeats it)")
            seen.add(value)
    good_kinds = {k for k in (STR, INT, BOOL) if _all_good(table, k, records)}
    bad_fields = [(f, k) for f, k in FIELD_KINDS[table].items()
                  if f != "token" and k not in good_kinds and _bad_field(k, records, f)]
    bad = []
    for rec in records if bad_fields else ():
        problem = next((_problem(path, rec, f, k) for f, k in bad_fields if not _kind_ok(k, rec.get(f, _MISSING))),
                       None)
        if problem is not None:
            bad.append((rec, problem))
            del index[rec["token"]]
    return index, bad



#: table → kind → the fields of that kind checked together (kinds whose check is a type set).
_GROUPED = {table: {kind: tuple(f for f, k in kinds.items() if k == kind and f != "token")
                    for kind in (STR, INT, BOOL)} for table, kinds in FIELD_KINDS.items()}


def _all_good(table: str, kind: str, records: list[dict]) -> bool:
    """Whether every record has every field of ``kind`` with a value of its type (one pass over all of them);
    False also when this quick check does not apply (the fields are then checked one by one)."""
    fields = _GROUPED[table].get(kind, ())
    if not fields:
        return False
    try:
        values = map(itemgetter(*fields), records)
        types = set(map(type, chain.from_iterable(values) if len(fields) > 1 else values))
    except KeyError:
        return False
    return types <= _TYPES[kind]
