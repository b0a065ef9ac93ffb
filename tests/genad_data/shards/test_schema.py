"""The shard schema: every column documented (in the schema and in docs/shards.md) and typed readers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from genad_data.shards.reader import _shaper
from genad_data.shards.schema import COLUMNS, GROUND_TRUTH_COLUMNS, SCHEMA

DOCS = Path(__file__).resolve().parents[3] / "docs" / "shards.md"


def test_every_column_has_a_doc_and_appears_in_the_user_docs():
    text = DOCS.read_text()
    for field in SCHEMA:
        assert field.metadata and field.metadata[b"doc"], field.name
        assert f"`{field.name}`" in text, f"{field.name} is missing from docs/shards.md"
    assert len(set(COLUMNS)) == len(COLUMNS)
    assert "cam_jpeg" not in GROUND_TRUTH_COLUMNS and len(GROUND_TRUTH_COLUMNS) == len(COLUMNS) - 1


def test_shapes_turn_values_into_arrays():
    eye = list(np.eye(4).ravel())
    assert _shaper(SCHEMA.field("ego2global"))(eye).shape == (4, 4)
    assert _shaper(SCHEMA.field("ego2img"))([eye] * 6).shape == (6, 4, 4)
    assert _shaper(SCHEMA.field("box_center_m"))([]).shape == (0, 3)
    assert _shaper(SCHEMA.field("box_future_poses"))([[0.0] * 18] * 2).shape == (2, 6, 3)
    assert _shaper(SCHEMA.field("ego_future_mask"))([True] * 6).dtype == bool
    pts = _shaper(SCHEMA.field("map_points_m"))([[[0.0, 1.0], [2.0, 3.0]]])
    assert pts[0].shape == (2, 2)
    assert _shaper(SCHEMA.field("cam_channel"))(["CAM_FRONT"]) == ["CAM_FRONT"]
    assert pa.types.is_fixed_size_list(SCHEMA.field("can_bus").type) and SCHEMA.field("can_bus").type.list_size == 18
