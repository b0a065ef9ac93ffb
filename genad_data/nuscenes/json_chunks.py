"""Read a large JSON array of records a chunk at a time, so that a table of millions of records never exists
as millions of Python dicts at once.

The file is read in blocks of about ``CHUNK_BYTES``; each block is cut after its last ``}`` that is followed by
a ``,`` and a ``{`` (what separates two records of a nuScenes table), and ``[`` + block + ``]`` is parsed with
orjson (the standard library's parser takes over where orjson refuses a file). A cut that falls inside a string leaves that string unterminated, and a cut inside a nested value leaves
brackets unbalanced: either way the block does not parse, and the whole file is then parsed in one piece
(the answer and the errors are then exactly those of a plain parse). When every block parses, the
blocks' records joined in order are the records of the whole array, because the blocks joined with the commas
that separated them are the array's content.
"""
from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import orjson

#: Bytes read per block (a block holds about 100k nuScenes records).
CHUNK_BYTES = 32 << 20

_SEPARATOR = re.compile(rb"\}\s*,\s*\{")
_WHITESPACE = b" \t\r\n"


class JSONFileError(ValueError):
    """The file is not a JSON array (or not readable); the message names the file."""


def iter_record_chunks(path: Path, chunk_bytes: int | None = None) -> Iterator[tuple[bool, list]]:
    """The elements of the JSON array in ``path`` as ``(restart, elements)`` pairs, one per block, in order.

    ``restart`` is True for the first block of a pass: when a block does not parse on its own, the whole
    file is parsed again and yielded as one block with ``restart`` True, so a consumer drops what it has
    gathered from earlier blocks whenever ``restart`` is True. Raises JSONFileError naming the file when it
    cannot be read, is not valid JSON or is not an array."""
    path = Path(path)
    try:
        for i, block in enumerate(_chunks(path, chunk_bytes or CHUNK_BYTES)):
            yield i == 0, block
    except _Fallback:
        yield True, _whole(path)
    except OSError as exc:
        raise JSONFileError(f"{path}: cannot read the table ({exc})") from exc


class _Fallback(Exception):
    """A block did not parse on its own: parse the whole file instead."""


def _chunks(path: Path, chunk_bytes: int) -> Iterator[list]:
    with open(path, "rb") as f:
        head = f.read(chunk_bytes)
        start = len(head) - len(head.lstrip(_WHITESPACE))
        if head[start:start + 1] != b"[":
            raise _Fallback
        pending = head[start + 1:]
        emitted = False
        while True:
            block = f.read(chunk_bytes)
            if not block:
                break
            pending += block
            cut = _last_separator(pending)
            if cut is None:
                continue
            body, pending = pending[:cut + 1], pending[_next_record(pending, cut):]
            yield _parse_block(body)
            emitted = True
        tail = pending.rstrip(_WHITESPACE)
        if not tail.endswith(b"]"):
            raise _Fallback
        body = tail[:-1]
        if body.strip(_WHITESPACE):
            yield _parse_block(body)
        elif emitted:                  # "[..., ]": a trailing comma is invalid JSON
            raise _Fallback


def _last_separator(buffer: bytes) -> int | None:
    """Index of the ``}`` of the last record separator in ``buffer``, or None."""
    last = None
    # search only the last part of the buffer: a block holds many records
    window = max(len(buffer) - (1 << 20), 0)
    for last in _SEPARATOR.finditer(buffer, window):
        pass
    if last is None and window:
        for last in _SEPARATOR.finditer(buffer):
            pass
    return None if last is None else last.start()


def _next_record(buffer: bytes, cut: int) -> int:
    """Index of the ``{`` that starts the record after the separator at ``cut``."""
    return buffer.index(b"{", cut + 1)


def _parse_block(body: bytes) -> list:
    try:
        return orjson.loads(b"[" + body + b"]")
    except orjson.JSONDecodeError:
        raise _Fallback from None


def _whole(path: Path) -> list:
    """The whole file parsed at once: by orjson, or else by the standard library, which also reads the
    ``NaN`` / ``Infinity`` that Python's json writes (their records are then refused field by field)."""
    try:
        raw = path.read_bytes()
        try:
            data = orjson.loads(raw)
        except orjson.JSONDecodeError:
            data = json.loads(raw.decode("utf-8"))
    except json.JSONDecodeError as exc:
        raise JSONFileError(f"{path}: not valid JSON ({exc})") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise JSONFileError(f"{path}: cannot read the table ({exc})") from exc
    if not isinstance(data, list):
        raise JSONFileError(f"{path}: expected a JSON list of records")
    return data
