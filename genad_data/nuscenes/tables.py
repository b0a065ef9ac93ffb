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

import gc
import multiprocessing
from array import array
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from genad_data.nuscenes.annotations import AnnotationTable
from genad_data.nuscenes.errors import DatasetError
from genad_data.nuscenes.json_chunks import JSONFileError, NotSplittable, iter_record_chunks, record_ranges
from genad_data.nuscenes.record_checks import check_records
from genad_data.nuscenes.schema import FOREIGN_KEYS, SKIPPABLE_TABLES, TABLES
from genad_data.nuscenes.table_scan import HASHED_REFS, Scan, ScanSpec, dangling, keyframes_of, named_in, scan
from genad_data.worker_processes import worker_pool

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
    _sorted_hashes: dict = field(default_factory=dict, repr=False)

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
        collecting = gc.isenabled()
        gc.disable()              # millions of new containers and no cycles: the collector would only rescan them
        try:
            for name in LOAD_ORDER:
                if name not in STREAMED_TABLES:
                    out._load_dict_table(name, strict)
            out._load_streamed(strict, parallel and "fork" in multiprocessing.get_all_start_methods())
        except JSONFileError as exc:
            raise DatasetError(str(exc)) from None
        finally:
            if collecting:
                gc.enable()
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
        index, bad = check_records(self.path_of(name), name, records)
        self.records[name] = list(index.values()) if bad else records
        self.by_token[name] = index
        self.counts[name] = len(index)
        for rec, problem in bad:
            self._set_aside(name, rec, problem, strict)

    # ------------------------------------------------------------------ the streamed tables
    def _specs(self, strict: bool, needed: frozenset[str] | None = None) -> dict[str, ScanSpec]:
        """What a pass over each streamed table keeps (``needed``: the ego poses to keep; None: all)."""
        calibs, sensors = self.by_token["calibrated_sensor"], self.by_token["sensor"]
        channel_of_calib = {t: sensors[c["sensor_token"]]["channel"] for t, c in calibs.items()
                            if c["sensor_token"] in sensors}
        exact = ((("sample_token", self.by_token["sample"], "sample"),
                  ("calibrated_sensor_token", calibs, "calibrated_sensor")) if strict else ())
        return {"sample_annotation": ScanSpec("sample_annotation", self.path_of("sample_annotation"),
                                              annotations=True),
                "sample_data": ScanSpec("sample_data", self.path_of("sample_data"), exact,
                                        keyframes_of(channel_of_calib, self.channels, self.sweeps),
                                        HASHED_REFS if strict else ()),
                "ego_pose": ScanSpec("ego_pose", self.path_of("ego_pose"),
                                     keep=None if needed is None else named_in(needed))}

    def _load_streamed(self, strict: bool, parallel: bool) -> None:
        """The annotations, sample_data and then ego_pose (the poses the kept sample_data name). ``parallel``:
        byte ranges of the files are read by two forked processes; a range that fails is read again here,
        whole, so that errors and their order are those of a sequential load."""
        if not parallel:
            self._apply_annotations(scan(self._specs(strict)["sample_annotation"]), strict)
            sd = scan(self._specs(strict)["sample_data"])
            self._apply_records("sample_data", sd, strict)
            ego = scan(self._specs(strict, self._needed_poses())["ego_pose"])
            self._apply_records("ego_pose", ego, strict)
            self._check_hashed_refs(sd, ego, strict)
            return
        global _SCANNING
        _SCANNING = (self, strict)
        with worker_pool(2) as pool:
            _SCANNING = None
            # sample_data first: the ego poses it names are read while the annotations are still being read
            sd_jobs = _submit(pool, self.path_of("sample_data"), "sample_data", 4)
            annotations = _submit(pool, self.path_of("sample_annotation"), "sample_annotation", 2)
            sd = self._joined(sd_jobs, "sample_data", strict)
            ego_jobs = None
            if isinstance(sd, Scan):
                needed = frozenset(r["ego_pose_token"] for r in sd.kept) if not self.sweeps else None
                ego_jobs = _submit(pool, self.path_of("ego_pose"), "ego_pose", 2, needed)
            self._apply_annotations(_raised(self._joined(annotations, "sample_annotation", strict)), strict)
            self._apply_records("sample_data", _raised(sd), strict)
            ego = self._joined(ego_jobs, "ego_pose", strict, self._needed_poses())
            self._apply_records("ego_pose", _raised(ego), strict)
        self._check_hashed_refs(sd, ego, strict)

    def _joined(self, jobs: list, name: str, strict: bool, needed: frozenset[str] | None = None) -> "Scan | Exception":
        """The passes of ``jobs`` joined; if one failed, a pass over the whole file here (its error, exact)."""
        try:
            return Scan.join([job.get() for job in jobs])
        except (DatasetError, JSONFileError, NotSplittable):
            try:
                return scan(self._specs(strict, needed)[name])
            except (DatasetError, JSONFileError) as exc:
                return exc

    def _needed_poses(self) -> frozenset[str] | None:
        return None if self.sweeps else frozenset(r["ego_pose_token"] for r in self.records["sample_data"])

    def _apply_records(self, name: str, result: Scan, strict: bool) -> None:
        """Keep a pass's records of sample_data or ego_pose; tokens unique; bad records set aside (or raised)."""
        self.counts[name] = len(result.tokens)
        self._check_unique(name, result.tokens)
        self.records[name] = result.kept
        self.by_token[name] = {r["token"]: r for r in result.kept}
        for rec, problem in result.bad:
            self._set_aside(name, rec, problem, strict)

    def _apply_annotations(self, result: Scan, strict: bool) -> None:
        name = "sample_annotation"
        table = result.annotations
        for rec, problem in result.bad:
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
        self._install_annotations(table)

    def _install_annotations(self, table: AnnotationTable) -> None:
        self.annotations = table
        self.records["sample_annotation"] = table
        self.by_token["sample_annotation"] = table.index()
        self.counts["sample_annotation"] = len(table)

    def _check_unique(self, name: str, tokens: array) -> None:
        """Raise the first repeated token of the table (hashes first; equal hashes looked at exactly). Keeps the
        sorted hashes for the reference check."""
        ordered = np.sort(_int64(tokens))
        self._sorted_hashes[name] = ordered
        suspects = set(ordered[1:][ordered[1:] == ordered[:-1]].tolist())
        if not suspects:
            return
        seen: dict[str, int] = {}
        for position, rec in self._records_in_order(name):
            token = rec.get("token") if type(rec) is dict else None
            if type(token) is str and hash(token) in suspects:
                if token in seen:
                    raise DatasetError(f"{self.path_of(name)}: record {token!r}: field 'token' is not unique "
                                       f"(record {position} repeats it)")
                seen[token] = position

    def _check_hashed_refs(self, sd: Scan, ego: Scan, strict: bool) -> None:
        """Every sample_data record's ``prev``/``next`` and ``ego_pose_token`` name a record (strict load)."""
        known = self._sorted_hashes
        self._sorted_hashes = {}
        if not strict:
            return
        for fld in HASHED_REFS:
            target = "ego_pose" if fld == "ego_pose_token" else "sample_data"
            refs = np.sort(_int64(sd.refs.get(fld, array("q"))))     # sorted: the search walks the targets once
            targets = known[target]
            if not len(refs) or (len(targets) and np.array_equal(
                    targets[np.minimum(np.searchsorted(targets, refs), len(targets) - 1)], refs)):
                continue
            known_set = set(targets.tolist())
            for _, rec in self._records_in_order("sample_data"):
                value = rec[fld]
                if (value or fld == "ego_pose_token") and hash(value) not in known_set:
                    raise DatasetError(dangling(self.path_of("sample_data"), rec, fld, target, value))

    def _records_in_order(self, name: str) -> Iterator[tuple[int, dict]]:
        """(position, record) of every record of the table file, read again (only to name a bad record)."""
        position = 0
        for restart, block in self._blocks(name):
            if restart:
                position = 0
            for rec in block:
                yield position, rec
                position += 1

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
                        problems.append(dangling(self.path_of(table), rec, fld, target, v))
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


_SCANNING: "tuple[NuScenesTables, bool] | None" = None


def _submit(pool, path: Path, name: str, parts: int, needed: frozenset[str] | None = None) -> list:
    """Passes over the byte ranges of a table, started in the pool."""
    try:
        ranges = record_ranges(path, parts)
    except (NotSplittable, OSError):
        ranges = [None]
    return [pool.apply_async(_scan_task, (name, byte_range, needed)) for byte_range in ranges]


def _scan_task(name: str, byte_range: tuple[int, int] | None, needed: frozenset[str] | None) -> Scan:
    """In a forked process: one pass over a range of the table (``_SCANNING`` was set before the fork)."""
    tables, strict = _SCANNING
    return scan(tables._specs(strict, needed)[name], byte_range)


def _int64(hashes: array) -> np.ndarray:
    return np.frombuffer(hashes, dtype=np.int64) if len(hashes) else np.zeros(0, dtype=np.int64)


def _raised(result: "Scan | Exception") -> Scan:
    if isinstance(result, Exception):
        raise result
    return result
