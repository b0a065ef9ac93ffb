"""The parallel (chunked) reader of ``predictions.json``.

``results`` is cut into its members by scanning the bytes (genad_eval.json_members); byte ranges of the file go
to ``workers`` forked processes, which parse and validate each member on its own (genad_eval.compiled_reader for
the usual text, else genad_eval.prediction_skeleton, and genad_eval.prediction_format for anything else; so no
process ever holds the whole file as Python objects) and send back only compact arrays, through a file in shared
memory (``/dev/shm``) that the parent maps, or pickled where there is none. ``read_chunked`` returns None
where the file cannot be cut safely; the caller (genad_eval.predictions) then reads it whole.

Nothing outlives a run: the shared-memory folder is named ``genad-eval-<pid of the reading process>-<random>``
and removed when the read ends, also on SIGTERM / SIGHUP (a handler, installed for the read, raises SystemExit
with status 128 + the signal number, so the workers are stopped and the folder removed on the way out); each
file in it is unlinked as soon as the parent has mapped it. A run killed outright (SIGKILL) cannot clean up:
its folder is removed by the next run (``_sweep``: the folders whose process is gone). Workers die with their
parent (Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; elsewhere they stop at their next task once their parent
is gone) and ignore SIGINT (the parent stops them).
"""
from __future__ import annotations

import math
import os
import re
import signal
from typing import Callable, NamedTuple

import numpy as np

from genad_data.worker_processes import worker_pool as shared_worker_pool

from genad_eval.prediction_format import (
    PredictionError,
    SamplePrediction,
    _loads,
    _NoGC,
    _Packed,
    _repeated_keys,
    _sample,
    _tables,
    _unpack,
)

#: Where workers leave their arrays for the parent (a memory file system; absent outside Linux).
_SHARED_MEMORY = "/dev/shm"
_PREFIX = "genad-eval-"
_OWNED = re.compile(re.escape(_PREFIX) + r"(\d+)-[A-Za-z0-9_]+")
_ALIGN = 64


class Read(NamedTuple):
    """What a reader found: the document without its results, the tokens of ``results`` in file order, token →
    ``_Packed`` or ``SamplePrediction`` (or the message of its first error) of every evaluated token, and the
    repeated keys
    (``prediction_format._repeated_keys``: "document", "meta", "results" → [(key, occurrences)])."""

    head: dict
    keys: dict
    packed: dict
    repeated: dict


#: (file name as errors print it, evaluated tokens, shared-memory folder or None, the parent's pid) of the chunked
#: read in progress, read by forked workers.
_TASK: tuple[str, set[str], str | None, int] | None = None


def read_chunked(path, evaluated_tokens: set[str], workers: int, chunk_bytes: int | None,
                 meanwhile: Callable[[], object] | None = None) -> Read | None:
    """The file read member by member in ``workers`` processes (errors of a sample are returned as its message
    instead of raised), or None when the file cannot be read member by member (the caller then reads it
    plainly, which also reports every error about the file as a whole). The values of ``packed`` are
    ``SamplePrediction`` records (unpacked as the workers' results come in) or error messages.

    ``meanwhile``: called (once, in this process) while the workers read, i.e. once they have started; called
    first where the read is not parallel; not at all where this returns None before any reading (the caller
    then calls it). What it raises is raised when the workers are done. Used to load the ground truth
    meanwhile (genad_eval.score.score_file)."""
    from genad_eval import json_members

    buf = json_members.open_map(path)
    if buf is None:
        return None
    try:
        size, found = len(buf), json_members.read_head(buf)
    finally:
        buf.close()
    if found is None:
        return None
    head_bytes, first = found
    try:
        head = _loads(head_bytes + b"}}")
    except ValueError:
        return None
    repeated = _repeated_keys(head_bytes + b"}}")
    if chunk_bytes is None:     # 4 tasks per worker (balance), 1 to 64 MiB each (a small file: one, here)
        chunk_bytes = max(1 << 20, min(64 << 20, -(-(size - first) // (4 * max(1, workers)))))
    spans = json_members.ranges(first, size, -(-(size - first) // chunk_bytes))
    with _NoGC():
        members = _run_spans(spans, workers, evaluated_tokens, str(path), meanwhile)
    if members is None:
        return None
    packed: dict[str, SamplePrediction | str | None] = {}
    counts: dict[str, int] = {}
    for token, p in members:
        if token in packed:
            counts[token] = counts.get(token, 1) + 1
        packed[token] = p
    keys = dict.fromkeys(packed)
    if counts:
        repeated = {**repeated, "results": [(t, counts[t]) for t in keys if t in counts]}
    return Read(head, keys, {t: p for t, p in packed.items() if p is not None}, repeated)


def _run_spans(spans: list[tuple[int, int]], workers: int, evaluated_tokens: set[str], name: str,
               meanwhile: Callable[[], object] | None = None) -> list[tuple[str, SamplePrediction | str | None]] | None:
    """The members of ``spans`` of the file in file order (``_read_span``, unpacked), read in ``workers``
    processes (their arrays come back through files in shared memory where there is one, else pickled); None
    when a span cannot be read member by member. ``meanwhile``: as in ``read_chunked``."""
    import multiprocessing
    import tempfile
    import threading

    from genad_eval import compiled_reader

    global _TASK
    out: list[tuple[str, SamplePrediction | str | None]] = []
    tables = _tables()
    compiled_reader.available()          # built or loaded here, before the workers fork (they inherit it)
    if not (workers > 1 and len(spans) > 1 and "fork" in multiprocessing.get_all_start_methods()):
        if meanwhile is not None:
            meanwhile()
        _TASK = (name, evaluated_tokens, None, os.getpid())
        try:
            for span in spans:
                members = _read_span(span)
                if members is None:
                    return None
                out.extend(_unpacked(members, tables))
        finally:
            _TASK = None
        return out
    global _READER_PID
    previous = {}
    if threading.current_thread() is threading.main_thread():
        _READER_PID = os.getpid()
        for sig in (signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, _exit_on_signal)
    shared = None
    try:
        if os.path.isdir(_SHARED_MEMORY) and os.access(_SHARED_MEMORY, os.W_OK):
            _sweep(_SHARED_MEMORY)
            shared = tempfile.TemporaryDirectory(dir=_SHARED_MEMORY, prefix=f"{_PREFIX}{os.getpid()}-",
                                                 ignore_cleanup_errors=True)
        _TASK = (name, evaluated_tokens, shared.name if shared else None, os.getpid())
        with worker_pool(min(workers, len(spans))) as pool:
            results = pool.imap(_read_span_for_parent, spans)          # the workers start on every span now
            failed = None
            if meanwhile is not None:
                try:
                    meanwhile()
                except Exception as exc:
                    # raised once the workers are done: stopping a pool whose workers are just taking their
                    # first tasks can leave terminate() waiting for ever (a CPython race); signals still stop it
                    failed = exc
            for members in results:                                      # leaving the block stops the workers
                if failed is not None:
                    if isinstance(members, tuple) and members and members[0] == "shared":
                        try:
                            os.unlink(members[1])
                        except OSError:
                            pass
                    continue
                if members is None:
                    return None
                out.extend(_unpacked(_received(members), tables))
            if failed is not None:
                raise failed
    finally:
        _TASK = None
        if shared is not None:
            shared.cleanup()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return out


def _unpacked(members: list[tuple[str, _Packed | str | None]], tables) -> list[tuple[str, SamplePrediction | str | None]]:
    """``members`` with every ``_Packed`` value turned into its SamplePrediction."""
    return [(t, p if p is None or isinstance(p, str) else _unpack(p, tables)) for t, p in members]


#: The process that installed ``_exit_on_signal``.
_READER_PID: int | None = None


def _exit_on_signal(signum: int, frame) -> None:
    """SIGTERM / SIGHUP during a read: leave through SystemExit, which stops the workers and removes the
    shared-memory folder on the way out. In a worker (which inherits the handler until its initializer has
    run): end at once, as the default action would (a SystemExit raised in a starting worker is swallowed
    and leaves it running, and the pool's terminate() waiting for it forever)."""
    if os.getpid() != _READER_PID:
        os._exit(128 + signum)
    raise SystemExit(128 + signum)


def worker_pool(processes: int):
    """A pool of ``processes`` forked workers that die with this process and keep freed memory for their next
    sample (``genad_data.worker_processes.worker_pool``)."""
    return shared_worker_pool(processes, keep_freed_memory=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:             # someone else's process
        return True
    return True


def _sweep(folder: str) -> list[str]:
    """Remove the ``genad-eval-<pid>-*`` folders of ``folder`` that are this user's and whose process is gone
    (left by a run that was killed outright); returns their paths."""
    import shutil

    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    uid = os.getuid()
    for entry in entries:
        m = _OWNED.fullmatch(entry.name)
        try:
            if not (m and entry.is_dir(follow_symlinks=False) and entry.stat(follow_symlinks=False).st_uid == uid):
                continue
        except OSError:
            continue
        if int(m[1]) != os.getpid() and not _alive(int(m[1])):
            shutil.rmtree(entry.path, ignore_errors=True)
            removed.append(entry.path)
    return removed


def _read_span_for_parent(span: tuple[int, int]):
    """``_read_span`` in a worker: the arrays written to one file in the shared-memory folder of ``_TASK``
    and replaced by (offset, dtype, shape), so that the parent maps them instead of unpickling copies; the
    plain result where there is no such folder or the file cannot be written."""
    import tempfile

    if os.getppid() != _TASK[3]:        # orphaned (no PR_SET_PDEATHSIG here): stop
        os._exit(1)
    members = _read_span(span)
    folder = _TASK[2]
    if members is None or folder is None:
        return members
    arrays: list[np.ndarray] = []

    def ref(a: np.ndarray) -> tuple:
        arrays.append(np.ascontiguousarray(a))
        return ("array", len(arrays) - 1)

    encoded = [(t, p if p is None or isinstance(p, str) else _map_arrays(p, ref)) for t, p in members]
    layout, offset = [], 0
    for a in arrays:
        layout.append((offset, a.dtype.str, a.shape))
        offset += -(-a.nbytes // _ALIGN) * _ALIGN
    block = np.zeros(offset, dtype=np.uint8)             # the file's bytes, written at once (not per array)
    for (start, _, _), a in zip(layout, arrays):
        if a.nbytes:
            block[start:start + a.nbytes] = np.frombuffer(memoryview(a).cast("B"), dtype=np.uint8)
    try:
        fd, path = tempfile.mkstemp(dir=folder)
        with os.fdopen(fd, "wb") as fh:
            fh.write(memoryview(block))
    except OSError:                      # e.g. the memory file system is full: send the arrays themselves
        return members
    return ("shared", path, offset, layout, encoded)


def _received(result) -> list[tuple[str, _Packed | str | None]]:
    """A worker's ``_read_span_for_parent`` result with its arrays mapped from the shared-memory file (the
    file is removed at once; the memory stays until the arrays are freed)."""
    import mmap

    if not (isinstance(result, tuple) and result and result[0] == "shared"):
        return result
    _, path, size, layout, encoded = result
    buf = None
    try:
        if size:
            with open(path, "rb") as fh:
                buf = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY)    # private: writable arrays, no copy
    except OSError as exc:
        raise PredictionError(f"{_TASK[0]}: a worker's shared-memory file {path} could not be mapped "
                              f"({exc.strerror or exc})") from None
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass

    def array(ref: tuple) -> np.ndarray:
        start, dtype, shape = layout[ref[1]]
        count = math.prod(shape)
        if count == 0:
            return np.empty(shape, dtype=dtype)
        return np.frombuffer(buf, dtype=dtype, count=count, offset=start).reshape(shape)

    return [(t, p if p is None or isinstance(p, str) else _map_arrays(p, array, encoded_refs=True))
            for t, p in encoded]


def _map_arrays(obj, fn, encoded_refs: bool = False):
    """``obj`` (nested tuples of arrays and None, as ``_Packed``) with ``fn`` applied to each array (to each
    ("array", index) reference when ``encoded_refs``)."""
    if obj is None:
        return None
    if encoded_refs and isinstance(obj, tuple) and len(obj) == 2 and obj[0] == "array":
        return fn(obj)
    if isinstance(obj, tuple):
        return tuple(_map_arrays(x, fn, encoded_refs) for x in obj)
    return fn(obj) if not encoded_refs else obj


def _read_span(span: tuple[int, int]) -> list[tuple[str, _Packed | str | None]] | None:
    """(token, ``_Packed`` or the error message; None for a token that is not evaluated) of every member whose
    key starts in the byte range ``span`` of the file of ``_TASK``; None when the range cannot be read member
    by member."""
    from genad_eval import compiled_reader, json_members
    from genad_eval.prediction_skeleton import packed_from_bytes

    compiled = compiled_reader.packed_from_buffer if compiled_reader.available() else None
    name, evaluated = _TASK[0], _TASK[1]
    tables = _tables()
    out: list[tuple[str, _Packed | str | None]] = []
    buf = json_members.open_map(name)
    if buf is None:
        return None
    try:
        with _NoGC():
            for member in json_members.member_values(buf, *span):
                if member is None:
                    return None
                token, start, end = member
                # the usual case: the compiled reader (the map read in place), else the skeleton reader (no
                # Python objects per number)
                packed = compiled(buf, start, end, tables) if compiled is not None else None
                text = buf[start:end] if packed is None else None
                if packed is None:
                    packed = packed_from_bytes(text, tables)
                if packed is not None:
                    del text
                    json_members.release(buf, start, end)
                    out.append((token, packed if token in evaluated else None))
                    continue
                try:
                    entry = _loads(text)
                except ValueError:
                    return None
                del text
                json_members.release(buf, start, end)
                if token not in evaluated:
                    out.append((token, None))
                    continue
                try:
                    out.append((token, _sample(entry, f"{name}: results[{token!r}]", tables)))
                except PredictionError as exc:
                    out.append((token, str(exc)))
                del entry
    finally:
        buf.close()
    return out
