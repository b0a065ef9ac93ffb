"""Reading ``predictions.json`` (the format: genad_eval/prediction_format.py, docs/predictions.md).

``load_predictions`` reads a file with one of two readers that give the same result (tested): the *chunked*
reader (genad_eval/prediction_reader.py: members cut from the bytes, parsed and validated in worker processes)
whenever it applies, the *plain* reader here (the whole file parsed at once) when it does not (a file laid out
otherwise, e.g. ``results`` before ``meta``, escaped tokens, or anything that is not valid JSON); the plain one
produces every error about the file as a whole. A sample is validated by the same function
(``prediction_format._sample``) in both, and errors are raised in the same order: the JSON, a key repeated in
the document or in ``meta``, the document (meta), a sample token repeated in ``results``, unknown tokens,
missing tokens, then the first invalid sample in sorted token order.

The format's names are re-exported here (``from genad_eval.predictions import FORMAT, PredictionError, ...``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from genad_eval.prediction_format import (  # noqa: F401  (re-exported: the names callers import from here)
    FINITE,
    FORMAT,
    FRAMES,
    MAX_COORDINATE,
    MAX_DEPTH,
    MAX_METHOD_CHARS,
    MAX_SIZE,
    MAX_SPEED,
    MAX_YAW,
    META_SHARDS,
    NUM_STEPS,
    POSITION,
    SCORE,
    SECTIONS,
    SHOWN_CHARS,
    SIZE,
    SPEED,
    VERSION,
    YAW,
    AgentPredictions,
    Bound,
    MapPredictions,
    PredictionError,
    Predictions,
    SamplePrediction,
    _agents_exact,
    _agents_fast,
    _array,
    _check_document,
    _loads,
    _map_exact,
    _map_fast,
    _NoGC,
    _repeated_keys,
    _sample,
    _tables,
    _unpack,
    shown,
)
from genad_eval.prediction_reader import _SHARED_MEMORY, Read  # noqa: F401
from genad_eval.prediction_reader import read_chunked as _read_chunked


def load_predictions(path, known_tokens: set[str], evaluated_tokens: set[str], allow_partial: bool = False,
                     workers: int = 1, chunk_bytes: int | None = None,
                     meanwhile: Callable[[], object] | None = None) -> tuple[Predictions, dict]:
    """Read and validate a predictions file.

    ``known_tokens``: every sample token of the shards (a token outside them is an error);
    ``evaluated_tokens``: the tokens being scored (a missing one is an error unless ``allow_partial``).
    ``workers``: processes that parse and validate the samples; ``chunk_bytes``: bytes of the file per task
    (default: a quarter of the file per worker, 1 to 64 MiB). ``meanwhile``: a function called once, while the
    workers read (before reading where the read is not parallel), so that other work (the ground truth) fills
    this process's idle time; what it raises is raised. Returns the predictions of the evaluated tokens and
    a report {"missing": n, "ignored": n}. Errors (``PredictionError``) name the file, the sample token and the
    field; nothing is scored then.
    """
    path = Path(path)
    calls = []

    def once() -> None:
        if meanwhile is not None and not calls:
            calls.append(True)
            meanwhile()

    read = _read_chunked(path, evaluated_tokens, workers, chunk_bytes, meanwhile=once)
    if read is None:
        once()
        read = _read_plain(path, known_tokens, evaluated_tokens, allow_partial)
    head, keys, packed, repeated = read
    meta, frame, _ = _check_document(path, head, repeated)
    missing = _check_tokens(path, keys, known_tokens, evaluated_tokens, allow_partial)
    tables = _tables()
    parsed: dict[str, SamplePrediction] = {}
    present: dict[str, int] = {s: 0 for s in SECTIONS}
    with _NoGC():
        for token in sorted(evaluated_tokens & keys.keys()):
            p = packed[token]
            if isinstance(p, str):
                raise PredictionError(p)
            parsed[token] = sample = p if isinstance(p, SamplePrediction) else _unpack(p, tables)
            for s in SECTIONS:
                present[s] += getattr(sample, s) is not None
    n = len(parsed)
    partial = [s for s, c in present.items() if 0 < c < n]
    if partial:
        lacking = next(t for t, p in parsed.items() if getattr(p, partial[0]) is None)
        raise PredictionError(f"{path}: results[{lacking!r}]: no {partial[0]!r} although other samples have one")
    sections = tuple(s for s in SECTIONS if n and present[s] == n)
    return (Predictions(meta=meta, frame=frame, results=parsed, sections=sections),
            {"missing": len(missing), "ignored": len(keys.keys() - evaluated_tokens)})


def _check_tokens(path, keys: dict, known_tokens: set[str], evaluated_tokens: set[str],
                  allow_partial: bool) -> list[str]:
    """The evaluated tokens missing from ``keys`` (the file's tokens in file order), sorted; a PredictionError
    for an unknown token, or for a missing one unless ``allow_partial``."""
    unknown = [t for t in keys if t not in known_tokens]
    if unknown:
        raise PredictionError(f"{path}: results[{shown(unknown[0])}]: unknown sample token (not in the shards)"
                              + (f"; {len(unknown) - 1} more" if len(unknown) > 1 else ""))
    missing = sorted(evaluated_tokens - keys.keys())
    if missing and not allow_partial:
        raise PredictionError(f"{path}: results[{missing[0]!r}]: missing ({len(missing)} of {len(evaluated_tokens)} "
                              f"evaluated samples are missing; --allow-partial scores the present ones)")
    return missing


def read_bytes(path: Path) -> bytes:
    """The bytes of a predictions file; a PredictionError where it cannot be read."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise PredictionError(f"{path}: no such file") from None
    except OSError as exc:
        raise PredictionError(f"{path}: cannot read the file ({exc.strerror or exc})") from None


def _read_plain(path: Path, known_tokens: set[str], evaluated_tokens: set[str], allow_partial: bool) -> Read:
    """Parse the whole file; raises as soon as something is wrong (in the order of ``load_predictions``)."""
    data = read_bytes(path)
    if not data.rstrip().endswith(b"}"):
        # A truncated file fails only at its end; parsing it first would build nearly the whole document
        # (≈ 6 times the file size in memory) for nothing.
        raise PredictionError(f"{path}: not a JSON file of a predictions document (it does not end with the "
                              f"closing '}}' of an object; truncated?)")
    with _NoGC():
        repeated = _repeated_keys(data)         # before the parse proper: the two never share the memory
        try:
            doc = _loads(data)
        except ValueError as exc:
            raise PredictionError(f"{path}: not a JSON file ({exc})") from None
        del data
        _, _, results = _check_document(path, doc, repeated)
        keys = dict.fromkeys(results)
        _check_tokens(path, keys, known_tokens, evaluated_tokens, allow_partial)
        tables = _tables()
        packed = {}
        for token in sorted(evaluated_tokens & keys.keys()):
            packed[token] = _sample(results[token], f"{path}: results[{token!r}]", tables)
            results[token] = None       # free the parsed objects as we go
        head = {k: ({} if k == "results" else v) for k, v in doc.items()}
        del doc, results
    return Read(head, keys, packed, repeated)
