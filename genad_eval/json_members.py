"""Split a large JSON document ``{..., "results": {"<token>": {...}, "<token>": {...}}}`` into its members by
scanning bytes, so that the members can be parsed one by one (and by several processes) without ever holding
the whole document as Python objects.

A *member* starts at ``"<32 lowercase hex>"`` followed by ``:`` and ``{`` (JSON whitespace allowed in
between). Members are cut at those starts: the value of a member runs from its ``{`` to the comma before the
next member, or, for the last member, to the ``}`` of ``results`` followed by the ``}`` of the document.
Nothing here decides whether that cut is right: the caller parses the *head* (everything before the first
member) with ``}}`` appended and every member value on its own, and falls back to a plain parse of the whole
file when any of them is not valid JSON. A cut at a wrong place (a token-like key nested deeper, ``results``
not the last key, ...) always leaves some piece unbalanced, so a complete set of pieces that all parse is
exactly the document's ``results``.

``buf`` is any bytes-like object: a read-only memory map of the file in practice (``open_map``), so that
nothing is copied and a process keeps only the pages of the range it is reading (``release``).
"""
from __future__ import annotations

import mmap
import os
import re
from collections.abc import Iterator
from itertools import pairwise

WHITESPACE = b" \t\n\r"          # JSON's whitespace (``\s`` would also accept \f and \v)
_COLON = re.compile(rb":[ \t\n\r]*\{")            # where an object-valued member may start (rare in this format)
_HEX = re.compile(rb"[0-9a-f]{32}")
_KEY = re.compile(rb'"[0-9a-f]{32}"')           # what every member's key is (and other strings may be)
_HEAD_END = re.compile(rb'"results"[ \t\n\r]*:[ \t\n\r]*\{[ \t\n\r]*\Z')


def open_map(path) -> mmap.mmap | None:
    """A read-only memory map of the file, or None for an empty or unreadable one."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        return mmap.mmap(fd, 0, access=mmap.ACCESS_READ) if os.fstat(fd).st_size else None
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)


def release(buf: mmap.mmap, start: int, stop: int) -> None:
    """Drop the pages of bytes [``start``, ``stop``) from this process's memory (the file stays cached)."""
    start -= start % mmap.PAGESIZE
    if stop > start and hasattr(buf, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
        buf.madvise(mmap.MADV_DONTNEED, start, stop - start)


def _members(buf, start: int) -> Iterator[tuple[int, int]]:
    """(offset of the key's opening quote, offset of the value's ``{``) of every member whose colon is at or
    after ``start``, in file order.

    Found from the ``{`` bytes (a few hundred per sample; ``find`` of one byte runs at memory speed, where a
    regular expression looking at every colon was ≈ 10 % of reading a sample): a ``{`` preceded by a colon
    (JSON whitespace between) is an object-valued member; its key is the string before the colon. In C where
    the library builds (genad_eval/member_scan.c: the same rule; the Python loop over the ``{`` of a sample
    took ≈ 0.7 ms of its ≈ 3 ms)."""
    scan = _scanner()
    if scan is not None:
        yield from _members_compiled(scan, buf, start)
        return
    find = buf.find
    brace = find(b"{", start)
    while brace >= 0:
        colon = _last_non_space(buf, brace)
        if colon >= start and buf[colon] == 0x3A:
            j = _last_non_space(buf, colon)
            if j >= 33 and buf[j] == 0x22 and buf[j - 33] == 0x22 and _HEX.fullmatch(buf, j - 32, j):
                yield j - 33, brace
        brace = find(b"{", brace + 1)


def _scanner():
    """``next_member`` of the compiled member scan, or None (built or loaded once per process)."""
    if not _SCANNER:
        import ctypes

        from genad_eval import c_build

        lib = c_build.library("member_scan")
        if lib is not None:
            lib.next_member.restype = ctypes.c_int64
            lib.next_member.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64,
                                        ctypes.POINTER(ctypes.c_int64)]
        _SCANNER.append(lib.next_member if lib is not None else None)
    return _SCANNER[0]


_SCANNER: list = []


def _members_compiled(scan, buf, start: int) -> Iterator[tuple[int, int]]:
    """``_members`` by the compiled scan. ``buf``'s address is taken (and its buffer released) before each call,
    so that nothing keeps ``buf`` from being closed; a closed map raises ValueError instead of being read."""
    import ctypes

    import numpy as np

    key = ctypes.c_int64()
    pos = start
    while True:
        view = np.frombuffer(buf, dtype=np.uint8)          # ValueError once a map is closed
        brace = scan(view.ctypes.data, len(view), start, pos, ctypes.byref(key))
        del view
        if brace < 0:
            return
        yield key.value, brace
        pos = brace + 1


def _members_by_colon(buf, start: int) -> Iterator[tuple[int, int]]:
    """``_members`` by a regular expression over the colons (the reference the tests compare with)."""
    for m in _COLON.finditer(buf, start):
        j = _last_non_space(buf, m.start())
        if j >= 33 and buf[j] == 0x22 and buf[j - 33] == 0x22 and _HEX.fullmatch(buf, j - 32, j):
            yield j - 33, m.end() - 1


def read_head(buf) -> tuple[bytes, int] | None:
    """(the bytes before the first member, the offset of the first member), or None when the file has no
    member or the bytes before it do not end with ``"results": {``."""
    first = next(_members(buf, 0), None)
    if first is None:
        return None
    head = bytes(buf[:first[0]])
    return (head, first[0]) if _HEAD_END.search(head) else None


def member_values(buf, start: int, stop: int) -> Iterator[tuple[str, int, int] | None]:
    """(token, start, end of its value) of every member whose key starts in [``start``, ``stop``) of ``buf``,
    in file order; yields None (and stops) where the bytes between two members are not a comma, or the file
    does not end with the two closing braces after the last member."""
    if _KEY.search(buf, start, min(len(buf), stop + 34)) is None:
        return      # no key starts in the range (e.g. it lies inside a long string): no scan to the next member
    current = None
    for key, value in _members(buf, start):
        if key < start:
            continue
        if current is not None:
            end = _value_end(buf, key)
            if end is None or end <= current[2]:
                yield None
                return
            yield current[0], current[2], end
        if key >= stop:
            return
        current = (bytes(buf[key + 1:key + 33]).decode("ascii"), key, value)
    if current is not None:
        end = _value_end(buf, None)
        if end is None or end <= current[2]:
            yield None
            return
        yield current[0], current[2], end


def _last_non_space(buf, end: int) -> int:
    """The index of the last byte before ``end`` that is not JSON whitespace (-1 if none)."""
    i = end - 1
    while i >= 0 and buf[i] in WHITESPACE:
        i -= 1
    return i


def _value_end(buf, next_member: int | None) -> int | None:
    """Where a member's value ends: the comma before the next member, or (``next_member`` None: the member is
    the file's last) the ``}`` of ``results`` before the document's final ``}``."""
    if next_member is not None:
        i = _last_non_space(buf, next_member)
        return i if i >= 0 and buf[i] == ord(",") else None
    i = _last_non_space(buf, len(buf))
    if i < 0 or buf[i] != ord("}"):
        return None
    i = _last_non_space(buf, i)
    return i if i >= 0 and buf[i] == ord("}") else None


def ranges(first: int, size: int, pieces: int) -> list[tuple[int, int]]:
    """[``first``, ``size``) cut into ``pieces`` byte ranges of about equal length (each member belongs to the
    range its key starts in)."""
    pieces = max(1, min(pieces, size - first))
    bounds = [first + (size - first) * i // pieces for i in range(pieces + 1)]
    return [(a, b) for a, b in pairwise(bounds) if b > a]
