"""``genad-data synth --sweeps``: non-keyframe sample_data and ego_pose records at nuScenes' sensor rates.

Two small worlds of the same arguments, one without and one with sweeps, are generated per module (2 scenes
× 6 keyframes, no images) and compared; a third, tiny one with ``--sweep-blobs`` checks the optional files.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.data import main as genad_data
from genad_data.classes import CAMERA_CHANNELS, LIDAR_CHANNEL, RADAR_CHANNELS
from genad_data.frames import yaw_to_quaternion
from genad_data.nuscenes.schema import TABLE_FIELDS
from genad_data.synth import generate
from genad_data.synth.generate import SynthConfig, synthesize
from genad_data.synth.scenario import AgentState, Scenario, ScenarioConfig
from genad_data.synth.sweeps import (
    SWEEP_CHANNELS,
    SWEEP_TAIL_S,
    agents_at,
    channel_clock,
    empty_radar_pcd,
    radar_phase_us,
    rate_hz,
)
from genad_data.synth.town import build_town

VERSION = "v1.0-trainval"
LOCATION = "singapore-onenorth"
SEED, SCENES, KEYFRAMES = 1, 2, 6
TABLES = ("attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
          "sample_annotation", "sample_data", "scene", "sensor", "visibility")
#: Sweeps between two keyframes of a channel: 0.5 s is 10 LIDAR_TOP periods, 6 camera periods, 6.5 radar periods.
SWEEPS_BETWEEN = {LIDAR_CHANNEL: {9}, **{c: {5} for c in CAMERA_CHANNELS}, **{r: {5, 6} for r in RADAR_CHANNELS}}


def _tables(root: Path) -> dict[str, list[dict]]:
    return {t: json.loads((root / VERSION / f"{t}.json").read_text()) for t in TABLES}


def _channels(tables) -> dict[str, str]:
    """calibrated_sensor token → channel."""
    sensor = {s["token"]: s["channel"] for s in tables["sensor"]}
    return {c["token"]: sensor[c["sensor_token"]] for c in tables["calibrated_sensor"]}


def _by_scene_channel(tables) -> dict[tuple[str, str], list[dict]]:
    """(scene token, channel) → that channel's sample_data in the scene, in time order."""
    channel, scene_of = _channels(tables), {s["token"]: s["scene_token"] for s in tables["sample"]}
    out: dict[tuple[str, str], list[dict]] = {}
    for r in tables["sample_data"]:
        out.setdefault((scene_of[r["sample_token"]], channel[r["calibrated_sensor_token"]]), []).append(r)
    return {k: sorted(v, key=lambda r: r["timestamp"]) for k, v in out.items()}


def _file_digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    """(root without sweeps, root with sweeps, their tables, the summary with sweeps) of the same arguments."""
    root = tmp_path_factory.mktemp("sweeps")
    plain = SynthConfig(out_dir=root / "keyframes", version=VERSION, num_scenes=SCENES, keyframes_per_scene=KEYFRAMES,
                        seed=SEED, location=LOCATION, write_images=False)
    synthesize(plain, progress=False)
    summary = synthesize(replace(plain, out_dir=root / "sweeps", sweeps=True), progress=False)
    return plain.out_dir, root / "sweeps", _tables(plain.out_dir), _tables(root / "sweeps"), summary


# =============================================================================================== keyframes unchanged

def test_keyframe_records_and_files_do_not_change(worlds):
    plain_root, sweeps_root, plain, sweeps, _ = worlds
    for table in ("sample", "sample_annotation", "instance", "scene", "calibrated_sensor", "sensor", "log", "map",
                  "category", "attribute", "visibility"):
        assert sweeps[table] == plain[table], table
    sd = {r["token"]: r for r in sweeps["sample_data"]}
    pose = {r["token"]: r for r in sweeps["ego_pose"]}
    strip = lambda r: {k: v for k, v in r.items() if k not in ("prev", "next")}   # noqa: E731
    for r in plain["sample_data"]:
        assert strip(sd[r["token"]]) == strip(r)        # same token, timestamp, file name, sample ...
    for p in plain["ego_pose"]:
        assert pose[p["token"]] == p
    # the keyframes' own chain is the sweeps' chain with the sweeps left out
    for r in plain["sample_data"]:
        for link in ("prev", "next"):
            t = sd[r["token"]][link]
            while t and not sd[t]["is_key_frame"]:
                t = sd[t][link]
            assert t == r[link]
    # files: the same bytes (but the two tables that gained records), and none for the new records
    grown = {f"{VERSION}/sample_data.json", f"{VERSION}/ego_pose.json"}
    a, b = _file_digests(sweeps_root), _file_digests(plain_root)
    assert set(a) == set(b) and {k for k in a if a[k] != b[k]} == grown


def test_converted_shards_are_identical(worlds, tmp_path):
    from genad_data.convert.pipeline import ConvertConfig, convert

    plain_root, sweeps_root, *_ = worlds
    out = {}
    for name, root in (("plain", plain_root), ("sweeps", sweeps_root)):
        convert(ConvertConfig(dataroot=root, out_dir=tmp_path / name, version=VERSION, include_images=False), progress=False)
        out[name] = sorted((tmp_path / name).glob("*.parquet"))
    assert [p.name for p in out["plain"]] == [p.name for p in out["sweeps"]] and out["plain"]
    for a, b in zip(out["plain"], out["sweeps"]):
        ta, tb = pq.read_table(a), pq.read_table(b)
        assert ta.num_rows > 0 and ta.schema.equals(tb.schema)
        for name in ta.column_names:    # NaN == NaN here (Table.equals says no): velocities of single boxes
            assert _same(ta[name].to_pylist(), tb[name].to_pylist()), (a.name, name)


def _same(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    return type(x) is type(y) and x == y


# =============================================================================================== the sweeps

def test_rates_counts_and_sweeps_between_keyframes(worlds):
    _, _, _, sweeps, summary = worlds
    chains = _by_scene_channel(sweeps)
    samples = {}
    for s in sweeps["sample"]:
        samples.setdefault(s["scene_token"], []).append(s)
    assert {ch for _, ch in chains} == set(SWEEP_CHANNELS) and len(chains) == SCENES * len(SWEEP_CHANNELS)
    for (scene, channel), recs in chains.items():
        rate = rate_hz(channel)
        t = np.array([r["timestamp"] for r in recs])
        # consecutive frames one period apart (the period rounded to the µs), over the whole scene
        assert np.all(np.abs(np.diff(t) - 1e6 / rate) <= 1.0), channel
        assert abs((len(t) - 1) / ((t[-1] - t[0]) / 1e6) - rate) < rate * 1e-4
        # from the channel's first keyframe to SWEEP_TAIL_S past the last sample: every frame of the clock
        end = max(s["timestamp"] for s in samples[scene]) + SWEEP_TAIL_S * 1e6
        assert len(t) == 1 + math.floor((end - t[0]) * rate / 1e6 + 1e-6), channel
        keys = np.flatnonzero([r["is_key_frame"] for r in recs])
        assert len(keys) == KEYFRAMES and keys[0] == 0
        assert set(np.diff(keys) - 1) <= SWEEPS_BETWEEN[channel] and set(np.diff(keys) - 1) & SWEEPS_BETWEEN[channel]
    assert summary.counts["sample_data"] == summary.counts["ego_pose"] == sum(len(v) for v in chains.values())
    # every sample has exactly one keyframe per channel, all 12 of them
    kf = {}
    channel = _channels(sweeps)
    for r in sweeps["sample_data"]:
        if r["is_key_frame"]:
            kf.setdefault(r["sample_token"], []).append(channel[r["calibrated_sensor_token"]])
    assert len(kf) == SCENES * KEYFRAMES and all(sorted(v) == sorted(SWEEP_CHANNELS) for v in kf.values())


def test_every_record_has_exactly_the_nuscenes_fields(worlds):
    _, _, _, sweeps, _ = worlds
    for table in ("sample_data", "ego_pose"):
        for rec in sweeps[table]:
            assert set(rec) == set(TABLE_FIELDS[table]), (table, sorted(set(rec) ^ set(TABLE_FIELDS[table])))
    assert all(type(r["is_key_frame"]) is bool and type(r["timestamp"]) is int for r in sweeps["sample_data"])


def test_chains_are_complete_and_time_ordered(worlds):
    _, _, _, sweeps, _ = worlds
    sd = {r["token"]: r for r in sweeps["sample_data"]}
    first = {s["scene_token"]: s["token"] for s in sweeps["sample"] if s["prev"] == ""}
    for (scene, channel), recs in _by_scene_channel(sweeps).items():
        start = [r for r in recs if r["sample_token"] == first[scene] and r["is_key_frame"]]
        assert len(start) == 1 and start[0]["prev"] == ""     # the chain starts at the first keyframe
        walked, token, prev = [], start[0]["token"], ""
        while token:
            r = sd[token]
            assert r["prev"] == prev
            walked.append(r)
            prev, token = token, r["next"]
        assert [r["token"] for r in walked] == [r["token"] for r in recs]
        assert all(a["timestamp"] < b["timestamp"] for a, b in zip(walked, walked[1:]))


def test_sweep_sample_token_is_the_next_keyframes_sample(worlds):
    _, _, _, sweeps, _ = worlds
    sample = {s["token"]: s for s in sweeps["sample"]}
    for (scene, channel), recs in _by_scene_channel(sweeps).items():
        scene_samples = sorted((s for s in sweeps["sample"] if s["scene_token"] == scene), key=lambda s: s["timestamp"])
        ext = "jpg" if channel in CAMERA_CHANNELS else "pcd.bin" if channel == LIDAR_CHANNEL else "pcd"
        for i, r in enumerate(recs):
            folder = "samples" if r["is_key_frame"] else "sweeps"
            assert r["filename"].startswith(f"{folder}/{channel}/") and r["filename"].endswith(f"__{r['timestamp']}.{ext}")
            if r["is_key_frame"]:
                continue
            following = [x for x in recs[i + 1:] if x["is_key_frame"]]
            if following:       # the sample of the next keyframe of the channel = the first sample after it in time
                assert r["sample_token"] == following[0]["sample_token"]
                assert r["sample_token"] == next(s["token"] for s in scene_samples if s["timestamp"] >= r["timestamp"])
            else:               # after the scene's last keyframe: the last sample
                assert r["sample_token"] == scene_samples[-1]["token"]
                assert r["timestamp"] > sample[r["sample_token"]]["timestamp"]


def test_every_sample_data_has_its_own_ego_pose_from_the_recording(worlds):
    _, _, _, sweeps, _ = worlds
    pose = {p["token"]: p for p in sweeps["ego_pose"]}
    assert len(pose) == len(sweeps["ego_pose"]) == len(sweeps["sample_data"])
    for r in sweeps["sample_data"]:
        assert r["ego_pose_token"] == r["token"] and pose[r["token"]]["timestamp"] == r["timestamp"]
    # the poses of the first scene, recomputed from its simulation (scene index 0, as synthesize numbers it)
    recording = Scenario(build_town(LOCATION, SEED), np.random.default_rng([SEED, 0]),
                         ScenarioConfig(num_keyframes=KEYFRAMES)).run()
    scene = sorted(sweeps["scene"], key=lambda s: s["name"])[0]
    start = next(s["timestamp"] for s in sweeps["sample"] if s["token"] == scene["first_sample_token"])
    mine = {s["token"] for s in sweeps["sample"] if s["scene_token"] == scene["token"]}
    recs = [r for r in sweeps["sample_data"] if r["sample_token"] in mine]
    xyyaw = recording.ego.pose_at(np.array([(r["timestamp"] - start) / 1e6 for r in recs]))
    for r, (x, y, yaw) in zip(recs, xyyaw):
        p = pose[r["token"]]
        np.testing.assert_allclose(p["translation"], [x, y, 0.0], atol=1e-9)
        np.testing.assert_allclose(p["rotation"], yaw_to_quaternion(yaw), atol=1e-9)
    speeds = np.hypot(*np.diff(xyyaw[np.argsort([r["timestamp"] for r in recs]), :2], axis=0).T)
    assert speeds.max() > 0.0      # the ego moves between sweeps


def test_trainval_sized_counts_match_nuscenes():
    """850 scenes × 40 keyframes: the sample_data (= ego_pose) count the clocks give, against nuScenes'
    2,631,083 (34,149 samples); per keyframe the same within 1 %."""
    kf = 40
    sample_ts = np.arange(kf, dtype=np.int64) * 500_000
    end = int(sample_ts[-1] + SWEEP_TAIL_S * 1e6)
    rig = generate.nuscenes_rig(640, 360)
    per_scene = len(channel_clock(sample_ts, rate_hz(LIDAR_CHANNEL), 0, end, snap=True).times_us)
    for cam in rig.cameras:
        off = generate._camera_offset_us(cam)
        per_scene += len(channel_clock(sample_ts + off, rate_hz(cam.channel), off, end, snap=True).times_us)
    for radar in RADAR_CHANNELS:
        per_scene += len(channel_clock(sample_ts, rate_hz(radar), radar_phase_us(radar), end, snap=False).times_us)
    total = 850 * per_scene
    assert abs(total / 2_631_083 - 1) < 0.01
    assert abs((per_scene / kf) / (2_631_083 / 34_149) - 1) < 0.01


def test_channel_clock_keyframes_and_errors():
    # a radar: keyframes are its frames nearest the sample times, sweeps keep the clock
    clock = channel_clock([0, 500_000, 1_000_000], 13, -30_000, 1_100_000, snap=False)
    t = clock.times_us
    assert np.all(np.abs(np.diff(t) - 1e6 / 13) <= 1)
    for k, target in enumerate((0, 500_000, 1_000_000)):
        assert np.argmin(np.abs(t - target)) == clock.key_index[k]
    assert t[-1] <= 1_100_000 < t[-1] + 1e6 / 13
    np.testing.assert_array_equal(clock.sample_index()[clock.key_index], [0, 1, 2])
    assert clock.sample_index()[-1] == 2 and clock.sample_index()[1] == 1
    with pytest.raises(ValueError, match="apart"):
        channel_clock([0, 10_000], 20, 0, 100_000, snap=True)


def test_agents_between_keyframes_are_interpolated():
    a = AgentState(7, "vehicle.car", (0.0, 0.0, 0.8), (1.9, 4.5, 1.6), math.pi - 0.1, 10.0, None)
    b = replace(a, center_m=(5.0, 1.0, 0.8), yaw_rad=-math.pi + 0.1, speed_mps=12.0)
    gone = AgentState(8, "human.pedestrian.adult", (1.0, 1.0, 0.9), (0.6, 0.7, 1.7), 0.0, 2.0, None)
    out = agents_at(np.array([0.0, 0.5]), [[a, gone], [b]], 0.25)
    got = {x.agent_id: x for x in out}
    np.testing.assert_allclose(got[7].center_m, (2.5, 0.5, 0.8))
    assert abs(abs(got[7].yaw_rad) - math.pi) < 1e-9 and got[7].speed_mps == pytest.approx(11.0)   # the short way
    np.testing.assert_allclose(got[8].center_m, (1.5, 1.0, 0.9))                                    # moved on
    assert agents_at(np.array([0.0, 0.5]), [[a], [b]], 0.5) == [b]
    np.testing.assert_allclose(agents_at(np.array([0.0, 0.5]), [[a], [b]], 0.6)[0].center_m,
                               (5.0 - 1.2 * math.cos(0.1), 1.0 - 1.2 * math.sin(0.1), 0.8))


# =============================================================================================== blobs and CLI

@pytest.fixture(scope="module")
def blob_world(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep_blobs")
    cfg = SynthConfig(out_dir=root / "blobs", version="v1.0-mini", num_scenes=1, keyframes_per_scene=3, seed=SEED,
                      image_width=64, image_height=36, sweeps=True, sweep_blobs=True)
    synthesize(cfg, progress=False)
    synthesize(replace(cfg, out_dir=root / "plain", sweeps=False, sweep_blobs=False), progress=False)
    return root / "blobs", root / "plain"


def test_sweep_blobs_give_every_record_its_file(blob_world):
    root, plain = blob_world
    tables = {t: json.loads((root / "v1.0-mini" / f"{t}.json").read_text()) for t in ("sample_data", "sensor", "calibrated_sensor")}
    channel = _channels(tables)
    radar = empty_radar_pcd()
    for r in tables["sample_data"]:
        data = (root / r["filename"]).read_bytes()
        ch = channel[r["calibrated_sensor_token"]]
        if ch in CAMERA_CHANNELS:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            assert image.shape == (36, 64, 3)
        elif ch == LIDAR_CHANNEL:
            assert len(data) % 20 == 0 and len(data) > 20 * 1000
        else:
            assert data == radar
    # the keyframes' files are those of a set without sweeps
    digests = _file_digests(root)
    for name, digest in _file_digests(plain).items():
        if name not in ("v1.0-mini/sample_data.json", "v1.0-mini/ego_pose.json"):
            assert digests[name] == digest, name
    sweep_lidar = sorted((root / "sweeps" / LIDAR_CHANNEL).iterdir())
    assert len(sweep_lidar) == 2 * 9 + 2 and len({p.read_bytes() for p in sweep_lidar}) == len(sweep_lidar)


def test_cli_sweeps_flags(tmp_path):
    runner = CliRunner()
    res = runner.invoke(genad_data, ["synth", str(tmp_path / "a"), "--scenes", "1", "--keyframes-per-scene", "2",
                                     "--no-images", "--sweeps", "--quiet", "--version", "v1.0-trainval"])
    assert res.exit_code == 0, res.output
    sd = json.loads((tmp_path / "a" / "v1.0-trainval" / "sample_data.json").read_text())
    assert sum(not r["is_key_frame"] for r in sd) > 0 and sum(r["is_key_frame"] for r in sd) == 2 * 12
    assert not (tmp_path / "a" / "sweeps").exists()
    res = runner.invoke(genad_data, ["synth", str(tmp_path / "b"), "--sweep-blobs", "--quiet"])
    assert res.exit_code == 2 and "needs --sweeps" in res.output


# =============================================================================================== the devkit

_DEVKIT_SWEEPS = """
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud, RadarPointCloud
out = {}
for name, (root, version) in ARGS["sets"].items():
    nusc = NuScenes(version=version, dataroot=root, verbose=False)
    walks = {}
    for scene in nusc.scene:
        sample = nusc.get("sample", scene["first_sample_token"])
        for channel, token in sample["data"].items():
            n, keys = 0, 0
            while token:
                sd = nusc.get("sample_data", token)
                nusc.get("ego_pose", sd["ego_pose_token"])
                assert nusc.get("sample", sd["sample_token"])["scene_token"] == scene["token"]
                n, keys, token = n + 1, keys + sd["is_key_frame"], sd["next"]
            walks[scene["name"] + "/" + channel] = [n, keys, scene["nbr_samples"]]
    res = {"walks": walks, "channels": sorted(nusc.sample[0]["data"])}
    if name == "blobs":
        last = nusc.sample[-1]
        pc, times = LidarPointCloud.from_file_multisweep(nusc, last, "LIDAR_TOP", "LIDAR_TOP", nsweeps=10)
        res["lidar_lags"] = sorted(set(round(float(t), 3) for t in times.ravel()))
        res["lidar_points"] = int(pc.points.shape[1])
        radar = RadarPointCloud.from_file(nusc.get_sample_data_path(last["data"]["RADAR_FRONT"]))
        res["radar_points"] = int(radar.points.shape[1])
    out[name] = res
RESULT = out
"""


def test_devkit_loads_sweeps_and_walks_every_chain(worlds, blob_world, devkit):
    _, sweeps_root, _, sweeps, _ = worlds
    blobs_root, _ = blob_world
    res = devkit(_DEVKIT_SWEEPS, sets={"sweeps": [str(sweeps_root), VERSION], "blobs": [str(blobs_root), "v1.0-mini"]})
    names = {s["token"]: s["name"] for s in sweeps["scene"]}
    expected = {f"{names[scene]}/{channel}": len(recs) for (scene, channel), recs in _by_scene_channel(sweeps).items()}
    walks = res["sweeps"]["walks"]
    assert {k: v[0] for k, v in walks.items()} == expected
    assert all(keys == nbr for _, keys, nbr in walks.values())
    assert res["sweeps"]["channels"] == sorted(SWEEP_CHANNELS)
    blobs = res["blobs"]
    # 10 LIDAR_TOP sweeps back from the last keyframe (itself and 9 sweeps), 0.05 s apart, from the files
    assert blobs["lidar_lags"] == [round(0.05 * i, 3) for i in range(10)] and blobs["lidar_points"] > 10 * 1000
    assert blobs["radar_points"] == 0
