"""Reading the shards: the manifest, a pyarrow dataset over the listed files, splits, column subsets and
typed per-keyframe records (numpy arrays shaped as the schema says).

    shards = Shards.open("shards/")
    gt = shards.read(columns=GROUND_TRUTH_COLUMNS, split="val")     # a pyarrow Table, no image bytes
    for kf in shards.records(columns=["sample_token", "ego_future_poses"], split="val"):
        kf.ego_future_poses            # (6, 3) float64: x, y, yaw in the keyframe's ego frame
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from genad_data.shards.schema import SCHEMA, SCHEMA_VERSION, SCHEMA_VERSION_KEY

MANIFEST = "manifest.json"


class ShardError(ValueError):
    """Shards that cannot be read: missing manifest or file, other schema version, schema mismatch."""


class Keyframe:
    """One row with attribute access; array columns are numpy arrays shaped by the schema's ``shape``."""

    def __init__(self, values: dict[str, object]):
        self.__dict__.update(values)

    def __repr__(self) -> str:
        return f"Keyframe({getattr(self, 'sample_token', '?')}, {len(self.__dict__)} columns)"

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def _shaper(field: pa.Field):
    """A function turning a column value into the array the schema's shape metadata describes."""
    meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
    shape = meta.get("shape", "")
    t = field.type
    if not shape or pa.types.is_string(t) or pa.types.is_binary(t):
        return lambda v: v
    if shape == "M x P_i x 2":
        return lambda v: [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in v]
    dims = shape.split("x")
    leaf = t
    while pa.types.is_list(leaf) or pa.types.is_fixed_size_list(leaf):
        leaf = leaf.value_type
    if pa.types.is_string(leaf) or pa.types.is_binary(leaf):
        return lambda v: list(v)
    dtype = bool if pa.types.is_boolean(leaf) else (np.float64 if pa.types.is_floating(leaf) else np.int64)
    tail = tuple(int(d) for d in dims[1:]) if dims[0] in ("N", "M") else tuple(int(d) for d in dims)
    if dims[0] in ("N", "M"):
        return lambda v: np.asarray(v, dtype=dtype).reshape((-1,) + tail)
    return lambda v: np.asarray(v, dtype=dtype).reshape(tail)


def _element_shape(field: pa.Field) -> tuple[tuple[int, ...], type]:
    """Shape of one list element (e.g. (3,) for 'Nx3', (3, 3) for '6x3x3') and the numpy dtype of the leaves."""
    shape = (field.metadata or {}).get(b"shape", b"").decode()
    dims = shape.split("x")[1:] if shape and "P_i" not in shape else []
    leaf = field.type
    while pa.types.is_list(leaf) or pa.types.is_fixed_size_list(leaf):
        leaf = leaf.value_type
    dtype = bool if pa.types.is_boolean(leaf) else (np.float64 if pa.types.is_floating(leaf) else np.int64)
    return tuple(int(d) for d in dims), dtype


def _column_values(field: pa.Field, column: pa.Array) -> list:
    """Per-row values of one column of a batch, converted in bulk (numpy splits instead of per-row lists)."""
    t = field.type
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    n = len(column)
    if pa.types.is_fixed_size_list(t) and pa.types.is_primitive(t.value_type):
        shaper = _shaper(field)
        flat = column.flatten().to_numpy(zero_copy_only=False).reshape(n, t.list_size)
        return [shaper(v) for v in flat]
    if pa.types.is_list(t):
        inner = t.value_type
        offsets = column.offsets.to_numpy()
        values = column.values
        if pa.types.is_fixed_size_list(inner) and pa.types.is_primitive(inner.value_type):
            tail, dtype = _element_shape(field)
            flat = values.flatten().to_numpy(zero_copy_only=False).astype(dtype, copy=False)
            flat = flat.reshape((len(values),) + tail)
            return [flat[offsets[i]:offsets[i + 1]] for i in range(n)]
        if pa.types.is_primitive(inner) and not pa.types.is_boolean(inner):
            _, dtype = _element_shape(field)
            flat = values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
            return [flat[offsets[i]:offsets[i + 1]] for i in range(n)]
        if pa.types.is_list(inner):  # polylines: list<list<fixed_size_list<f64, 2>>>
            inner_offsets = values.offsets.to_numpy()
            pts = values.values.flatten().to_numpy(zero_copy_only=False).reshape(-1, 2)
            lines = [pts[inner_offsets[j]:inner_offsets[j + 1]] for j in range(len(values))]
            return [lines[offsets[i]:offsets[i + 1]] for i in range(n)]
    shaper = _shaper(field)
    return [shaper(v) for v in column.to_pylist()]


def typed_columns(table: pa.Table | pa.RecordBatch, columns: Sequence[str]) -> dict[str, list]:
    """Per-row values of ``columns`` of a table read from the shards (e.g. one row group), typed as
    :meth:`Shards.records` types them: numpy arrays shaped by the schema, lists of polylines, bytes, str."""
    return {name: _column_values(SCHEMA.field(name), table.column(name)) for name in columns}


class Shards:
    """A converted dataset: ``manifest.json`` and the Parquet shards it lists."""

    def __init__(self, root: Path, manifest: dict):
        self.root, self.manifest = root, manifest
        self.files = [root / e["file"] for e in manifest["shards"]]

    @classmethod
    def open(cls, path: Path | str) -> "Shards":
        """Open the shards folder; fails clearly on a missing manifest, a missing shard or another schema version."""
        root = Path(path)
        mpath = root / MANIFEST
        if not mpath.exists():
            raise ShardError(f"{mpath}: no manifest (is {root} the output folder of genad-data convert?)")
        manifest = json.loads(mpath.read_text())
        version = manifest.get("schema_version")
        if version != SCHEMA_VERSION:
            raise ShardError(f"{mpath}: schema version {version}, this genad reads version {SCHEMA_VERSION}; "
                             f"convert the data again with this version")
        shards = cls(root, manifest)
        missing = [f for f in shards.files if not f.exists()]
        if missing:
            raise ShardError(f"{missing[0]}: listed in {mpath} but missing")
        return shards

    def check_schema(self) -> None:
        """Every shard file carries this schema version and exactly this schema."""
        for f in self.files:
            schema = pq.read_schema(f)
            version = (schema.metadata or {}).get(SCHEMA_VERSION_KEY)
            if version != str(SCHEMA_VERSION).encode():
                raise ShardError(f"{f}: schema version {version!r}, expected {SCHEMA_VERSION}")
            if not schema.remove_metadata().equals(SCHEMA.remove_metadata()):
                raise ShardError(f"{f}: columns differ from genad_data.shards.schema.SCHEMA")

    def dataset(self) -> ds.Dataset:
        """A pyarrow dataset over the listed shards."""
        return ds.dataset([str(f) for f in self.files], schema=SCHEMA, format="parquet")

    def read(self, columns: Sequence[str] | None = None, split: str | None = None) -> pa.Table:
        """The rows of ``split`` ('train' | 'val' | 'test'; None or 'all' for every row) with only ``columns``."""
        return self.dataset().to_table(columns=list(columns) if columns else None, filter=_split_filter(split))

    def records(self, columns: Sequence[str] | None = None, split: str | None = None,
                batch_size: int = 64) -> Iterator[Keyframe]:
        """Typed keyframes, one at a time (reads ``batch_size`` rows at a time; rows keep the shards' order)."""
        names = list(columns) if columns else SCHEMA.names
        for batch in self.dataset().to_batches(columns=names, filter=_split_filter(split), batch_size=batch_size):
            cols = {n: _column_values(SCHEMA.field(n), batch.column(n)) for n in names}
            for i in range(batch.num_rows):
                yield Keyframe({n: cols[n][i] for n in names})

    def keyframe(self, sample_token: str, columns: Sequence[str] | None = None) -> Keyframe:
        """The keyframe of a sample token; KeyError if no shard has it."""
        names = list(columns) if columns else SCHEMA.names
        table = self.dataset().to_table(columns=names, filter=ds.field("sample_token") == sample_token)
        if table.num_rows == 0:
            raise KeyError(f"no keyframe with sample token {sample_token!r} in {self.root}")
        row = table.slice(0, 1).to_pylist()[0]
        return Keyframe({n: _shaper(SCHEMA.field(n))(row[n]) for n in names})

    @property
    def num_rows(self) -> int:
        return sum(e["rows"] for e in self.manifest["shards"])

    def manifest_sha256(self) -> str:
        """The SHA-256 (lowercase hex) of ``manifest.json``'s bytes: names this exact conversion (each shard's
        own hash is in the manifest), e.g. in the ``shards`` entry of a predictions file's meta."""
        return hashlib.sha256((self.root / MANIFEST).read_bytes()).hexdigest()


def _split_filter(split: str | None):
    if split in (None, "all"):
        return None
    if split not in ("train", "val", "test"):
        raise ValueError(f"split must be train, val, test or all, got {split!r}")
    return ds.field("split") == split
