"""Typed decoding of the streamed tables' records (msgspec): the JSON of a block is parsed and every field genad
reads is checked against ``schema.FIELD_KINDS`` in one C pass, without building a dict per record.

Each table's struct has the fields of ``schema.TABLE_FIELDS``: those genad reads are required with their kind
(a token: a non-empty string; a string; an integer, never a bool or a float; a bool; a list of strings; a
translation, size or rotation: a list of numbers, whose length and finiteness are checked where they are
read), the others optional and of any type. A block that does not decode so (a missing field, a value of the
wrong kind, anything unusual) is read again as dicts and checked record by record
(``genad_data.nuscenes.record_checks``), which names the record and the field; the structs are never the
only word on a bad record.
"""
from __future__ import annotations

from typing import Annotated, Any

import msgspec

from genad_data.nuscenes.schema import BOOL, FIELD_KINDS, INT, STR, STRS, TABLE_FIELDS, TOKEN, VALUE

_TYPE_OF_KIND = {TOKEN: Annotated[str, msgspec.Meta(min_length=1)], STR: str, INT: int, BOOL: bool, STRS: list[str],
                 VALUE: list[float]}

#: Tables decoded with structs.
TYPED_TABLES = ("sample_data", "ego_pose", "sample_annotation")


def _struct(table: str) -> type:
    kinds = FIELD_KINDS[table]
    required = [(f, _TYPE_OF_KIND[kinds[f]]) for f in TABLE_FIELDS[table] if f in kinds]
    optional = [(f, Any, msgspec.UNSET) for f in TABLE_FIELDS[table] if f not in kinds]
    return msgspec.defstruct(f"{table}_record", required + optional, gc=False)


STRUCTS: dict[str, type] = {table: _struct(table) for table in TYPED_TABLES}
_DECODERS = {table: msgspec.json.Decoder(list[STRUCTS[table]]) for table in TYPED_TABLES}


def decode_block(table: str, text: bytes | memoryview) -> list | None:
    """The records of a block (``[`` ... ``]``) as structs, or None if any record does not decode as one."""
    try:
        return _DECODERS[table].decode(text)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None


def as_dicts(records: list) -> list[dict]:
    """Structs as record dicts (fields that the file does not have are left out)."""
    return msgspec.to_builtins(records)
