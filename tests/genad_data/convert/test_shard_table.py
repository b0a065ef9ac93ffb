"""``rows_table``: columns built from numpy buffers hold the values ``pa.Table.from_pylist`` gives for lists."""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from genad_data.convert.shard_table import column_array, rows_table

POINTS = pa.list_(pa.list_(pa.list_(pa.float64(), 2)))
SCHEMA = pa.schema([pa.field("name", pa.string(), nullable=False),
                    pa.field("pose", pa.list_(pa.float64(), 4), nullable=False),
                    pa.field("yaw", pa.list_(pa.float64()), nullable=False),
                    pa.field("centre", pa.list_(pa.list_(pa.float64(), 3)), nullable=False),
                    pa.field("mask", pa.list_(pa.list_(pa.bool_(), 2)), nullable=False),
                    pa.field("lines", POINTS, nullable=False)])


def _rows(as_arrays: bool) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for n in (3, 0, 2):
        row = {"name": f"r{n}", "pose": rng.normal(size=(2, 2)), "yaw": rng.normal(size=n),
               "centre": rng.normal(size=(n, 3)), "mask": rng.normal(size=(n, 2)) > 0,
               "lines": [rng.normal(size=(m, 2)) for m in range(n)]}
        if not as_arrays:
            row = {k: (v.ravel().tolist() if k == "pose" else [e.tolist() for e in v] if k == "lines"
                       else v.tolist() if isinstance(v, np.ndarray) else v) for k, v in row.items()}
        rows.append(row)
    return rows


def test_arrays_give_the_table_of_the_lists():
    table = rows_table(_rows(True), SCHEMA)
    assert table.equals(pa.Table.from_pylist(_rows(False), schema=SCHEMA))
    assert table.schema == SCHEMA


def test_values_of_another_form_are_converted_as_lists():
    rows = _rows(True)
    rows[1]["centre"] = []                             # a list among arrays: the column goes through pa.array
    rows[0]["pose"] = rows[0]["pose"].ravel()[:3]      # 3 values for a list of 4: no buffer path, and an error
    assert column_array([r["centre"] for r in rows], SCHEMA.field("centre").type).to_pylist() == \
        [np.asarray(r["centre"]).tolist() for r in rows]
    try:
        column_array([r["pose"] for r in rows], SCHEMA.field("pose").type)
    except (pa.ArrowInvalid, ValueError):
        pass
    else:
        raise AssertionError("a value of the wrong length was accepted")
