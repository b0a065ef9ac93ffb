"""The Arrow table of a scene's rows (one dict per keyframe, the columns of ``genad_data.shards.schema.SCHEMA``).

A row's value of a numeric list column may be a numpy array instead of nested Python lists: such a column is
built from the arrays' buffers (offsets + flat values), without a Python float per value. The shapes, per row:

* ``fixed_size_list<T>[k]``: any array of k values (e.g. a 4x4 matrix, row-major);
* ``list<T>``: (n,); ``list<fixed_size_list<T>[k]>``: (n, k);
* ``list<list<fixed_size_list<T>[k]>>``: a list of (n_i, k) arrays (e.g. a map's polylines).

A column whose values are not all of that form (plain lists, None) is converted by ``pa.array`` as
``pa.Table.from_pylist`` converts it; either way the column holds the same values.
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa


def rows_table(rows: list[dict], schema: pa.Schema) -> pa.Table:
    """The table of ``rows`` (a missing key is a null, as in ``pa.Table.from_pylist``)."""
    arrays = [column_array([row.get(f.name) for row in rows], f.type) for f in schema]
    return pa.Table.from_arrays(arrays, schema=schema)


def column_array(values: list, dtype: pa.DataType) -> pa.Array:
    """One column: from the numpy buffers where every value is an array of the form above, else ``pa.array``."""
    array = _from_numpy(values, dtype)
    if array is not None:
        return array
    return pa.array([_as_python(v) for v in values], type=dtype)


def _as_python(value):
    """``value`` with numpy arrays (at any depth of a list) as nested lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list) and value and isinstance(value[0], np.ndarray):
        return [_as_python(v) for v in value]
    return value


def _from_numpy(values: list, dtype: pa.DataType) -> pa.Array | None:
    """The column built from the values' buffers, or None where a value does not have the form its type needs."""
    if not values:
        return pa.array([], type=dtype)
    if pa.types.is_fixed_size_list(dtype) and _primitive(dtype.value_type):
        if not all(type(v) is np.ndarray for v in values):
            return None
        k = dtype.list_size
        if any(v.size != k for v in values):
            return None
        flat = np.concatenate([v.ravel() for v in values])
        return pa.FixedSizeListArray.from_arrays(pa.array(flat, type=dtype.value_type), type=dtype)
    if not pa.types.is_list(dtype):
        return None
    inner = dtype.value_type
    if pa.types.is_list(inner):                                    # list<list<...>>: a list of arrays per row
        if not all(type(v) is list for v in values):
            return None
        items = [item for v in values for item in v]
        inner_array = _from_numpy(items, inner)
        if inner_array is None:
            return None
        return pa.ListArray.from_arrays(_offsets([len(v) for v in values]), inner_array, type=dtype)
    if not all(type(v) is np.ndarray for v in values):
        return None
    if _primitive(inner):
        if any(v.ndim != 1 for v in values):
            return None
        flat = np.concatenate(values)
        lengths = [len(v) for v in values]
        return pa.ListArray.from_arrays(_offsets(lengths), pa.array(flat, type=inner), type=dtype)
    if pa.types.is_fixed_size_list(inner) and _primitive(inner.value_type):
        k = inner.list_size
        if any(v.ndim != 2 or v.shape[1] != k for v in values):
            return None
        flat = np.concatenate([v.ravel() for v in values])
        items = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=inner.value_type), type=inner)
        return pa.ListArray.from_arrays(_offsets([len(v) for v in values]), items, type=dtype)
    return None


def _primitive(dtype: pa.DataType) -> bool:
    return pa.types.is_floating(dtype) or pa.types.is_integer(dtype) or pa.types.is_boolean(dtype)


def _offsets(lengths: list[int]) -> pa.Array:
    """int32 list offsets (n + 1,) of rows with ``lengths`` items."""
    return pa.array(np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int32), type=pa.int32())
