"""Checked numeric fields of nuScenes records (translations, sizes, quaternions), one record or a whole column.

A field holds ``n`` finite JSON numbers (int or float, never a bool or a string such as "424.6"); a quaternion
[w, x, y, z] also has a non-zero norm (it is used as stored, not normalised). A bad value is a ``DatasetError``
whose message names the file, the record's token and the field.
"""
from __future__ import annotations

import math
from itertools import chain
from pathlib import Path

import numpy as np

from genad_data.nuscenes.errors import DatasetError

#: A quaternion's squared norm must exceed this.
MIN_QUATERNION_NORM2 = 1e-24


def is_finite_list(value: object, n: int) -> bool:
    """A list of ``n`` finite JSON numbers (pure Python is quicker than numpy for 3 or 4 numbers)."""
    return (isinstance(value, list) and len(value) == n
            and all(type(v) in (float, int) and math.isfinite(v) for v in value))


def is_quaternion(value: object) -> bool:
    return is_finite_list(value, 4) and sum(v * v for v in value) > MIN_QUATERNION_NORM2


def field_problem(path: Path, record: dict, field: str, problem: str) -> str:
    return f"{path}: record {record.get('token')!r}: field {field!r} {problem}"


def vector_problem(path: Path, record: dict, field: str, n: int = 3) -> str:
    """The message for a ``field`` of ``record`` that is not ``n`` finite numbers."""
    value = record.get(field)
    problem = "is missing" if field not in record else f"must be {n} finite numbers, got {value!r}"
    return field_problem(path, record, field, problem)


def quaternion_problem(path: Path, record: dict, field: str = "rotation") -> str:
    """The message for a ``field`` of ``record`` that is not a usable quaternion."""
    value = record.get(field)
    problem = ("is missing" if field not in record else
               f"must be a quaternion [w, x, y, z] of 4 finite numbers with non-zero norm, got {value!r}")
    return field_problem(path, record, field, problem)


def vector_value(path: Path, record: dict, field: str, n: int = 3) -> np.ndarray:
    """The field as ``n`` finite float64 values; ``DatasetError`` (file, token, field) otherwise."""
    value = record.get(field)
    if is_finite_list(value, n):
        return np.array(value, dtype=np.float64)
    raise DatasetError(vector_problem(path, record, field, n))


def quaternion_value(path: Path, record: dict, field: str = "rotation") -> np.ndarray:
    """The field as a quaternion [w, x, y, z] (as stored); ``DatasetError`` if it is not one."""
    value = record.get(field)
    if is_quaternion(value):
        return np.array(value, dtype=np.float64)
    raise DatasetError(quaternion_problem(path, record, field))


def vector_column(values: list, n: int, quaternion: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(values (N, n) float64, ok (N,) bool) of one field's values (one per record): checked in bulk (C-level
    maps) and value by value only where the bulk check fails; rows that are not ok hold NaN."""
    out = np.full((len(values), n), np.nan)
    ok = np.zeros(len(values), dtype=bool)
    if not values:
        return out, ok
    if (set(map(type, values)) == {list} and set(map(len, values)) == {n}
            and set(map(type, chain.from_iterable(values))) <= {int, float}):
        try:
            out = np.fromiter(chain.from_iterable(values), dtype=np.float64,
                              count=n * len(values)).reshape(len(values), n)
        except OverflowError:              # an integer beyond float range: checked one by one below
            out = np.full((len(values), n), np.nan)
        else:
            ok = np.isfinite(out).all(axis=1)
            if quaternion:
                ok &= np.einsum("ij,ij->i", out, out) > MIN_QUATERNION_NORM2
            out[~ok] = np.nan
            return out, ok
    check = is_quaternion if quaternion else (lambda v: is_finite_list(v, n))
    for i, value in enumerate(values):
        try:
            good = check(value)
        except OverflowError:
            good = False
        if good:
            out[i] = value
            ok[i] = True
    return out, ok
