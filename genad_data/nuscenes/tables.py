"""The 13 nuScenes JSON tables of a dataset, loaded once, checked and indexed by token.

Frames as stored by nuScenes: ``ego_pose`` is ego → global, ``calibrated_sensor`` sensor → ego; quaternions
[w, x, y, z]; translations in metres; timestamps in microseconds.

Every record is checked once at load against ``schema.FIELD_KINDS`` (an object; every field genad reads
present with its kind; unique tokens). A bad record is an error naming the file, the record and the field;
when loading leniently (``check_references=False``, what ``convert --skip-bad`` does) a bad record of a
``SKIPPABLE_TABLES`` table is set aside instead: it is in no index, ``get`` raises its problem, and a bad
sample_data or sample_annotation record marks its sample bad (``sample_problems``), so that the sample is
skipped and counted rather than converted without it.
"""
from __future__ import annotations

import multiprocessing
import os
from array import array
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import chain
from operator import itemgetter
from pathlib import Path

import numpy as np

from genad_data.nuscenes.annotations import AnnotationTable
from genad_data.nuscenes.errors import DatasetError
from genad_data.nuscenes.json_chunks import JSONFileError, iter_record_chunks
from genad_data.nuscenes.schema import (
    BOOL,
    FIELD_KINDS,
    FOREIGN_KEYS,
    INT,
    MATRIX,
    SKIPPABLE_TABLES,
    STR,
    STRS,
    TABLES,
    TOKEN,
    VALUE,
)
from genad_data.worker_processes import die_with_parent


_MISSING = object()
#: kind → the Python types its values may have (bool is its own type: never an int here).
_TYPES: dict[str, frozenset[type]] = {TOKEN: frozenset({str}), STR: frozenset({str}), INT: frozenset({int}),
                                      BOOL: frozenset({bool}), STRS: frozenset({list}), MATRIX: frozenset({list})}
_EXPECTED = {TOKEN: "a non-empty string", STR: "a string", INT: "an integer", BOOL: "true or false",
             STRS: "a list of strings", MATRIX: "a 3x3 matrix of numbers (or [] for a sensor without one)"}


def _kind_ok(kind: str, value: object) -> bool:
    """Whether one value has its field's kind (the slow, per-record form of ``_bad_field``)."""
    if value is _MISSING:
        return False
    if kind == VALUE:
        return True
    if type(value) not in _TYPES[kind]:
        return False
    if kind == TOKEN:
        return value != ""
    if kind == STRS:
        return all(type(v) is str for v in value)
    if kind == MATRIX:
        return value == [] or (len(value) == 3 and all(
            type(row) is list and len(row) == 3 and all(type(v) in (int, float) for v in row) for row in value))
    return True


def _bad_field(kind: str, records: list[dict], fld: str) -> bool:
    """Whether any record lacks the field or has a value not of its kind; checked in bulk (C-level maps)."""
    try:
        if kind == VALUE:                       # present is enough here: the value is checked where it is read
            deque(map(itemgetter(fld), records), maxlen=0)
            return False
        types = set(map(type, map(itemgetter(fld), records)))
    except KeyError:
        return True
    if not types <= _TYPES[kind]:
        return True
    if kind == STRS:
        return not set(map(type, chain.from_iterable(map(itemgetter(fld), records)))) <= {str}
    if kind == MATRIX:
        return not all(_kind_ok(MATRIX, v) for v in map(itemgetter(fld), records))
    return False


def _problem(path: Path, record: dict, fld: str, kind: str) -> str:
    value = record.get(fld, _MISSING)
    what = "is missing" if value is _MISSING else f"must be {_EXPECTED[kind]}, got {value!r}"
    return f"{path}: record {record.get('token')!r}: field {fld!r} {what}"


def _check_records(path: Path, table: str, records: list,
                   offset: int = 0) -> tuple[dict[str, dict], list[tuple[dict, str]]]:
    """(token → good record, [(bad record, its first problem)]) of a table against ``FIELD_KINDS``. A record
    that is not an object, has no valid token or repeats a token is an error here (nothing could refer to it)."""
    if not set(map(type, records)) <= {dict}:
        i, rec = next((i, r) for i, r in enumerate(records) if type(r) is not dict)
        raise DatasetError(f"{path}: record {offset + i} is not a JSON object (got {type(rec).__name__} "
                          f"{rec!r:.60})")
    index = {} if _bad_field(TOKEN, records, "token") else dict(zip(map(itemgetter("token"), records), records))
    if len(index) != len(records) or "" in index:
        seen: set[str] = set()
        for i, rec in enumerate(records):
            value = rec.get("token", _MISSING)
            if not _kind_ok(TOKEN, value):
                what = "is missing" if value is _MISSING else f"must be {_EXPECTED[TOKEN]}, got {value!r}"
                raise DatasetError(f"{path}: record {offset + i}: field 'token' {what}")
            if value in seen:
                raise DatasetError(f"{path}: record {value!r}: field 'token' is not unique (record {offset + i} "
                                  f"repeats it)")
            seen.add(value)
    bad_fields = [(f, k) for f, k in FIELD_KINDS[table].items() if f != "token" and _bad_field(k, records, f)]
    bad = []
    for rec in records if bad_fields else ():
        problem = next((_problem(path, rec, f, k) for f, k in bad_fields if not _kind_ok(k, rec.get(f, _MISSING))),
                       None)
        if problem is not None:
            bad.append((rec, problem))
            del index[rec["token"]]
    return index, bad


#: Tables read a block at a time and kept compactly: the real trainval has ~2.6 M sample_data and ego_pose
#: records (most of them sweeps, which no shard column reads) and ~1.2 M annotations.
STREAMED_TABLES: tuple[str, ...] = ("sample_data", "ego_pose", "sample_annotation")
#: What a streamed table refers to is loaded before it.
LOAD_ORDER: tuple[str, ...] = tuple(t for t in TABLES if t not in STREAMED_TABLES) + STREAMED_TABLES


@dataclass
class NuScenesTables:
    """All tables of ``<dataroot>/<version>/`` with token indexes and the reverse links the devkit adds.

    ``records[table]`` holds the good records in file order, as dicts, but for two tables: ``sample_annotation``
    is an ``AnnotationTable`` (columns; indexing it rebuilds a record dict) and, unless loaded with ``sweeps``,
    ``sample_data`` holds only the keyframe records (of ``channels``) and ``ego_pose`` only the poses they name.
    ``counts`` has the number of good records of every table file, sweeps included.
    """

    dataroot: Path
    version: str
    records: dict[str, Sequence[dict]] = field(default_factory=dict)
    by_token: dict[str, Mapping[str, dict]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    #: table → token → problem, for the records set aside by a lenient load.
    bad: dict[str, dict[str, str]] = field(default_factory=dict)
    #: sample token → the problems of its bad sample_data / sample_annotation records (lenient load).
    sample_problems: dict[str, list[str]] = field(default_factory=dict)
    #: values that readers derive from records once and reuse (e.g. checked calibrations), by their own keys.
    memo: dict = field(default_factory=dict)

    @classmethod
    def load(cls, dataroot: Path | str, version: str, check_references: bool = True, sweeps: bool = True,
             channels: Collection[str] | None = None, parallel: bool = False) -> "NuScenesTables":
        """Load, check and index the tables. With ``check_references`` a bad record or a dangling token
        raises; without, bad records of ``SKIPPABLE_TABLES`` are set aside (see the module docstring).
        ``sweeps=False`` keeps only keyframe sample_data (and, with ``channels``, only those channels') and
        their ego poses; every record is checked either way. ``parallel``: the annotations are read in a
        forked process while this one reads sample_data and ego_pose (where ``fork`` exists)."""
        root = Path(dataroot)
        if not (root / version).is_dir():
            raise DatasetError(f"{root / version}: no such version folder (is --version right?)")
        out = cls(root, version)
        out.sweeps, out.channels = sweeps, (None if channels is None else frozenset(channels))
        for name in LOAD_ORDER:
            path = out.path_of(name)
            if not path.exists():
                raise DatasetError(f"{path}: table {name!r} is missing")
            out.bad[name] = {}
        strict = check_references
        try:
            for name in LOAD_ORDER:
                if name not in STREAMED_TABLES:
                    out._load_dict_table(name, strict)
            if parallel and "fork" in multiprocessing.get_all_start_methods():
                out._load_streamed_in_parallel(strict)
            else:
                out._load_annotations(strict)
                out._load_sample_data(strict)
                out._load_ego_poses(strict)
        except JSONFileError as exc:
            raise DatasetError(str(exc)) from None
        out._link()
        if strict:
            problems = out._dangling_small_tables()
            if problems:
                raise DatasetError(problems[0] + (f" (and {len(problems) - 1} more dangling references)"
                                                  if len(problems) > 1 else ""))
        return out

    def path_of(self, table: str) -> Path:
        return self.dataroot / self.version / f"{table}.json"

    # ------------------------------------------------------------------ loading
    def _blocks(self, name: str) -> Iterator[tuple[bool, list]]:
        for restart, block in iter_record_chunks(self.path_of(name)):
            yield restart, block

    def _read_all(self, name: str) -> list:
        records: list = []
        for restart, block in self._blocks(name):
            if restart:
                records = []
            records.extend(block)
        return records

    def _load_dict_table(self, name: str, strict: bool) -> None:
        records = self._read_all(name)
        index, bad = _check_records(self.path_of(name), name, records)
        self.records[name] = list(index.values()) if bad else records
        self.by_token[name] = index
        self.counts[name] = len(index)
        for rec, problem in bad:
            self._set_aside(name, rec, problem, strict)

    def _load_sample_data(self, strict: bool) -> None:
        """sample_data a block at a time: every record checked; kept: keyframes (or all with ``sweeps``)."""
        name, path = "sample_data", self.path_of("sample_data")
        calibs, sensors = self.by_token["calibrated_sensor"], self.by_token["sensor"]
        channel_of_calib = {t: sensors[c["sensor_token"]]["channel"] for t, c in calibs.items()
                            if c["sensor_token"] in sensors}
        kept, bad, offset, hashes = [], [], 0, _TokenHashes()
        for restart, block in self._blocks(name):
            if restart:
                kept, bad, offset, hashes = [], [], 0, _TokenHashes()
            index, bad_block = _check_records(path, name, block, offset)
            bad.extend(bad_block)
            good, positions = _good(block, index, bad_block, offset)
            hashes.add_tokens(good, positions)
            if strict and good:
                for fld, target in (("sample_token", "sample"), ("calibrated_sensor_token", "calibrated_sensor")):
                    targets = self.by_token[target]
                    missing = next((r for r in good if r[fld] not in targets), None)
                    if missing is not None:
                        raise DatasetError(_dangling(path, missing, fld, target, missing[fld]))
                hashes.add_refs(good, positions, ("prev", "next", "ego_pose_token"))
            if self.sweeps and self.channels is None:
                kept.extend(good)
            else:
                kept.extend(r for r in good if (self.sweeps or r["is_key_frame"] is True)
                            and (self.channels is None or channel_of_calib.get(r["calibrated_sensor_token"])
                                 in self.channels))
            offset += len(block)
        self.counts[name] = len(hashes)
        hashes.check_unique(self, name)
        self.records[name] = kept
        self.by_token[name] = {r["token"]: r for r in kept}
        for rec, problem in bad:
            self._set_aside(name, rec, problem, strict)
        self._sample_data_hashes = hashes

    def _load_ego_poses(self, strict: bool) -> None:
        """ego_pose a block at a time: every record checked; kept: the poses the kept sample_data name."""
        name, path = "ego_pose", self.path_of("ego_pose")
        needed = None if self.sweeps else {r["ego_pose_token"] for r in self.records["sample_data"]}
        kept, bad, offset, hashes = [], [], 0, _TokenHashes()
        for restart, block in self._blocks(name):
            if restart:
                kept, bad, offset, hashes = [], [], 0, _TokenHashes()
            index, bad_block = _check_records(path, name, block, offset)
            bad.extend(bad_block)
            good, positions = _good(block, index, bad_block, offset)
            hashes.add_tokens(good, positions)
            kept.extend(good if needed is None else (r for r in good if r["token"] in needed))
            offset += len(block)
        self.counts[name] = len(hashes)
        hashes.check_unique(self, name)
        self.records[name] = kept
        self.by_token[name] = {r["token"]: r for r in kept}
        for rec, problem in bad:
            self._set_aside(name, rec, problem, strict)
        if strict:     # the references of every sample_data record, sweeps included
            sd = self._sample_data_hashes
            for fld, target, targets in (("prev", "sample_data", sd), ("next", "sample_data", sd),
                                         ("ego_pose_token", "ego_pose", hashes)):
                position = sd.first_missing(fld, targets)
                if position is not None:
                    rec = self._record_at("sample_data", position)
                    raise DatasetError(_dangling(self.path_of("sample_data"), rec, fld, target, rec[fld]))
        del self._sample_data_hashes

    def _load_annotations(self, strict: bool) -> None:
        name, path = "sample_annotation", self.path_of("sample_annotation")
        table, bad, offset = AnnotationTable(path), [], 0
        for restart, block in self._blocks(name):
            if restart:
                table, bad, offset = AnnotationTable(path), [], 0
            index, bad_block = _check_records(path, name, block, offset)
            bad.extend(bad_block)
            good, positions = _good(block, index, bad_block, offset)
            table.add(good, positions)
            offset += len(block)
        for rec, problem in bad:
            self._set_aside(name, rec, problem, strict)

        def missing(target: str, token: str) -> str:
            return self.bad[target].get(token) or f"{self.path_of(target)}: no record with token {token!r}"

        row = {t: {r["token"]: i for i, r in enumerate(self.records[t])} for t in ("sample", "instance", "attribute")}
        visibility = {r["token"]: r["level"] for r in self.records["visibility"]}
        table.finish(row["sample"], row["instance"], row["attribute"], visibility, missing)
        table.set_attribute_tokens([r["token"] for r in self.records["attribute"]])
        if strict:
            problem = table.first_dangling(set(visibility))
            if problem is not None:
                raise DatasetError(problem)
        self.annotations = table
        self.records[name] = table
        self.by_token[name] = table.index()
        self.counts[name] = len(table)

    def _load_streamed_in_parallel(self, strict: bool) -> None:
        """The annotations in a forked process, sample_data and ego_pose here; the annotations' error first
        (the order of a sequential load)."""
        global _FORKED
        _FORKED = (self, strict)
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"), initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            future = pool.submit(_load_annotations_forked)
            _FORKED = None
            try:
                self._load_sample_data(strict)
                self._load_ego_poses(strict)
                here = None
            except (DatasetError, JSONFileError) as exc:
                here = exc
            table, bad, problems = future.result()      # raises the annotations' error
        if here is not None:
            raise here
        self.bad["sample_annotation"] = bad
        for sample, messages in problems.items():
            self.sample_problems[sample] = messages + self.sample_problems.get(sample, [])
        self.annotations = table
        self.records["sample_annotation"] = table
        self.by_token["sample_annotation"] = table.index()
        self.counts["sample_annotation"] = len(table)

    def _record_at(self, name: str, position: int) -> dict:
        """The record at ``position`` of the table file (read again: only for error messages)."""
        seen = 0
        for restart, block in self._blocks(name):
            if restart:
                seen = 0
            if position < seen + len(block):
                return block[position - seen]
            seen += len(block)
        raise IndexError(position)

    def _dangling_small_tables(self) -> list[str]:
        """Every reference to a missing record from the tables held as dicts (the streamed tables' references
        are checked as they are read)."""
        problems = []
        for (table, fld), target in FOREIGN_KEYS.items():
            if table in STREAMED_TABLES:
                continue
            index = self.by_token[target]
            for rec in self.records[table]:
                value = rec.get(fld, "")
                for v in (value if isinstance(value, list) else [value]):
                    if v == "" and fld in ("prev", "next"):
                        continue
                    if v not in index:
                        problems.append(_dangling(self.path_of(table), rec, fld, target, v))
        return problems

    # ------------------------------------------------------------------ access
    def get(self, table: str, token: str) -> dict:
        """The record of ``table`` with ``token``; a DatasetError names a dangling token or the record's problem."""
        try:
            return self.by_token[table][token]
        except (KeyError, TypeError):
            problem = self.bad.get(table, {}).get(token) if isinstance(token, str) else None
            if problem is not None:
                raise DatasetError(problem) from None
            raise DatasetError(f"{self.path_of(table)}: no record with token {token!r}") from None

    def check_sample(self, sample: dict) -> None:
        """Raise the first problem of the sample's bad sample_data / sample_annotation records (lenient load)."""
        problems = self.sample_problems.get(sample["token"])
        if problems:
            more = f" (and {len(problems) - 1} more bad records of this sample)" if len(problems) > 1 else ""
            raise DatasetError(problems[0] + more)

    def annotation_tokens(self, sample_token: str) -> list[str]:
        """Tokens of the sample's (good) annotations in file order."""
        row = self.sample_row.get(sample_token)
        if row is None:
            return []
        tokens = self.annotations.tokens
        return [tokens[i] for i in self.annotations.rows_of_sample(row)]

    def _set_aside(self, table: str, record: dict, problem: str, strict: bool) -> None:
        """Keep a bad record out of the indexes (lenient load), or raise its problem."""
        if strict:
            raise DatasetError(problem)
        if table not in SKIPPABLE_TABLES:
            raise DatasetError(f"{problem} (a {table} record cannot be skipped)")
        self.bad[table][record["token"]] = problem
        if table in ("sample_data", "sample_annotation"):
            sample = record.get("sample_token")
            if type(sample) is not str or not sample:
                raise DatasetError(f"{problem} (the record names no sample, so it cannot be skipped)")
            self.sample_problems.setdefault(sample, []).append(problem)

    def _link(self) -> None:
        self.sample_data_by_channel: dict[str, dict[str, str]] = {}   # sample token → channel → keyframe sd token
        self.sample_row: dict[str, int] = {r["token"]: i for i, r in enumerate(self.records["sample"])}
        self.sample_timestamps_us = np.array([r["timestamp"] for r in self.records["sample"]], dtype=np.int64)
        sensors = self.by_token["sensor"]
        calibs = self.by_token["calibrated_sensor"]
        self.channel_of: dict[str, str] = {}
        for sd in self.records["sample_data"]:
            calib = calibs.get(sd["calibrated_sensor_token"])
            sensor = sensors.get(calib["sensor_token"]) if calib else None
            if sensor is None:
                continue  # a dangling reference: reported at load
            channel = sensor["channel"]
            self.channel_of[sd["token"]] = channel
            if sd["is_key_frame"]:
                self.sample_data_by_channel.setdefault(sd["sample_token"], {})[channel] = sd["token"]
        categories = self.by_token["category"]
        #: per row of ``records["instance"]``: its category name (None: the category is missing or bad)
        self.instance_category: list[str | None] = [
            categories[r["category_token"]]["name"] if r["category_token"] in categories else None
            for r in self.records["instance"]]

    def category_of(self, annotation: dict) -> str:
        instance = self.get("instance", annotation["instance_token"])
        return self.get("category", instance["category_token"])["name"]

    def location_of_sample(self, sample: dict) -> str:
        scene = self.get("scene", sample["scene_token"])
        return self.get("log", scene["log_token"])["location"]


_FORKED: "tuple[NuScenesTables, bool] | None" = None


def _load_annotations_forked() -> tuple[AnnotationTable, dict[str, str], dict[str, list[str]]]:
    """In the forked process: the annotation table, its set-aside records and the problems they charge."""
    tables, strict = _FORKED
    tables.sample_problems = {}
    tables._load_annotations(strict)
    return tables.annotations, tables.bad["sample_annotation"], tables.sample_problems


def _dangling(path: Path, record: dict, fld: str, target: str, value: object) -> str:
    return f"{path}: record {record['token']} field {fld!r} refers to missing {target} {value!r}"


def _good(block: list, index: dict, bad: list, offset: int) -> tuple[list, Sequence[int]]:
    """The good records of a block and their positions in the file."""
    if not bad:
        return block, range(offset, offset + len(block))
    positions = [offset + i for i, r in enumerate(block) if index.get(r["token"]) is r]
    return [block[p - offset] for p in positions], positions


class _TokenHashes:
    """64-bit hashes of a streamed table's tokens and of its references, to check uniqueness and references
    without keeping millions of strings. A hash shared by two tokens is looked at again exactly (the file is
    read again), so a collision never raises; a dangling reference whose hash collides with a token's (odds
    ~N/2⁶⁴ per reference) would go unseen."""

    def __init__(self) -> None:
        self._tokens, self._positions = array("q"), array("q")
        self._refs: dict[str, tuple[array, array]] = {}

    def __len__(self) -> int:
        return len(self._tokens)

    def add_tokens(self, records: list[dict], positions: Sequence[int]) -> None:
        self._tokens.extend(map(hash, map(itemgetter("token"), records)))
        self._positions.extend(positions)

    def add_refs(self, records: list[dict], positions: Sequence[int], fields: Sequence[str]) -> None:
        for fld in fields:
            hashes, where = self._refs.setdefault(fld, (array("q"), array("q")))
            values = list(map(itemgetter(fld), records))
            keep = [i for i, v in enumerate(values) if v] if fld in ("prev", "next") else range(len(values))
            hashes.extend(hash(values[i]) for i in keep)
            where.extend(positions[i] for i in keep)

    def tokens(self) -> np.ndarray:
        return np.frombuffer(self._tokens, dtype=np.int64) if len(self._tokens) else np.zeros(0, np.int64)

    def first_missing(self, fld: str, targets: "_TokenHashes") -> int | None:
        """File position of the first record whose ``fld`` names no token of ``targets``."""
        if fld not in self._refs or not len(self._refs[fld][0]):
            return None
        hashes, where = (np.frombuffer(a, dtype=np.int64) for a in self._refs[fld])
        missing = ~np.isin(hashes, targets.tokens())
        return int(where[np.flatnonzero(missing)].min()) if missing.any() else None

    def check_unique(self, tables: "NuScenesTables", name: str) -> None:
        """Raise the first repeated token of the table (checked exactly where two hashes are equal)."""
        hashes = self.tokens()
        order = np.argsort(hashes, kind="stable")
        repeated = np.flatnonzero(np.diff(hashes[order]) == 0)
        if not repeated.size:
            return
        suspects = set(hashes[order][repeated].tolist())
        positions = np.frombuffer(self._positions, dtype=np.int64)
        seen: dict[str, int] = {}
        for p in sorted(positions[np.isin(hashes, list(suspects))].tolist()):
            token = tables._record_at(name, p)["token"]
            if token in seen:
                raise DatasetError(f"{tables.path_of(name)}: record {token!r}: field 'token' is not unique "
                                   f"(record {p} repeats it)")
            seen[token] = p
