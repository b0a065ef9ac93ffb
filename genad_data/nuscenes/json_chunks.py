"""Read a large JSON array of records a block at a time, so that a table of millions of records never exists
as millions of Python dicts at once; and split it into byte ranges that processes can read in parallel.

A range of the file is read in blocks of about ``CHUNK_BYTES``; each block is cut after its last ``}`` that is
followed by a ``,`` and a ``{`` (what separates two records of a nuScenes table), and parsed as an array with
orjson (the standard library's parser takes over where orjson refuses a file). A cut that falls inside a
string leaves that string unterminated, and a cut inside a nested value leaves brackets unbalanced: either
way the block does not parse, and the whole file is then parsed in one piece (the answer and the errors are
then exactly those of a plain parse). When every block parses, the blocks' records joined in order are the
records of the whole array, because the blocks joined with the commas that separated them are the array's
content. Ranges (``record_ranges``) start at the ``{`` of a record that follows such a separator, so the same
argument holds for them.
"""
from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from pathlib import Path

import orjson

#: Bytes read per block (a block holds about 100k nuScenes records).
CHUNK_BYTES = 32 << 20

_SEPARATOR = re.compile(rb"\}\s*,\s*\{")
_WHITESPACE = b" \t\r\n"
_SEARCH_BYTES = 1 << 20


class JSONFileError(ValueError):
    """The file is not a JSON array (or not readable); the message names the file."""


class NotSplittable(Exception):
    """A block or range did not parse on its own (or the file is not a plain array): read the whole file."""


def iter_record_chunks(path: Path, chunk_bytes: int | None = None) -> Iterator[tuple[bool, list]]:
    """The elements of the JSON array in ``path`` as ``(restart, elements)`` pairs, one per block, in order.

    ``restart`` is True for the first block of a pass: when a block does not parse on its own, the whole
    file is parsed again and yielded as one block with ``restart`` True, so a consumer drops what it has
    gathered from earlier blocks whenever ``restart`` is True. Raises JSONFileError naming the file when it
    cannot be read, is not valid JSON or is not an array."""
    path = Path(path)
    try:
        for i, block in enumerate(iter_range_chunks(path, None, chunk_bytes)):
            yield i == 0, block
    except NotSplittable:
        yield True, whole_array(path)
    except OSError as exc:
        raise JSONFileError(f"{path}: cannot read the table ({exc})") from exc


def record_ranges(path: Path, parts: int) -> list[tuple[int, int]]:
    """Up to ``parts`` byte ranges ``(start, end)`` that cover the array's records, each starting at the ``{`` of
    a record after a separator (the first one after the ``[``); the last ends at the end of the file. Raises
    NotSplittable when the file does not start as an array."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(min(size, _SEARCH_BYTES))
        first = len(head) - len(head.lstrip(_WHITESPACE))
        if head[first:first + 1] != b"[":
            raise NotSplittable
        starts = [first + 1]
        for k in range(1, parts):
            target = size * k // parts
            if target <= starts[-1]:
                continue
            f.seek(target)
            window = f.read(_SEARCH_BYTES)
            match = _SEPARATOR.search(window)
            if match is None:
                continue
            start = target + match.end() - 1          # the "{" of the next record
            if start > starts[-1]:
                starts.append(start)
    return [(s, e) for s, e in zip(starts, starts[1:] + [size])]


def iter_range_chunks(path: Path, byte_range: tuple[int, int] | None = None,
                      chunk_bytes: int | None = None) -> Iterator[list]:
    """The records of one range (``record_ranges``; None: the whole array) as consecutive lists, one per block.
    Raises NotSplittable when a block does not parse on its own or the range does not end as it must (a ``,``
    before the next range, the ``]`` at the end of the file)."""
    return map(parse_block, iter_range_texts(path, byte_range, chunk_bytes))


def iter_range_texts(path: Path, byte_range: tuple[int, int] | None = None,
                     chunk_bytes: int | None = None) -> Iterator[bytes | memoryview]:
    """The blocks of ``iter_range_chunks`` as JSON text, each a whole array (``[`` records ``]``), not parsed."""
    chunk_bytes = chunk_bytes or CHUNK_BYTES
    with open(path, "rb") as f:
        if byte_range is None:
            size = os.fstat(f.fileno()).st_size
            head = f.read(min(size, _SEARCH_BYTES))
            first = len(head) - len(head.lstrip(_WHITESPACE))
            if head[first:first + 1] != b"[":
                raise NotSplittable
            start, end = first + 1, size
        else:
            start, end = byte_range
            size = os.fstat(f.fileno()).st_size
        f.seek(start)
        last_range = end >= size
        remaining = end - start
        pending = b""
        while remaining > 0:
            n = min(chunk_bytes, remaining)
            # "[" + the rest of the previous block + this block, read in place (no copy of the block)
            buffer = bytearray(1 + len(pending) + n)
            buffer[0] = ord("[")
            buffer[1:1 + len(pending)] = pending
            got = f.readinto(memoryview(buffer)[1 + len(pending):])
            if got < n:
                del buffer[1 + len(pending) + got:]
                remaining = 0
            else:
                remaining -= got
            cut = _last_separator(buffer)
            if cut is None:
                pending = bytes(memoryview(buffer)[1:])
                continue
            following = buffer.index(b"{", cut + 1)
            pending = bytes(memoryview(buffer)[following:])
            buffer[cut + 1] = ord("]")                 # "[" + records + "]"
            yield memoryview(buffer)[:cut + 2]
        tail = pending.rstrip(_WHITESPACE)
        if not tail:
            return
        if not tail.endswith(b"]" if last_range else b","):
            raise NotSplittable
        body = tail[:-1]
        if body.strip(_WHITESPACE):
            yield b"[" + body + b"]"


def _last_separator(buffer: bytes) -> int | None:
    """Index of the ``}`` of the last record separator in ``buffer``, or None."""
    window = max(len(buffer) - _SEARCH_BYTES, 0)
    last = None
    for last in _SEPARATOR.finditer(buffer, window):
        pass
    if last is None and window:
        for last in _SEPARATOR.finditer(buffer):
            pass
    return None if last is None else last.start()


def parse_block(text: bytes | memoryview) -> list:
    """A block's text parsed (orjson); NotSplittable if it does not parse on its own."""
    try:
        return orjson.loads(text)
    except orjson.JSONDecodeError:
        raise NotSplittable from None


def whole_array(path: Path) -> list:
    """The whole file parsed at once: by orjson, or else by the standard library, which also reads the
    ``NaN`` / ``Infinity`` that Python's json writes (their records are then refused field by field)."""
    try:
        raw = Path(path).read_bytes()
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
