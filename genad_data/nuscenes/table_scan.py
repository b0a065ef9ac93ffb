"""One pass over a streamed table (``sample_data``, ``ego_pose``, ``sample_annotation``), or over a byte range of
it: every record checked, reduced to what the loader keeps.

A pass keeps the good records it is asked for (keyframe sample_data of some channels, the ego poses they name,
or everything), the bad ones with their problems, and 64-bit hashes of every good record's token and of the
references that point into the other streamed tables (``prev``, ``next``, ``ego_pose_token``), so that
uniqueness and references of millions of sweeps are checked without keeping their strings. Passes over the
ranges of a file can run in separate processes; their results join in file order (``Scan.join``).
"""
from __future__ import annotations

from array import array
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from itertools import compress
from operator import attrgetter, itemgetter
from pathlib import Path

from genad_data.nuscenes.annotations import AnnotationTable
from genad_data.nuscenes.errors import DatasetError
from genad_data.nuscenes.json_chunks import JSONFileError, NotSplittable, iter_range_texts, parse_block, whole_array
from genad_data.nuscenes.record_checks import check_records
from genad_data.nuscenes.record_structs import as_dicts, decode_block

#: Fields of sample_data whose tokens are checked by hash (they point into the streamed tables).
HASHED_REFS = ("prev", "next", "ego_pose_token")


@dataclass
class ScanSpec:
    """What a pass keeps. ``exact_refs``: (field, tokens that exist, table) checked exactly per record (strict
    load); ``keep(records, getter)``: which good records to keep (None: all; ``getter``: ``itemgetter`` for
    dicts, ``attrgetter`` for structs); ``hashed_refs``: fields whose tokens are hashed."""

    name: str
    path: Path
    exact_refs: tuple[tuple[str, frozenset | dict, str], ...] = ()
    keep: Callable[[list, Callable], Iterable] | None = None
    hashed_refs: tuple[str, ...] = ()
    annotations: bool = False


@dataclass
class Scan:
    """The result of one pass (see the module docstring); ``records``: records seen, good or bad."""

    records: int = 0
    kept: list = field(default_factory=list)
    bad: list = field(default_factory=list)
    tokens: array = field(default_factory=lambda: array("q"))
    refs: dict = field(default_factory=dict)
    annotations: AnnotationTable | None = None

    @classmethod
    def join(cls, parts: list["Scan"]) -> "Scan":
        """The passes over consecutive ranges as one pass over their union."""
        out = cls()
        for part in parts:
            out.records += part.records
            out.kept.extend(part.kept)
            out.bad.extend(part.bad)
            out.tokens.extend(part.tokens)
            for name, hashes in part.refs.items():
                out.refs.setdefault(name, array("q")).extend(hashes)
        tables = [p.annotations for p in parts if p.annotations is not None]
        if tables:
            out.annotations = AnnotationTable.concat(tables)
        return out


def scan(spec: ScanSpec, byte_range: tuple[int, int] | None = None) -> Scan:
    """One pass over ``byte_range`` of the table (None: the whole file; a file whose blocks cannot be read on
    their own is then parsed whole). Raises DatasetError / JSONFileError naming the file, or NotSplittable for
    a range that must be read as part of the whole file."""
    try:
        try:
            return _scan_blocks(spec, iter_range_texts(spec.path, byte_range))
        except NotSplittable:
            if byte_range is not None:
                raise
            return _scan_blocks(spec, [whole_array(spec.path)])
    except OSError as exc:
        raise JSONFileError(f"{spec.path}: cannot read the table ({exc})") from exc


def _scan_blocks(spec: ScanSpec, blocks: Iterable[bytes | memoryview | list]) -> Scan:
    """A pass over blocks (JSON texts, or parsed lists): each decoded as structs where it can be, else as dicts
    and checked record by record."""
    out = Scan(annotations=AnnotationTable(spec.path) if spec.annotations else None)
    for block in blocks:
        structs = None if isinstance(block, list) else decode_block(spec.name, block)
        if structs is not None:
            _add_structs(spec, out, structs)
        else:
            _add_dicts(spec, out, block if isinstance(block, list) else parse_block(block))
    return out


def _add_structs(spec: ScanSpec, out: Scan, records: list) -> None:
    """A block of records that decoded as structs: every field genad reads has its kind."""
    _add_good(spec, out, records, attrgetter, range(out.records, out.records + len(records)))
    if out.annotations is None:
        kept = records if spec.keep is None else list(spec.keep(records, attrgetter))
        out.kept.extend(as_dicts(kept))
    out.records += len(records)


def _add_dicts(spec: ScanSpec, out: Scan, block: list) -> None:
    index, bad = check_records(spec.path, spec.name, block, out.records)
    out.bad.extend(bad)
    good = block if not bad else [r for r in block if index.get(r["token"]) is r]
    _add_good(spec, out, good, itemgetter,
              _Positions(block, good, out.records) if bad else range(out.records, out.records + len(good)))
    if out.annotations is None:
        out.kept.extend(good if spec.keep is None else spec.keep(good, itemgetter))
    out.records += len(block)


def _add_good(spec: ScanSpec, out: Scan, good: list, getter: Callable, positions) -> None:
    """Token hashes, exact and hashed references and annotation columns of a block's good records."""
    out.tokens.extend(map(hash, map(getter("token"), good)))
    for fld, targets, target in spec.exact_refs:
        if not all(map(targets.__contains__, map(getter(fld), good))):
            missing = next(r for r in good if getter(fld)(r) not in targets)
            record = missing if isinstance(missing, dict) else as_dicts([missing])[0]
            raise DatasetError(dangling(spec.path, record, fld, target, record[fld]))
    for fld in spec.hashed_refs:
        values = map(getter(fld), good)
        out.refs.setdefault(fld, array("q")).extend(
            map(hash, filter(None, values) if fld in ("prev", "next") else values))
    if out.annotations is not None:
        out.annotations.add(good, positions, getter)


class _Positions:
    """Positions in the file of a block's good records (computed only when a message needs one)."""

    def __init__(self, block: list, good: list, base: int):
        self._block, self._good, self._base = block, good, base

    def __getitem__(self, i: int) -> int:
        target = self._good[i]
        return self._base + next(j for j, r in enumerate(self._block) if r is target)


def keyframes_of(channel_of_calib: dict[str, str], channels: frozenset[str] | None,
                 sweeps: bool) -> Callable[[list, Callable], Iterable] | None:
    """The ``keep`` of sample_data: keyframes (all records with ``sweeps``) of ``channels`` (None: all)."""
    if sweeps and channels is None:
        return None

    def keep(records: list, getter: Callable) -> Iterable:
        if not sweeps:
            records = list(compress(records, map(getter("is_key_frame"), records)))
        if channels is None:
            return records
        calib = getter("calibrated_sensor_token")
        return [r for r in records if channel_of_calib.get(calib(r)) in channels]
    return keep


def named_in(tokens: frozenset[str] | set[str]) -> Callable[[list, Callable], Iterable]:
    """The ``keep`` of ego_pose: the records whose token is in ``tokens``."""
    def keep(records: list, getter: Callable) -> Iterable:
        return compress(records, map(tokens.__contains__, map(getter("token"), records)))
    return keep


def dangling(path: Path, record: dict, fld: str, target: str, value: object) -> str:
    return f"{path}: record {record['token']} field {fld!r} refers to missing {target} {value!r}"
