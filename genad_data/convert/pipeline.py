"""``genad-data convert``: nuScenes-format logs → Parquet shards plus ``manifest.json``.

Scenes are converted in parallel, a shard (``shard-NNNNN.parquet``, ``scenes_per_shard`` whole scenes,
rows sorted by scene then time, a row group per scene) at a time; a worker holds one scene's rows at a time. Every shard is written under a temporary name and renamed
when complete, and the manifest is rewritten (atomically) after every shard, so an interrupted run leaves
only complete shards listed; ``resume`` keeps the listed shards whose checksum verifies and converts the
rest. With ``skip_bad`` a sample or scene with bad input is skipped and counted in the manifest instead of
stopping the run; nothing is dropped without being counted.

Nothing existing is lost: a run writes into a new or empty folder, continues its own set (``resume``), or, with
``overwrite``, builds the new set in a temporary sibling folder and swaps it in only once it is complete. A
failure (bad input, a full or read-only disk, SIGTERM) removes only the temporary files this run created and
ends in a one-line error. Pool workers die with the parent (``PR_SET_PDEATHSIG`` on Linux).
"""
from __future__ import annotations

import contextlib
import gc
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import pyarrow.parquet as pq

from genad_data.atomic_io import replace, swap_folders, write_json
from genad_data.classes import CAMERA_CHANNELS, LIDAR_CHANNEL, LOCATIONS
from genad_data.convert.boxes import SceneBoxes
from genad_data.convert.cameras import VERIFY_IMAGES, SceneCameras
from genad_data.convert.ego import ScenePoses, ego_columns
from genad_data.convert.shard_table import rows_table
from genad_data.convert.vector_map import LocationMap
from genad_data.nuscenes.can_bus import CanBus
from genad_data.nuscenes.map_expansion import MapExpansion
from genad_data.nuscenes.paths import inside
from genad_data.nuscenes.splits import scene_splits
from genad_data.nuscenes.tables import DatasetError, NuScenesTables
from genad_data.progress import progress_bar
from genad_data.shards.reader import MANIFEST, ShardError, file_sha256, footer_sha256
from genad_data.shards.schema import SCHEMA, SCHEMA_VERSION
from genad_data.worker_processes import worker_pool

MANIFEST_FORMAT = "genad.shards"
#: A shard being written: ``shard-NNNNN.parquet.<run id>.partial``. A run removes its own; ``resume`` also
#: removes those of earlier runs that died (a run holds a lock on its folder, so no other run is alive there).
PARTIAL_SUFFIX = ".partial"
RUN_ID_BYTES = 6
_RUN_PARTIAL = re.compile(rf"^shard-\d{{5}}\.parquet\.[0-9a-f]{{{2 * RUN_ID_BYTES}}}{re.escape(PARTIAL_SUFFIX)}$")


class OutputError(ValueError):
    """The output folder cannot be written (full, read-only, not a folder) or would lose existing data; the
    message (one line) names the path."""


class Interrupted(Exception):
    """The run was stopped by SIGTERM or SIGINT; the shards completed so far are kept (``resume`` continues)."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")


@dataclass(frozen=True)
class ConvertConfig:
    """Arguments of ``genad-data convert`` (see the CLI for their meaning)."""

    dataroot: Path
    out_dir: Path
    version: str = "v1.0-trainval"
    split: str = "all"
    workers: int = 1
    image_scale: float = 1.0
    include_images: bool = True
    scenes_per_shard: int = 10
    resume: bool = False
    skip_bad: bool = False
    splits_file: Path | None = None     # --splits FILE: scene lists instead of the official ones
    overwrite: bool = False
    verify_images: str = "header"

    def __post_init__(self) -> None:
        if self.resume and self.overwrite:
            raise ValueError("--resume continues the set in OUT and --overwrite replaces it: give one of them")
        if self.verify_images not in VERIFY_IMAGES:
            raise ValueError(f"--verify-images must be one of {', '.join(VERIFY_IMAGES)}, got {self.verify_images!r}")
        if self.split not in ("train", "val", "test", "all"):
            raise ValueError(f"--split must be train, val, test or all, got {self.split!r}")
        if not 0.0 < self.image_scale <= 1.0:
            raise ValueError(f"--image-scale must be in (0, 1], got {self.image_scale}")
        if self.scenes_per_shard < 1 or self.workers < 1:
            raise ValueError("--scenes-per-shard and --workers must be at least 1")

    def settings(self) -> dict:
        """What decides the content of the shards (a resumed run must use the same)."""
        out = {"image_scale": self.image_scale, "include_images": self.include_images,
               "scenes_per_shard": self.scenes_per_shard, "split": self.split, "version": self.version}
        if self.splits_file is not None:       # the scene lists decide which scenes go where: their content
            try:
                out["splits_sha256"] = hashlib.sha256(Path(self.splits_file).read_bytes()).hexdigest()
            except OSError:
                out["splits_sha256"] = None    # unreadable: reading the splits reports it in one line
        return out


@dataclass
class ConvertSummary:
    """What a run wrote, kept and skipped."""

    out_dir: str
    shards: int = 0
    rows: int = 0
    reused_shards: int = 0
    skipped: dict = field(default_factory=dict)
    seconds: float = 0.0
    replaced: bool = False
    #: wall seconds of the phases in this process ("tables": loading and checking the tables, "index":
    #: scenes, splits and shard plan, "shards": converting and writing), CPU seconds summed over the
    #: processes that converted ("scenes_cpu": building the rows, "writing_cpu": Arrow tables, Parquet,
    #: checksums) and this process's peak memory once the tables are loaded ("tables_peak_rss_mib")
    phases: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------- per process

class _Context:
    """What a worker needs: the tables (inherited from the parent by fork), CAN bus, maps (loaded lazily)."""

    def __init__(self, cfg: ConvertConfig, tables: NuScenesTables, splits: dict[str, str], build: Path,
                 run_id: str):
        self.cfg, self.tables, self.splits, self.build, self.run_id = cfg, tables, splits, build, run_id
        self.can = CanBus(cfg.dataroot)
        self._maps: dict[str, LocationMap] = {}

    def map_records_skipped(self) -> dict[str, dict[str, int]]:
        """Per location loaded so far: the map records left out at load (``LocationMap.skipped``)."""
        return {loc: dict(m.skipped) for loc, m in sorted(self._maps.items()) if m.skipped}

    def location_map(self, location: str) -> LocationMap:
        if location not in self._maps:
            if location not in LOCATIONS:
                raise DatasetError(f"{self.tables.path_of('log')}: unknown location {location!r}")
            path = inside(self.cfg.dataroot, f"maps/expansion/{location}.json",
                          f"{self.tables.path_of('log')}: the map expansion file of location {location!r}")
            if not path.exists():
                raise DatasetError(f"{path}: no map expansion file for location {location!r}")
            self._maps[location] = LocationMap(MapExpansion(path))
        return self._maps[location]


_CTX: _Context | None = None


def scene_samples(tables: NuScenesTables, scene: dict) -> list[dict]:
    """The samples of a scene in time order, following ``next`` from ``first_sample_token``."""
    out, token, seen = [], scene["first_sample_token"], set()
    while token:
        if token in seen:
            raise DatasetError(f"{tables.path_of('sample')}: the next-chain of scene {scene['name']} loops at {token}")
        seen.add(token)
        sample = tables.get("sample", token)
        if sample["scene_token"] != scene["token"]:
            raise DatasetError(f"{tables.path_of('sample')}: record {token} field 'scene_token' is "
                               f"{sample['scene_token']!r}, not scene {scene['name']}")
        out.append(sample)
        token = sample["next"]
    return out


def _scene_rows(ctx: _Context, scene: dict) -> tuple[list[dict], list[dict]]:
    """Rows of one scene and the samples skipped (with reasons). The heavy numeric columns are numpy arrays
    (``genad_data.convert.shard_table``: ``rows_table`` builds the table from their buffers)."""
    tables, cfg = ctx.tables, ctx.cfg
    samples = scene_samples(tables, scene)
    location = tables.get("log", scene["log_token"])["location"]
    lmap = ctx.location_map(location)
    can = ctx.can.scene_pose_messages(scene["name"])
    split = ctx.splits[scene["name"]]
    rows, skipped = [], []
    poses = ScenePoses(tables, samples)
    boxes = SceneBoxes(tables, samples)
    cameras = SceneCameras(tables, samples, poses.ego2global, cfg.image_scale, read_images=cfg.include_images,
                           verify_images=cfg.verify_images)
    # the maps of every keyframe whose pose reads (the others fail in their ego columns first)
    readable = [k for k in range(len(samples)) if poses.ego2global[k] is not None and poses.lidar2ego[k] is not None]
    maps = dict(zip(readable, lmap.scene_map_columns([poses.ego2global[k] for k in readable],
                                                     [poses.lidar2ego[k] for k in readable], as_arrays=True)))
    try:                                   # the PDMS route follows the logged path: it needs every pose
        routes, route_error = lmap.route.scene_columns(poses.all_ego2global(), as_arrays=True), None
    except DatasetError as exc:
        routes, route_error = None, exc
    for k, sample in enumerate(samples):
        try:
            row = {"sample_token": sample["token"], "scene_token": scene["token"], "scene_name": scene["name"],
                   "location": location, "timestamp_us": int(sample["timestamp"]), "index_in_scene": k,
                   "prev_sample_token": sample["prev"], "next_sample_token": sample["next"], "split": split}
            row.update(ego_columns(tables, samples, k, can, poses, as_arrays=True))
            ego2global = poses.ego2global[k]
            row.update(cameras.columns(k))
            row.update(boxes.columns(k, ego2global, as_arrays=True, global2ego=poses.global2ego(k)))
            row.update(maps[k])
            if route_error is not None:
                raise route_error
            row.update(routes[k])
        except DatasetError as exc:
            if not cfg.skip_bad:
                raise
            skipped.append({"sample": sample["token"], "scene": scene["name"], "reason": str(exc)})
            continue
        rows.append(row)
    return rows, skipped


def _convert_shard(job: tuple[int, list[str]]) -> dict:
    """Convert the scenes of one shard and write it atomically; returns its manifest entry and what was skipped.
    On any failure the shard's temporary file is removed."""
    index, scene_tokens = job
    ctx = _CTX
    name = f"shard-{index:05d}.parquet"
    path, tmp = ctx.build / name, ctx.build / partial_name(name, ctx.run_id)
    skipped_samples, skipped_scenes, names, n_rows = [], [], [], 0
    rows_cpu = write_cpu = 0.0
    try:
        # One scene in memory at a time: each scene becomes a row group of the shard.
        with pq.ParquetWriter(tmp, SCHEMA, compression="zstd", write_page_checksum=True) as writer:
            for token in scene_tokens:
                scene = ctx.tables.get("scene", token)
                t0 = time.process_time()
                try:
                    rows, skipped = _scene_rows(ctx, scene)
                except DatasetError as exc:
                    if not ctx.cfg.skip_bad:
                        raise
                    skipped_scenes.append({"scene": scene["name"], "reason": str(exc)})
                    continue
                finally:
                    t1 = time.process_time()
                    rows_cpu += t1 - t0
                if rows:
                    writer.write_table(rows_table(rows, SCHEMA))
                write_cpu += time.process_time() - t1
                n_rows += len(rows)
                skipped_samples.extend(skipped)
                names.append(scene["name"])
            t1 = time.process_time()
        digest, footer = file_sha256(tmp), footer_sha256(tmp)
        replace(tmp, path)
        write_cpu += time.process_time() - t1
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {"file": name, "index": index, "rows": n_rows, "scenes": names, "sha256": digest,
            "footer_sha256": footer, "skipped": {"scenes": skipped_scenes, "samples": skipped_samples,
                                                 "map_records": ctx.map_records_skipped()},
            _CPU: {"scenes_cpu": rows_cpu, "writing_cpu": write_cpu}}


#: Key of a shard result's CPU seconds (taken out before the entry goes into the manifest).
_CPU = "_cpu_seconds"


def partial_name(name: str, run_id: str) -> str:
    """The temporary name of ``name`` while run ``run_id`` writes it."""
    return f"{name}.{run_id}{PARTIAL_SUFFIX}"


# ---------------------------------------------------------------------------------------------- entry point

def convert(cfg: ConvertConfig, progress: bool = True) -> ConvertSummary:
    """Convert ``cfg.dataroot`` into shards under ``cfg.out_dir``; returns what was written.

    Raises DatasetError (bad input), OutputError (OUT not writable or holding data this run must not replace),
    Interrupted (SIGTERM / SIGINT), each with a one-line message; on any of them only this run's temporary
    files are removed, and an existing set that ``overwrite`` was to replace is untouched.
    """
    t0 = time.time()
    out = Path(cfg.out_dir)
    mode = _output_mode(cfg, out)
    phases = {}
    tables = NuScenesTables.load(cfg.dataroot, cfg.version, check_references=not cfg.skip_bad, sweeps=False,
                                 channels=(LIDAR_CHANNEL, *CAMERA_CHANNELS), parallel=cfg.workers > 1)
    gc.freeze()               # the tables live to the end: keep the collector (and its page writes) off them
    phases["tables"] = time.time() - t0
    phases["tables_peak_rss_mib"] = _peak_rss_mib()
    splits = scene_splits(cfg.dataroot, cfg.version, cfg.splits_file)
    scenes = sorted(tables.records["scene"], key=lambda s: s["name"])
    unknown = [s["name"] for s in scenes if s["name"] not in splits]
    if unknown and not cfg.skip_bad:
        raise DatasetError(f"scene {unknown[0]!r} is in no split of {cfg.dataroot} ({cfg.version})"
                           + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""))
    selected = [s for s in scenes if s["name"] in splits and (cfg.split == "all" or splits[s["name"]] == cfg.split)]
    if not selected:
        raise DatasetError(f"{tables.path_of('scene')}: no scene to convert ({len(scenes)} scenes in the table, "
                           f"{len(unknown)} in no split, none in split {cfg.split!r})")
    jobs = [(i, [s["token"] for s in selected[j:j + cfg.scenes_per_shard]])
            for i, j in enumerate(range(0, len(selected), cfg.scenes_per_shard))]
    reused = _reusable_shards(cfg, out, jobs) if mode == "resume" else {}

    phases["index"] = time.time() - t0 - phases["tables"]
    run_id = secrets.token_hex(RUN_ID_BYTES)
    build = _make_build_folder(out, mode)
    with _locked(out), _stop_on_signals():
        if mode == "resume":
            _remove_dead_runs_partials(build)
        try:
            t1 = time.time()
            manifest = _convert_into(cfg, tables, splits, unknown, jobs, reused, build, run_id, progress, phases)
            phases["shards"] = time.time() - t1
        except BaseException as exc:
            _clean_up(build, run_id, remove_folder=mode == "replace")
            if isinstance(exc, OSError):
                raise _output_error(exc, build) from None
            raise
        if mode == "replace":
            try:
                swap_folders(build, out)
            except OSError as exc:
                shutil.rmtree(build, ignore_errors=True)
                raise _output_error(exc, out) from None
    skipped = manifest["skipped"]
    return ConvertSummary(str(out), len(manifest["shards"]), sum(s["rows"] for s in manifest["shards"]),
                          len(reused), dict(skipped["counts"]), time.time() - t0, replaced=mode == "replace",
                          phases=phases)


def _convert_into(cfg: ConvertConfig, tables: NuScenesTables, splits: dict[str, str], unknown: list[str],
                  jobs: list, reused: dict[int, dict], build: Path, run_id: str, progress: bool,
                  phases: dict) -> dict:
    """Write the shards of ``jobs`` (but the ``reused`` ones) and the manifest into ``build``; the manifest.
    The CPU seconds of the shards are added up in ``phases``."""
    global _CTX
    manifest = _new_manifest(cfg, tables, len(jobs))
    manifest["skipped"]["not_in_split"] = [{"scene": n, "reason": "in no split"} for n in unknown]
    manifest["shards"] = [reused[i] for i in sorted(reused)]
    _recount(manifest)
    _write_manifest(build, manifest)
    todo = [job for job in jobs if job[0] not in reused]

    _CTX = _Context(cfg, tables, splits, build, run_id)
    bar = progress_bar(len(todo), progress, "shard", "convert")
    try:
        if cfg.workers > 1 and len(todo) > 1:
            with worker_pool(min(cfg.workers, len(todo))) as pool:
                for result in pool.imap_unordered(_convert_shard, todo):
                    _record(manifest, _add_cpu(phases, result))
                    _write_manifest(build, manifest)
                    bar.update(1)
        else:
            for job in todo:
                _record(manifest, _add_cpu(phases, _convert_shard(job)))
                _write_manifest(build, manifest)
                bar.update(1)
    finally:
        bar.close()
        _CTX = None
    rows = sum(e["rows"] for e in manifest["shards"])
    if rows == 0:
        counts = manifest["skipped"]["counts"]
        raise DatasetError(f"{cfg.dataroot}: nothing to convert: every selected scene or sample was skipped "
                           f"({counts['scenes']} scenes, {counts['samples']} samples; the reasons are in "
                           f"{build / MANIFEST})")
    manifest["complete"] = True
    _write_manifest(build, manifest)
    return manifest


def _output_mode(cfg: ConvertConfig, out: Path) -> str:
    """How OUT is written: "new" (missing or empty), "resume" (continue the set in it) or "replace"
    (``overwrite`` of an existing set); OutputError when OUT must not be written."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{parent}: is a file, so {out} cannot be created")
        if parent.exists():
            break
    try:
        content = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    except OSError as exc:
        raise _output_error(exc, out) from None
    if not content:
        return "new"
    has_set = (out / MANIFEST).is_file()
    if cfg.resume:
        if not has_set:
            raise OutputError(f"{out}: holds {len(content)} files but no {MANIFEST}: nothing to resume; convert "
                              f"into a new or empty folder")
        return "resume"
    if cfg.overwrite:
        if not has_set:
            raise OutputError(f"{out}: holds {len(content)} files but no {MANIFEST} (not a genad shard set); "
                              f"--overwrite replaces only a shard set: convert into a new or empty folder")
        return "replace"
    what = "a shard set" if has_set else f"{len(content)} files ({', '.join(content[:3])}{', ...' if len(content) > 3 else ''})"
    raise OutputError(f"{out}: not empty (holds {what}); convert into a new or empty folder, or pass --overwrite to "
                      f"replace a shard set (the old one stays until the new one is complete) or --resume to continue it")


def _make_build_folder(out: Path, mode: str) -> Path:
    """The folder the run writes into: OUT itself, or a new temporary sibling of it for "replace"."""
    try:
        if mode != "replace":
            out.mkdir(parents=True, exist_ok=True)
            return out
        return Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.new-"))
    except OSError as exc:
        raise _output_error(exc, out) from None


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (``flock`` on the folder itself, where the system has it): a second
    convert into the same folder stops with an OutputError instead of writing beside this one."""
    try:
        import fcntl
    except ImportError:                 # no flock (Windows): no lock
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputError(f"{folder}: another genad-data convert is writing into this folder") from None
        yield
    finally:
        os.close(fd)


def _remove_dead_runs_partials(folder: Path) -> None:
    """Remove the partial shards of earlier runs into ``folder`` that died (named by their run id); other
    ``*.partial`` files (not genad's) are left alone."""
    for tmp in folder.glob(f"*{PARTIAL_SUFFIX}"):
        if _RUN_PARTIAL.match(tmp.name):
            tmp.unlink(missing_ok=True)


def _clean_up(build: Path, run_id: str, remove_folder: bool) -> None:
    """Remove what this run created and must not leave: its partial shards (a worker stopped by
    ``Pool.terminate`` cannot), or the whole temporary build folder."""
    if remove_folder:
        shutil.rmtree(build, ignore_errors=True)
        return
    for tmp in build.glob(f"*.{run_id}{PARTIAL_SUFFIX}"):
        tmp.unlink(missing_ok=True)


def _output_error(exc: OSError, where: Path) -> OutputError:
    """A one-line OutputError for a failed write (ENOSPC, EROFS, EFBIG, EACCES, a file in place of a folder)."""
    path = exc.filename or where
    reason = exc.strerror or " ".join(str(exc).split())
    hint = {errno.ENOSPC: "the disk is full", errno.EROFS: "the file system is read-only",
            errno.EFBIG: "the file is larger than the file system allows", errno.EDQUOT: "the disk quota is exceeded",
            errno.EACCES: "no permission", errno.ENOTDIR: "a file is in place of a folder"}.get(exc.errno)
    return OutputError(f"{path}: cannot write ({reason}{'; ' + hint if hint and hint not in reason else ''}); "
                       f"this run's temporary files were removed")


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """Within the block SIGTERM (and SIGINT) raise ``Interrupted`` in the main thread, so that the pool is
    terminated and the temporary files removed; the previous handlers come back afterwards."""
    def stop(signum, frame) -> None:
        raise Interrupted(signum)

    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            old[sig] = signal.signal(sig, stop)
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _new_manifest(cfg: ConvertConfig, tables: NuScenesTables, planned: int) -> dict:
    return {"format": MANIFEST_FORMAT, "schema_version": SCHEMA_VERSION, "complete": False, "planned_shards": planned,
            "source": {"dataroot": str(cfg.dataroot), "version": cfg.version, "split": cfg.split,
                       "tables": dict(tables.counts)},
            "settings": cfg.settings(), "shards": [],
            "skipped": {"not_in_split": [], "scenes": [], "samples": [], "counts": {}}}


def _peak_rss_mib() -> float | None:
    """This process's peak resident set so far (MiB; None where the system does not say)."""
    try:
        import resource
    except ImportError:
        return None
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _add_cpu(phases: dict, result: dict) -> dict:
    """The manifest entry of a shard result; its CPU seconds go into ``phases``."""
    for key, seconds in result.pop(_CPU).items():
        phases[key] = phases.get(key, 0.0) + seconds
    return result


def _record(manifest: dict, entry: dict) -> None:
    """Add a shard's entry and recount what was skipped (per shard entries + scenes in no split)."""
    manifest["shards"].append(entry)
    manifest["shards"].sort(key=lambda e: e["index"])
    _recount(manifest)


def _recount(manifest: dict) -> None:
    skipped = manifest["skipped"]
    skipped["scenes"] = skipped["not_in_split"] + [s for e in manifest["shards"] for s in e["skipped"]["scenes"]]
    skipped["samples"] = [s for e in manifest["shards"] for s in e["skipped"]["samples"]]
    # map records left out at load (invalid polygons, lines without nodes, ...): the same per location in every
    # shard that loaded that location's map, so merged per location, not summed over shards
    maps: dict[str, dict[str, int]] = {}
    for e in manifest["shards"]:
        for location, counts in e["skipped"].get("map_records", {}).items():
            maps.setdefault(location, {}).update(counts)
    skipped["map_records"] = maps
    skipped["counts"] = {"scenes": len(skipped["scenes"]), "samples": len(skipped["samples"])}
    if maps:
        skipped["counts"]["map_records"] = sum(sum(c.values()) for c in maps.values())


def _write_manifest(out: Path, manifest: dict) -> None:
    write_json(out / MANIFEST, manifest, compact=False)


def _reusable_shards(cfg: ConvertConfig, out: Path, jobs) -> dict[int, dict]:
    """Shards of a previous run with the same settings whose files verify against the manifest (entries without
    a footer checksum, from an older genad, are converted again)."""
    path = out / MANIFEST
    if not path.exists():
        return {}
    try:
        previous = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise OutputError(f"{path}: not valid JSON ({' '.join(str(exc).split())}; truncated?); cannot resume: "
                          f"convert into a new folder, or with --overwrite") from None
    except OSError as exc:
        raise _output_error(exc, path) from None
    if not isinstance(previous, dict) or not isinstance(previous.get("shards"), list):
        raise OutputError(f"{path}: not a shards manifest (a JSON object with a 'shards' list); cannot resume")
    if previous.get("settings") != cfg.settings() or previous.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: written with other settings {previous.get('settings')}; "
                         f"convert into a new folder or drop --resume")
    planned = {i: tokens for i, tokens in jobs}
    keep = {}
    for entry in previous["shards"]:
        if not isinstance(entry, dict):
            continue
        index = entry.get("index")
        if not isinstance(index, int) or index not in planned or entry.get("file") != f"shard-{index:05d}.parquet":
            continue
        file = out / entry["file"]
        if not file.is_file() or "footer_sha256" not in entry:
            continue
        try:
            if file_sha256(file) == entry.get("sha256") and footer_sha256(file) == entry["footer_sha256"]:
                keep[index] = entry
        except (OSError, ShardError):
            continue
    return keep
