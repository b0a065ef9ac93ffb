"""The converter end to end: shards and manifest, resume after a kill, atomicity, bad input, the read API."""
from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.data import main as genad_data
from genad_data.convert import pipeline
from genad_data.convert.pipeline import ConvertConfig, convert
from genad_data.nuscenes.tables import DatasetError
from genad_data.shards.reader import ShardError, Shards
from genad_data.shards.schema import GROUND_TRUTH_COLUMNS, SCHEMA, SCHEMA_VERSION, SCHEMA_VERSION_KEY
from genad_data.synth.generate import SynthConfig, synthesize

VERSION = "v1.0-trainval"


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory) -> Path:
    """4 synthetic scenes × 8 keyframes with small images (scene-0001..0003 train, scene-0003 val)."""
    root = tmp_path_factory.mktemp("nuscenes")
    synthesize(SynthConfig(out_dir=root, version=VERSION, num_scenes=4, keyframes_per_scene=8, image_width=160,
                           image_height=90, seed=3), progress=False)
    return root


@pytest.fixture(scope="module")
def reference(dataroot, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    convert(ConvertConfig(dataroot=dataroot, out_dir=out, version=VERSION, scenes_per_shard=1), progress=False)
    return out


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.parquet"))}


def test_shards_manifest_and_rows(dataroot, reference):
    manifest = json.loads((reference / "manifest.json").read_text())
    assert manifest["complete"] and manifest["schema_version"] == SCHEMA_VERSION
    assert [e["file"] for e in manifest["shards"]] == [f"shard-{i:05d}.parquet" for i in range(4)]
    assert all(e["rows"] == 8 for e in manifest["shards"])
    assert manifest["skipped"]["counts"] == {"scenes": 0, "samples": 0}   # and no map record left out
    for e in manifest["shards"]:
        assert hashlib.sha256((reference / e["file"]).read_bytes()).hexdigest() == e["sha256"]
    shards = Shards.open(reference)
    shards.check_schema()
    table = shards.read(columns=["scene_name", "index_in_scene", "timestamp_us", "split"])
    assert table.num_rows == 32
    names = table.column("scene_name").to_pylist()
    stamps = table.column("timestamp_us").to_pylist()
    assert names == sorted(names)                       # rows sorted by scene ...
    for n in set(names):                                # ... then by time
        mine = [t for t, m in zip(stamps, names) if m == n]
        assert mine == sorted(mine) and len(mine) == 8
    splits = json.loads((dataroot / "splits.json").read_text())
    for name, split in zip(names, table.column("split").to_pylist()):
        assert name in splits[split]


def test_read_api_splits_columns_and_typed_records(reference):
    shards = Shards.open(reference)
    val = shards.read(columns=["sample_token"], split="val")
    train = shards.read(columns=["sample_token"], split="train")
    assert val.num_rows + train.num_rows == 32 and val.num_rows == 8
    gt = shards.read(columns=GROUND_TRUTH_COLUMNS)
    assert "cam_jpeg" not in gt.column_names
    kf = next(shards.records(columns=["sample_token", "ego2global", "ego2img", "ego_future_poses", "box_center_m",
                                      "map_points_m", "cam_channel"]))
    assert kf.ego2global.shape == (4, 4) and np.allclose(kf.ego2global[3], [0, 0, 0, 1])
    assert kf.ego2img.shape == (6, 4, 4) and kf.ego_future_poses.shape == (6, 3)
    assert kf.box_center_m.ndim == 2 and kf.box_center_m.shape[1] == 3
    assert all(p.shape[1] == 2 for p in kf.map_points_m) and len(kf.cam_channel) == 6
    assert shards.keyframe(kf.sample_token, ["sample_token"]).sample_token == kf.sample_token


def test_resume_after_a_kill_gives_identical_shards(dataroot, reference, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "cli.data", "convert", str(dataroot), str(out), "--version", VERSION,
           "--scenes-per-shard", "1", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[3], start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        m = out / "manifest.json"
        if m.exists() and json.loads(m.read_text())["shards"]:
            os.killpg(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.05)
    proc.wait()
    manifest = json.loads((out / "manifest.json").read_text())
    listed = {e["file"] for e in manifest["shards"]}
    # Whatever is on disk, only complete shards are listed, and every listed one verifies.
    for e in manifest["shards"]:
        assert hashlib.sha256((out / e["file"]).read_bytes()).hexdigest() == e["sha256"]
    # A half-written shard of a killed run, the user's own *.partial file, and a file that looks like a shard
    # but is not listed.
    (out / "shard-00003.parquet.0123456789ab.partial").write_bytes(b"PAR1 half")
    (out / "shard-00003.parquet.partial").write_bytes(b"the user's own file")
    if "shard-00002.parquet" not in listed:
        (out / "shard-00002.parquet").write_bytes(b"not a parquet file")
    result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(out), "--version", VERSION,
                                             "--scenes-per-shard", "1", "--resume", "--quiet"])
    assert result.exit_code == 0, result.output
    assert f"{len(listed)} reused" in result.output
    assert _digests(out) == _digests(reference)
    # Only the dead runs' partial shards are removed; the user's file is not genad's to delete.
    assert [p.name for p in out.glob("*.partial")] == ["shard-00003.parquet.partial"]


def test_resume_redoes_a_shard_that_no_longer_verifies(dataroot, reference, tmp_path):
    out = tmp_path / "corrupt"
    shutil.copytree(reference, out)
    data = bytearray((out / "shard-00001.parquet").read_bytes())
    data[100] ^= 0xFF
    (out / "shard-00001.parquet").write_bytes(bytes(data))
    summary = convert(ConvertConfig(dataroot=dataroot, out_dir=out, version=VERSION, scenes_per_shard=1,
                                    resume=True), progress=False)
    assert summary.reused_shards == 3
    assert _digests(out) == _digests(reference)


def test_resume_refuses_other_settings(dataroot, reference, tmp_path):
    out = tmp_path / "other"
    shutil.copytree(reference, out)
    with pytest.raises(ValueError, match="other settings"):
        convert(ConvertConfig(dataroot=dataroot, out_dir=out, version=VERSION, scenes_per_shard=2, resume=True),
                progress=False)


def test_parallel_conversion_equals_serial(dataroot, reference, tmp_path):
    out = tmp_path / "parallel"
    convert(ConvertConfig(dataroot=dataroot, out_dir=out, version=VERSION, scenes_per_shard=1, workers=2),
            progress=False)
    assert _digests(out) == _digests(reference)


def _copy_dataset(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.jpg", "*.pcd.bin"))
    for jpg in src.glob("samples/CAM_*/*.jpg"):            # images are needed; hard-link them (a symlink out of
        target = dst / jpg.relative_to(src)                # the dataroot is refused)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.link(jpg, target)
    return dst


def test_truncated_table_is_an_error_naming_the_file(dataroot, tmp_path):
    root = _copy_dataset(dataroot, tmp_path / "data")
    path = root / VERSION / "sample_annotation.json"
    path.write_text(path.read_text()[:5000])
    result = CliRunner().invoke(genad_data, ["convert", str(root), str(tmp_path / "out"), "--version", VERSION])
    assert result.exit_code == 2
    assert "sample_annotation.json" in result.output and "not valid JSON" in result.output
    assert not (tmp_path / "out" / "shard-00000.parquet").exists()


def test_missing_table_and_dangling_token(dataroot, tmp_path):
    root = _copy_dataset(dataroot, tmp_path / "data")
    (root / VERSION / "visibility.json").unlink()
    with pytest.raises(DatasetError, match="visibility.json: table 'visibility' is missing"):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out", version=VERSION), progress=False)
    shutil.copy(dataroot / VERSION / "visibility.json", root / VERSION / "visibility.json")
    sd_path = root / VERSION / "sample_data.json"
    records = json.loads(sd_path.read_text())
    bad = records[3]["token"]
    records[3]["ego_pose_token"] = "f" * 32
    sd_path.write_text(json.dumps(records))
    with pytest.raises(DatasetError, match=rf"sample_data.json: record {bad} field 'ego_pose_token' refers to missing ego_pose"):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out", version=VERSION), progress=False)
    # With --skip-bad the sample that needs the missing pose is skipped and counted; the rest converts.
    summary = convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out2", version=VERSION, skip_bad=True),
                      progress=False)
    assert summary.rows == 31 and summary.skipped == {"scenes": 0, "samples": 1}
    manifest = json.loads((tmp_path / "out2" / "manifest.json").read_text())
    assert manifest["skipped"]["samples"][0]["sample"] == records[3]["sample_token"]


def test_missing_image_and_missing_map(dataroot, tmp_path):
    root = _copy_dataset(dataroot, tmp_path / "data")
    victim = sorted(root.glob("samples/CAM_BACK/*.jpg"))[2]
    victim.unlink()
    with pytest.raises(DatasetError, match=re.escape(victim.name)):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out", version=VERSION), progress=False)
    summary = convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out2", version=VERSION, skip_bad=True),
                      progress=False)
    assert summary.rows == 31 and summary.skipped["samples"] == 1
    # A location without its map file: every scene there is skipped (and counted) or the run stops.
    (root / "maps" / "expansion" / "singapore-onenorth.json").unlink()
    with pytest.raises(DatasetError, match="no map expansion file for location 'singapore-onenorth'"):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out3", version=VERSION), progress=False)
    # Skipping every scene converts nothing: an error, not an empty set (the manifest lists the reasons).
    with pytest.raises(DatasetError, match="nothing to convert: every selected scene or sample was skipped "
                                           r"\(4 scenes"):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out4", version=VERSION, skip_bad=True),
                progress=False)
    manifest = json.loads((tmp_path / "out4" / "manifest.json").read_text())
    assert not manifest["complete"] and manifest["skipped"]["counts"]["scenes"] == 4


def test_schema_version_is_checked(reference, tmp_path):
    out = tmp_path / "old"
    shutil.copytree(reference, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["schema_version"] = 0
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match="schema version 0"):
        Shards.open(out)
    assert SCHEMA.metadata[SCHEMA_VERSION_KEY] == str(SCHEMA_VERSION).encode()


def test_cli_inspect_and_show(reference, tmp_path):
    runner = CliRunner()
    result = runner.invoke(genad_data, ["inspect", str(reference)])
    assert result.exit_code == 0, result.output
    assert "keyframes        32" in result.output and "command mix" in result.output
    report = json.loads(runner.invoke(genad_data, ["inspect", str(reference), "--json"]).output)
    table = Shards.open(reference).read(columns=["box_label", "driving_command"])
    assert report["boxes"] == sum(len(v) for v in table.column("box_label").to_pylist())
    assert sum(report["command_mix"].values()) == 32
    token = Shards.open(reference).read(columns=["sample_token"]).column("sample_token")[5].as_py()
    png = tmp_path / "kf.png"
    result = runner.invoke(genad_data, ["show", str(reference), "--sample", token, "--out", str(png)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    missing = runner.invoke(genad_data, ["show", str(reference), "--sample", "nope", "--out", str(png)])
    assert missing.exit_code == 2 and "no keyframe with sample token 'nope'" in missing.output


# ============================================================================ safety: nothing outside gets in

def test_a_table_path_outside_the_dataroot_stops_the_run(dataroot, tmp_path):
    root = _copy_dataset(dataroot, tmp_path / "data")
    sd_path = root / VERSION / "sample_data.json"
    records = json.loads(sd_path.read_text())
    victim = next(r for r in records if r["filename"].startswith("samples/CAM_FRONT/"))
    for bad in ("/etc/passwd", "../../../../etc/hostname"):
        victim["filename"] = bad
        sd_path.write_text(json.dumps(records))
        result = CliRunner().invoke(genad_data, ["convert", str(root), str(tmp_path / "out"), "--version", VERSION,
                                                 "--quiet"])
        assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
        assert f"sample_data.json: record '{victim['token']}' field 'filename' = {bad!r}" in result.output
        shutil.rmtree(tmp_path / "out", ignore_errors=True)
    # a map expansion file that links out of the dataroot
    records = json.loads((dataroot / VERSION / "sample_data.json").read_text())
    sd_path.write_text(json.dumps(records))
    map_file = root / "maps" / "expansion" / "singapore-onenorth.json"
    map_file.rename(tmp_path / "elsewhere.json")
    map_file.symlink_to(tmp_path / "elsewhere.json")
    with pytest.raises(DatasetError, match="map expansion file of location 'singapore-onenorth' .* leads outside"):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / "out2", version=VERSION), progress=False)


# ============================================================================ faults: nothing existing is lost

def _state(folder: Path) -> dict[str, str]:
    """Every file of a folder (and of its siblings: no temporary folder may be left) with its SHA-256."""
    out = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}
    return out | {"siblings": sorted(p.name for p in folder.parent.iterdir())}


def test_convert_refuses_a_folder_that_is_not_empty(dataroot, reference, tmp_path):
    out = tmp_path / "set"
    shutil.copytree(reference, out)
    before = _state(out)
    result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(out), "--version", VERSION, "--quiet"])
    assert result.exit_code == 2 and result.output.count("\n") == 1
    assert "not empty (holds a shard set)" in result.output and "--overwrite" in result.output
    assert _state(out) == before
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    for flags in ([], ["--overwrite"], ["--resume"]):
        result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(other), "--version", VERSION,
                                                 "--quiet", *flags])
        assert result.exit_code == 2 and "notes.txt" in result.output or "no manifest.json" in result.output
        assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    with pytest.raises(ValueError, match="give one of them"):
        ConvertConfig(dataroot=dataroot, out_dir=out, resume=True, overwrite=True)


def test_overwrite_builds_beside_and_swaps_in_only_on_success(dataroot, reference, tmp_path):
    out = tmp_path / "set"
    shutil.copytree(reference, out)                              # 4 shards of 1 scene
    # A failing run (an image goes missing) leaves the old set exactly as it was, and no temporary folder.
    root = _copy_dataset(dataroot, tmp_path / "data")
    sorted(root.glob("samples/CAM_BACK/*.jpg"))[20].unlink()
    before = _state(out)
    with pytest.raises(DatasetError):
        convert(ConvertConfig(dataroot=root, out_dir=out, version=VERSION, scenes_per_shard=2, overwrite=True),
                progress=False)
    assert _state(out) == before
    # A successful one replaces it: 2 shards of 2 scenes, no stale shard files, no temporary folder.
    summary = convert(ConvertConfig(dataroot=dataroot, out_dir=out, version=VERSION, scenes_per_shard=2,
                                    overwrite=True), progress=False)
    assert summary.replaced and summary.shards == 2
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "shard-00000.parquet", "shard-00001.parquet"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "set"]
    assert Shards.open(out).num_rows == 32


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EFBIG, errno.EROFS])
def test_write_errors_are_one_line_and_leave_no_temporary_files(dataroot, reference, tmp_path, monkeypatch, code):
    real = pq.ParquetWriter

    class Failing(real):
        calls = 0

        def write_table(self, table, *args, **kwargs):
            Failing.calls += 1
            if Failing.calls == 3:                      # the third scene: shards 0 and 1 are complete
                raise OSError(code, os.strerror(code))
            return super().write_table(table, *args, **kwargs)

    monkeypatch.setattr(pipeline.pq, "ParquetWriter", Failing)
    out = tmp_path / "new"
    result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(out), "--version", VERSION,
                                             "--scenes-per-shard", "1", "--quiet"])
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert os.strerror(code) in result.output and "temporary files were removed" in result.output
    assert "Traceback" not in result.output and not list(out.glob("*.partial"))
    assert [e["file"] for e in json.loads((out / "manifest.json").read_text())["shards"]] == [
        "shard-00000.parquet", "shard-00001.parquet"]                     # resumable
    # With --overwrite the set it was to replace stays as it was.
    Failing.calls = 0
    existing = tmp_path / "set"
    shutil.copytree(reference, existing)
    before = _state(existing)
    with pytest.raises(pipeline.OutputError, match=os.strerror(code)):
        convert(ConvertConfig(dataroot=dataroot, out_dir=existing, version=VERSION, scenes_per_shard=2,
                              overwrite=True), progress=False)
    assert _state(existing) == before


def test_a_file_in_place_of_a_folder_and_a_read_only_folder(dataroot, tmp_path):
    (tmp_path / "file").write_text("x")
    result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(tmp_path / "file" / "out" / "deeper"),
                                             "--version", VERSION, "--quiet"])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "Traceback" not in result.output
    assert f"error: {tmp_path / 'file'}: is a file" in result.output
    with pytest.raises(pipeline.OutputError, match="exists and is not a folder"):      # (click refuses it first)
        convert(ConvertConfig(dataroot=dataroot, out_dir=tmp_path / "file", version=VERSION), progress=False)
    assert (tmp_path / "file").read_text() == "x"
    if os.geteuid() == 0:
        pytest.skip("root ignores folder permissions")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(locked / "out"), "--version", VERSION,
                                                 "--quiet"])
    finally:
        locked.chmod(0o755)
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "Permission denied" in result.output


def test_resume_with_a_damaged_manifest_names_the_file(dataroot, reference, tmp_path):
    out = tmp_path / "set"
    shutil.copytree(reference, out)
    path = out / "manifest.json"
    for content in (path.read_text()[:300], "[]"):
        path.write_text(content)
        result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(out), "--version", VERSION,
                                                 "--scenes-per-shard", "1", "--resume", "--quiet"])
        assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
        assert f"error: {path}: " in result.output and "cannot resume" in result.output


def test_a_second_convert_into_the_same_folder_is_refused(dataroot, tmp_path):
    import fcntl

    out = tmp_path / "busy"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)                  # as a running convert holds it
        with pytest.raises(pipeline.OutputError, match="another genad-data convert is writing into this folder"):
            convert(ConvertConfig(dataroot=dataroot, out_dir=out, version=VERSION), progress=False)
    finally:
        os.close(fd)


#: Runs the CLI with every scene taking at least ``sys.argv[1]`` seconds, so that a signal finds the run busy.
_SLOW_CLI = ("import sys, time; import genad_data.convert.pipeline as p; rows = p._scene_rows; "
             "pause = float(sys.argv.pop(1)); "
             "p._scene_rows = lambda ctx, scene: (time.sleep(pause), rows(ctx, scene))[1]; "
             "from cli.data import main; sys.argv[0] = 'genad-data'; main()")


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat_file in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat_file.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat_file.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_slow(dataroot: Path, out: Path, *flags: str, pause: float = 0.4) -> subprocess.Popen:
    cmd = [sys.executable, "-c", _SLOW_CLI, str(pause), "convert", str(dataroot), str(out), "--version", VERSION,
           "--scenes-per-shard", "1", "--quiet", *flags]
    return subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[3], stderr=subprocess.PIPE, text=True)


def _wait_for_a_listed_shard(proc: subprocess.Popen, out: Path) -> None:
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        m = out / "manifest.json"
        if m.exists() and json.loads(m.read_text())["shards"]:
            return
        time.sleep(0.02)
    raise AssertionError("the conversion finished or stalled before a shard was listed")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG are Linux's")
def test_workers_die_with_a_killed_parent(dataroot, tmp_path):
    out = tmp_path / "killed"
    proc = _start_slow(dataroot, out, "--workers", "2", pause=60.0)      # a worker would finish its scene in 60 s
    try:
        deadline = time.time() + 60        # the conversion's pool (the manifest is written before it starts;
        workers: list[int] = []            # the tables may load in a pool of their own before that)
        while time.time() < deadline and not ((out / "manifest.json").exists() and len(workers) >= 2):
            workers = _children(proc.pid)
            time.sleep(0.02)
        assert len(workers) >= 2
    finally:
        proc.kill()
        proc.wait()
    deadline = time.time() + 5
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.05)
    alive = [w for w in workers if _alive(w)]
    for w in alive:                                   # (before the fix) do not leave them running
        os.kill(w, signal.SIGKILL)
    assert not alive


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_stops_cleanly_and_resume_completes(dataroot, reference, tmp_path, workers):
    out = tmp_path / "stopped"
    proc = _start_slow(dataroot, out, "--workers", workers)
    _wait_for_a_listed_shard(proc, out)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert err.count("\n") == 1 and "interrupted by SIGTERM" in err and "--resume" in err, err
    assert not list(out.glob("*.partial"))
    result = CliRunner().invoke(genad_data, ["convert", str(dataroot), str(out), "--version", VERSION,
                                             "--scenes-per-shard", "1", "--resume", "--quiet"])
    assert result.exit_code == 0, result.output
    assert _digests(out) == _digests(reference)
