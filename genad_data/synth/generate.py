"""``genad-data synth``: write a synthetic driving dataset laid out exactly like nuScenes.

Output under ``out_dir``::

    <version>/*.json                13 tables (streamed scene by scene; each file written atomically)
    samples/CAM_*/<log>__<CH>__<utime>.jpg, samples/LIDAR_TOP/...pcd.bin   keyframe blobs
    sweeps/<CH>/...                 non-keyframe blobs (only with ``sweep_blobs``; see ``sweeps.py``)
    maps/expansion/<location>.json  map expansion 1.3 for all four locations (the unused ones empty)
    maps/<token>.png                semantic-prior rasters named by map.json
    can_bus/scene-XXXX_<message>.json   CAN messages (none for the scenes nuScenes has none for)
    splits.json                     {"format": "genad.splits", "train": [scene names], "val": [...]} (or "test")

Scenes are simulated independently from ``(seed, simulation index)``, so output is byte-identical for the same
arguments whatever ``workers`` is. The simulation index of the i-th scene (names sorted) is
``simulation_offset + i``: a world with ``simulation_offset = K`` holds other drives through the same town as
the first K scenes of a world with offset 0 (a held-out test world for a model trained on that one).
"""
from __future__ import annotations

import json
import math
import multiprocessing
import os
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timedelta, timezone
from importlib import resources
from pathlib import Path

import numpy as np

from genad_data.atomic_io import write_bytes, write_json
from genad_data.classes import (
    ATTRIBUTES,
    CAMERA_CHANNELS,
    CATEGORIES,
    CATEGORY_DESCRIPTIONS,
    LIDAR_CHANNEL,
    LOCATIONS,
    RADAR_CHANNELS,
    VISIBILITY_LEVELS,
    visibility_token,
)
from genad_data.drawing import encode_png
from genad_data.frames import pose_matrix_2d, yaw_to_quaternion
from genad_data.nuscenes.splits import SPLITS_FILE, splits_document
from genad_data.progress import progress_bar
from genad_data.synth.can_bus import can_messages, write_can_bus
from genad_data.synth.lidar import cast_lidar, write_pcd_bin
from genad_data.synth.map_expansion import (
    empty_map_expansion,
    town_to_map_expansion,
    write_map_expansion,
    write_semantic_prior_png,
)
from genad_data.synth.render import (
    GroundScene,
    encode_jpeg,
    render_camera,
    visible_fractions,
)
from genad_data.rig import Rig, cam2ego, nuscenes_rig, sensor2ego
from genad_data.synth.scenario import (
    EGO_WHEELBASE_M,
    Scenario,
    ScenarioConfig,
    SceneRecording,
    ego_box_center,
)
from genad_data.synth.solids import building_solid, solid_for
from genad_data.synth.sweeps import (
    RADAR_RATE_HZ,
    SWEEP_CHANNELS,
    SWEEP_TAIL_S,
    agents_at,
    channel_clock,
    empty_radar_pcd,
    radar_phase_us,
    rate_hz,
)
from genad_data.synth.tables import TableSet, link_chain
from genad_data.synth.town import Town, build_town, make_token

VERSIONS = ("v1.0-mini", "v1.0-trainval", "v1.0-test")
#: nuScenes scenes that have no CAN bus data (the devkit's blacklist); synthetic scenes of these names get none.
CAN_BLACKLIST = frozenset((161, 162, 163, 164, 165, 166, 167, 168, 170, 171, 172, 173, 174, 175, 176,
                           309, 310, 311, 312, 313, 314))
ANNOTATION_RADIUS_M = 50.0   # agents farther from the ego's box centre are not annotated
SENSOR_RANGE_M = 72.0        # agents drawn in the images and hit by the lidar (its range is 70 m)
BASE_TIME_US = 1531281439_000000  # 2018-07-11, when nuScenes logs were being recorded
SCENE_SPACING_S = 120.0
BUILDING_RADIUS_M = 100.0


@dataclass(frozen=True)
class SynthConfig:
    """Arguments of ``genad-data synth`` (see the CLI for their meaning). Image size in pixels."""

    out_dir: Path
    version: str = "v1.0-mini"
    num_scenes: int = 2
    keyframes_per_scene: int = 40
    seed: int = 0
    location: str = "singapore-onenorth"
    image_width: int = 640
    image_height: int = 360
    write_images: bool = True
    workers: int = 1
    jpeg_quality: int = 90
    scenes_per_log: int = 12
    lidar_beams: int = 32
    lidar_azimuth_steps: int = 1084
    sweeps: bool = False        # non-keyframe sample_data + ego_pose records (and radar keyframes); see sweeps.py
    sweep_blobs: bool = False   # the files of those records too (sweep LiDAR is ray cast: slow)
    simulation_offset: int = 0  # scene i is simulated from (seed, simulation_offset + i); see the module docstring

    def __post_init__(self) -> None:
        if self.sweep_blobs and not self.sweeps:
            raise ValueError("--sweep-blobs writes the files of the sweeps: it needs --sweeps")
        if self.version not in VERSIONS:
            raise ValueError(f"--version must be one of {', '.join(VERSIONS)}, got {self.version!r}")
        if self.location not in LOCATIONS:
            raise ValueError(f"--location must be one of {', '.join(LOCATIONS)}, got {self.location!r}")
        if self.num_scenes < 1:
            raise ValueError("--scenes must be at least 1")
        if self.simulation_offset < 0:
            raise ValueError(f"--simulation-offset must be at least 0, got {self.simulation_offset}")
        if self.keyframes_per_scene < 2:
            raise ValueError("--keyframes-per-scene must be at least 2")
        if self.image_width < 16 or self.image_height < 16:
            raise ValueError("--image-size must be at least 16x16")
        scene_names(self.version, self.num_scenes)  # raises if the version has too few scene names


@dataclass
class SynthSummary:
    """What a run wrote (counts per table) and how long it took."""

    out_dir: str
    version: str
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


# ---------------------------------------------------------------------------------------------- scene names

def scene_names(version: str, num_scenes: int) -> dict[str, list[str]]:
    """Real nuScenes scene names for the synthetic scenes, by split (names decide splits in VAD-style tools)."""
    official = json.loads(resources.files("genad_data").joinpath("nuscenes_splits.json").read_text())
    if version == "v1.0-mini":
        pools = {"train": official["mini_train"], "val": official["mini_val"]}
    elif version == "v1.0-trainval":
        pools = {"train": official["train"], "val": official["val"]}
    else:
        pools = {"test": official["test"]}
    capacity = sum(len(p) for p in pools.values())
    if num_scenes > capacity:
        raise ValueError(f"{version} has {capacity} scene names; --scenes {num_scenes} is too many")
    if "test" in pools:
        return {"test": sorted(pools["test"])[:num_scenes]}
    ratio = len(pools["val"]) / capacity
    n_val = min(len(pools["val"]), max(1 if num_scenes > 1 else 0, int(round(num_scenes * ratio))))
    n_train = num_scenes - n_val
    if n_train > len(pools["train"]):
        n_train, n_val = len(pools["train"]), num_scenes - len(pools["train"])
    return {"train": sorted(pools["train"])[:n_train], "val": sorted(pools["val"])[:n_val]}


# ---------------------------------------------------------------------------------------------- static tables

def _static_tables(cfg: SynthConfig, names: list[str]) -> dict[str, list[dict]]:
    seed = cfg.seed
    tables: dict[str, list[dict]] = {}
    tables["category"] = [{"token": make_token("category", c), "name": c, "description": CATEGORY_DESCRIPTIONS[c]}
                          for c in CATEGORIES]
    tables["attribute"] = [{"token": make_token("attribute", a), "name": a, "description": d}
                           for a, d in ATTRIBUTES.items()]
    tables["visibility"] = [{"token": t, "level": lvl, "description": d} for t, (lvl, d) in VISIBILITY_LEVELS.items()]
    channels = [(c, "camera") for c in CAMERA_CHANNELS] + [(LIDAR_CHANNEL, "lidar")] + [(r, "radar") for r in RADAR_CHANNELS]
    tables["sensor"] = [{"token": make_token("sensor", c), "channel": c, "modality": m} for c, m in channels]
    n_logs = math.ceil(len(names) / cfg.scenes_per_log)
    vehicle = "n008" if cfg.location == "boston-seaport" else "n015"
    tz = "-0400" if cfg.location == "boston-seaport" else "+0800"
    logs = []
    for i in range(n_logs):
        start = _log_start_us(cfg, i)
        local = datetime.fromtimestamp(start / 1e6, tz=timezone.utc) + timedelta(hours=-4 if tz == "-0400" else 8)
        logs.append({"token": make_token(seed, "log", i),
                     "logfile": f"{vehicle}-{local:%Y-%m-%d-%H-%M-%S}{tz}",
                     "vehicle": vehicle, "date_captured": f"{local:%Y-%m-%d}", "location": cfg.location})
    tables["log"] = logs
    tables["map"] = [{"token": make_token(seed, "map", loc), "category": "semantic_prior",
                      "filename": f"maps/{make_token(seed, 'map', loc)}.png",
                      "log_tokens": [l["token"] for l in logs] if loc == cfg.location else []}
                     for loc in LOCATIONS]
    return tables


def _log_start_us(cfg: SynthConfig, log_index: int) -> int:
    return BASE_TIME_US + log_index * 86_400_000_000 + cfg.seed * 7_919_000_000


def _simulation_index(cfg: SynthConfig, scene_index: int) -> int:
    """The drive that the ``scene_index``-th scene (names sorted) is: what its random streams are keyed by."""
    return cfg.simulation_offset + scene_index


def _scene_start_us(cfg: SynthConfig, scene_index: int) -> int:
    log_index, k = divmod(scene_index, cfg.scenes_per_log)
    return _log_start_us(cfg, log_index) + int(k * SCENE_SPACING_S * 1e6)


# ---------------------------------------------------------------------------------------------- per scene

class _World:
    """Per-process state: the town, the rig, the building solids."""

    def __init__(self, cfg: SynthConfig):
        self.cfg = cfg
        self.town: Town = build_town(cfg.location, cfg.seed)
        self.rig: Rig = nuscenes_rig(cfg.image_width, cfg.image_height)
        self.rig_ref: Rig = nuscenes_rig(1600, 900)  # visibility does not depend on the image size
        self.buildings = [building_solid(b.footprint, b.height_m, color_seed=i) for i, b in enumerate(self.town.buildings)]
        self.building_xy = np.array([s.box_center[:2] for s in self.buildings]).reshape(-1, 2)
        self.building_reach = np.array([np.hypot(*s.box_size_wlh[:2]) / 2 for s in self.buildings])
        self.lidar2ego = sensor2ego(self.rig.lidar)
        static = _static_tables(cfg, [n for ns in scene_names(cfg.version, cfg.num_scenes).values() for n in ns])
        self.tokens = {
            "category": {r["name"]: r["token"] for r in static["category"]},
            "attribute": {r["name"]: r["token"] for r in static["attribute"]},
            "sensor": {r["channel"]: r["token"] for r in static["sensor"]},
            "log": [r["token"] for r in static["log"]],
            "logfile": [r["logfile"] for r in static["log"]],
        }

    def buildings_near(self, xy: np.ndarray, radius_m: float) -> list:
        d = np.linalg.norm(self.building_xy - xy, axis=1) - self.building_reach
        return [self.buildings[i] for i in np.flatnonzero(d < radius_m)]


_WORLD: _World | None = None


def _init_worker(cfg: SynthConfig) -> None:
    global _WORLD
    _WORLD = _World(cfg)


def _camera_offset_us(calib) -> int:
    """Camera exposure time relative to the LIDAR_TOP keyframe: the lidar sweeps past each camera in turn."""
    yaw = math.atan2(*(cam2ego(calib)[:2, 2][::-1]))  # optical axis heading in ego
    return int(round(((-yaw) % (2 * math.pi)) / (2 * math.pi) * 50_000)) - 25_000


def _synthesize_scene(job: tuple[int, str]) -> dict:
    scene_index, scene_name = job
    world = _WORLD
    cfg, town, rig = world.cfg, world.town, world.rig
    seed = cfg.seed
    simulation = _simulation_index(cfg, scene_index)
    rng = np.random.default_rng([seed, simulation])
    lidar_rng = np.random.default_rng([seed, simulation, 1])
    recording = Scenario(town, rng, ScenarioConfig(num_keyframes=cfg.keyframes_per_scene)).run()
    start_us = _scene_start_us(cfg, scene_index)
    log_index = scene_index // cfg.scenes_per_log
    log_token, logfile = world.tokens["log"][log_index], world.tokens["logfile"][log_index]
    scene_token = make_token(seed, "scene", scene_name)
    tok = world.tokens

    calib_tokens = {}
    calibrated = []
    for calib in (*rig.cameras, rig.lidar, *rig.radars):
        t = make_token(seed, "calibrated_sensor", scene_name, calib.channel)
        calib_tokens[calib.channel] = t
        calibrated.append({"token": t, "sensor_token": tok["sensor"][calib.channel],
                           "translation": [float(v) for v in calib.translation_m],
                           "rotation": [float(v) for v in calib.rotation_wxyz],
                           "camera_intrinsic": (np.asarray(calib.intrinsic).tolist() if hasattr(calib, "intrinsic") else [])})

    samples, ego_poses = [], []
    candidates: dict[tuple[int, int], tuple] = {}
    sample_data: dict[str, list[dict]] = {ch: [] for ch in (LIDAR_CHANNEL, *CAMERA_CHANNELS)}
    cam_offsets = {c.channel: _camera_offset_us(c) for c in rig.cameras}
    for k, t_rel in enumerate(recording.keyframe_times_s):
        ts = start_us + int(round(t_rel * 1e6))
        sample_token = make_token(seed, "sample", scene_name, k)
        samples.append({"token": sample_token, "timestamp": ts, "scene_token": scene_token})

        def ego_pose_record(channel: str, t_us: int) -> tuple[str, np.ndarray]:
            x, y, yaw = recording.ego.pose_at((t_us - start_us) / 1e6)[0]
            sd_token = make_token(seed, "sample_data", scene_name, channel, k)
            ego_poses.append({"token": sd_token, "timestamp": t_us, "rotation": [float(v) for v in yaw_to_quaternion(yaw)],
                              "translation": [float(x), float(y), 0.0]})
            return sd_token, pose_matrix_2d(x, y, yaw)

        ego_xy = recording.ego.pose_at(t_rel)[0, :2]
        # Agents within sensor range; only those near enough to be annotated need a visibility (farther ones
        # cannot hide nearer ones from a camera).
        agents, solids = _agents_in_range(recording.agents[k], ego_xy, seed)
        near = [s for s, a in zip(solids, agents)
                if math.hypot(a.center_m[0] - ego_xy[0], a.center_m[1] - ego_xy[1]) < ANNOTATION_RADIUS_M + 4.0]
        buildings = world.buildings_near(ego_xy, BUILDING_RADIUS_M)

        # LIDAR_TOP keyframe
        sd_token, ego2global = ego_pose_record(LIDAR_CHANNEL, ts)
        points, hits = cast_lidar(ego2global @ world.lidar2ego, solids + buildings, lidar_rng,
                                  beams=cfg.lidar_beams, azimuth_steps=cfg.lidar_azimuth_steps)
        fname = f"samples/{LIDAR_CHANNEL}/{logfile}__{LIDAR_CHANNEL}__{ts}.pcd.bin"
        write_pcd_bin(cfg.out_dir / fname, points)
        sample_data[LIDAR_CHANNEL].append(_sd_record(sd_token, sample_token, calib_tokens[LIDAR_CHANNEL], fname,
                                                     "pcd", ts, 0, 0))
        lidar_counts = dict(zip(*np.unique(hits[hits >= 0], return_counts=True)))

        # cameras
        cams_ref, ground = [], None
        for calib, calib_ref in zip(rig.cameras, world.rig_ref.cameras):
            t_cam = ts + cam_offsets[calib.channel]
            sd_token, ego2global_c = ego_pose_record(calib.channel, t_cam)
            cam2global = ego2global_c @ cam2ego(calib)
            cams_ref.append((ego2global_c @ cam2ego(calib_ref), calib_ref.intrinsic, calib_ref.width, calib_ref.height))
            fname = f"samples/{calib.channel}/{logfile}__{calib.channel}__{t_cam}.jpg"
            if cfg.write_images:
                if ground is None:
                    ground = GroundScene.from_town(town, ego_xy, radius_m=90.0)
                image = render_camera(ground, solids + buildings, cam2global, calib.intrinsic, calib.width, calib.height)
                write_bytes(cfg.out_dir / fname, encode_jpeg(image, cfg.jpeg_quality))
            sample_data[calib.channel].append(_sd_record(sd_token, sample_token, calib_tokens[calib.channel], fname,
                                                         "jpg", t_cam, calib.width, calib.height))
        visible = visible_fractions(near, cams_ref, buildings)

        # annotation candidates: every agent within range; kept below if the track is seen around them
        ego_center = ego_box_center(recording.ego.pose_at(t_rel)[0])
        for a in agents:
            if math.hypot(a.center_m[0] - ego_center[0], a.center_m[1] - ego_center[1]) > ANNOTATION_RADIUS_M:
                continue
            n_lidar = int(lidar_counts.get(a.agent_id, 0))
            vis = visible.get(a.agent_id, 0.0)
            candidates[(a.agent_id, k)] = (a, sample_token, n_lidar, vis, n_lidar > 0 or vis > 0.0)

    annotations, instances, categories = _annotate(candidates, seed, scene_name, tok)
    link_chain(samples)
    if cfg.sweeps:
        sample_data, sweep_poses = _sweeps(world, recording, scene_index, scene_name, start_us, logfile, samples,
                                           sample_data, calib_tokens)
        ego_poses += sweep_poses
    for records in sample_data.values():
        link_chain(records)
    scene = {"token": scene_token, "log_token": log_token, "nbr_samples": len(samples),
             "first_sample_token": samples[0]["token"], "last_sample_token": samples[-1]["token"],
             "name": scene_name, "description": _describe(recording, annotations, categories, tok)}

    if int(scene_name[-4:]) not in CAN_BLACKLIST:
        t_last = float(recording.keyframe_times_s[-1])
        s_now, _, _ = recording.ego.state_at(np.array([0.0, t_last]))
        route_xy = recording.ego.route.poses_at(np.arange(s_now[0], s_now[1] + 60.0, 2.0))[:, :2]
        messages = can_messages(recording.ego, start_us, -1.0, t_last, EGO_WHEELBASE_M, route_xy,
                                lambda t: _turn_signal(recording, t))
        write_can_bus(cfg.out_dir / "can_bus", scene_name, messages)

    if cfg.sweeps:   # a scene's sample_data in time order, and its ego poses in the same order
        order = {ch: i for i, ch in enumerate(SWEEP_CHANNELS)}
        ordered_sd = [r for _, _, r in sorted((r["timestamp"], order[ch], r) for ch, rs in sample_data.items() for r in rs)]
        pose_of = {p["token"]: p for p in ego_poses}
        ego_poses = [pose_of[r["ego_pose_token"]] for r in ordered_sd]
    else:
        ordered_sd = [r for k in range(len(samples)) for ch in (LIDAR_CHANNEL, *CAMERA_CHANNELS) for r in (sample_data[ch][k],)]
    return {"scene": [scene], "sample": samples, "sample_data": ordered_sd, "ego_pose": ego_poses,
            "sample_annotation": annotations, "instance": instances, "calibrated_sensor": calibrated}


def _annotate(candidates: dict, seed: int, scene_name: str, tok: dict) -> tuple[list[dict], list[dict], list[str]]:
    """Annotation and instance records from the per-keyframe candidates ``(agent_id, k) → (state, sample token,
    lidar points, visible fraction, seen)``; also returns the category of every instance.

    A track is annotated at every keyframe from the first to the last one where it is seen (hit by the lidar
    or visible in a camera), including the keyframes in between where it is hidden, as nuScenes annotates
    through occlusions; an agent that leaves the annotation range and comes back starts a new instance, so
    that every ``prev``/``next`` link spans exactly one keyframe.
    """
    by_agent: dict[int, list[int]] = {}
    for agent_id, k in candidates:
        by_agent.setdefault(agent_id, []).append(k)
    chains: list[list[dict]] = []
    for agent_id in sorted(by_agent):
        ks = sorted(by_agent[agent_id])
        runs, run = [], [ks[0]]
        for k in ks[1:]:
            if k == run[-1] + 1:
                run.append(k)
            else:
                runs.append(run)
                run = [k]
        runs.append(run)
        for r, run in enumerate(runs):
            seen = [k for k in run if candidates[(agent_id, k)][4]]
            if not seen:
                continue
            instance_token = make_token(seed, "instance", scene_name, agent_id, r)
            chain = []
            for k in range(seen[0], seen[-1] + 1):
                a, sample_token, n_lidar, vis, _ = candidates[(agent_id, k)]
                chain.append({"token": make_token(seed, "sample_annotation", scene_name, agent_id, k),
                              "sample_token": sample_token, "instance_token": instance_token,
                              "visibility_token": visibility_token(vis),
                              "attribute_tokens": [tok["attribute"][a.attribute]] if a.attribute else [],
                              "translation": [float(v) for v in a.center_m],
                              "size": [float(v) for v in a.size_wlh_m],
                              "rotation": [float(v) for v in yaw_to_quaternion(a.yaw_rad)],
                              "num_lidar_pts": n_lidar, "num_radar_pts": 0,
                              "_k": k, "_category": a.category})
            link_chain(chain)
            chains.append(chain)
    instances = [{"token": c[0]["instance_token"], "category_token": tok["category"][c[0]["_category"]],
                  "nbr_annotations": len(c), "first_annotation_token": c[0]["token"],
                  "last_annotation_token": c[-1]["token"]} for c in chains]
    annotations = sorted((rec for c in chains for rec in c), key=lambda r: (r["_k"], r["token"]))
    categories = [c[0]["_category"] for c in chains]
    for rec in annotations:
        del rec["_k"], rec["_category"]
    return annotations, instances, categories


def _sd_record(token, sample_token, calib_token, filename, fmt, ts, width, height, key_frame=True) -> dict:
    return {"token": token, "sample_token": sample_token, "ego_pose_token": token,
            "calibrated_sensor_token": calib_token, "timestamp": ts, "fileformat": fmt, "is_key_frame": key_frame,
            "height": height, "width": width, "filename": filename}


def _agents_in_range(agents: list, ego_xy, seed: int) -> tuple[list, list]:
    """The agents within sensor range of the ego and their solids."""
    agents = [a for a in agents if math.hypot(a.center_m[0] - ego_xy[0], a.center_m[1] - ego_xy[1]) < SENSOR_RANGE_M]
    solids = [solid_for(a.category, a.center_m, a.size_wlh_m, a.yaw_rad, color_seed=seed * 100003 + a.agent_id,
                        instance_id=a.agent_id, with_rider=a.with_rider) for a in agents]
    return agents, solids


# ---------------------------------------------------------------------------------------------- sweeps

def _sweeps(world: _World, recording: SceneRecording, scene_index: int, scene_name: str, start_us: int, logfile: str,
            samples: list[dict], keyframes: dict[str, list[dict]], calib_tokens: dict[str, str]
            ) -> tuple[dict[str, list[dict]], list[dict]]:
    """Every channel's records of the scene in time order — its keyframes (the given LIDAR_TOP and camera ones,
    unchanged; new ones for the radars) and its sweeps (see ``sweeps.py``) — and the ego poses of the new
    records. With ``sweep_blobs`` their files are written too."""
    cfg, rig = world.cfg, world.rig
    sample_ts = [s["timestamp"] for s in samples]
    end_us = sample_ts[-1] + int(round(SWEEP_TAIL_S * 1e6))
    cameras = {c.channel: c for c in rig.cameras}
    chains: dict[str, list[dict]] = {}
    new: list[tuple[str, dict]] = []
    for channel in SWEEP_CHANNELS:
        given = keyframes.get(channel)
        if given is not None:
            clock = channel_clock([r["timestamp"] for r in given], rate_hz(channel), given[0]["timestamp"], end_us, snap=True)
        else:
            clock = channel_clock(sample_ts, RADAR_RATE_HZ, sample_ts[0] + radar_phase_us(channel), end_us, snap=False)
        if channel in cameras:
            ext, fmt, width, height = "jpg", "jpg", cameras[channel].width, cameras[channel].height
        else:
            ext, fmt, width, height = ("pcd.bin" if channel == LIDAR_CHANNEL else "pcd"), "pcd", 0, 0
        records = []
        for t, k, key in zip(clock.times_us.tolist(), clock.sample_index().tolist(), clock.is_key_frame().tolist()):
            if key and given is not None:
                records.append(given[k])
                continue
            if key:
                token, folder = make_token(cfg.seed, "sample_data", scene_name, channel, k), "samples"
            else:
                token, folder = make_token(cfg.seed, "sample_data", scene_name, channel, "sweep", t), "sweeps"
            rec = _sd_record(token, samples[k]["token"], calib_tokens[channel],
                             f"{folder}/{channel}/{logfile}__{channel}__{t}.{ext}", fmt, t, width, height, key_frame=key)
            records.append(rec)
            new.append((channel, rec))
        chains[channel] = records
    poses = recording.ego.pose_at(np.array([(rec["timestamp"] - start_us) / 1e6 for _, rec in new]))
    ego_poses = [{"token": rec["token"], "timestamp": rec["timestamp"],
                  "rotation": [float(v) for v in yaw_to_quaternion(yaw)], "translation": [float(x), float(y), 0.0]}
                 for (_, rec), (x, y, yaw) in zip(new, poses)]
    if cfg.sweep_blobs:
        _write_sweep_blobs(world, recording, scene_index, start_us, new, poses)
    return chains, ego_poses


def _write_sweep_blobs(world: _World, recording: SceneRecording, scene_index: int, start_us: int,
                       new: list[tuple[str, dict]], poses: np.ndarray) -> None:
    """The files of the new records: LIDAR_TOP clouds ray cast at the sweep's own pose among the agents as
    they are then (``sweeps.agents_at``); camera images rendered likewise (unless images are off); radar
    files as empty clouds (radar is not simulated)."""
    cfg = world.cfg
    cameras = {c.channel: c for c in world.rig.cameras}
    radar = empty_radar_pcd()
    ground, ground_key = None, None
    for i in sorted(range(len(new)), key=lambda j: new[j][1]["timestamp"]):
        channel, rec = new[i]
        path = cfg.out_dir / rec["filename"]
        if channel not in cameras and channel != LIDAR_CHANNEL:
            write_bytes(path, radar)
            continue
        if channel in cameras and not cfg.write_images:
            continue
        x, y, yaw = poses[i]
        ego2global, ego_xy = pose_matrix_2d(x, y, yaw), np.array([x, y])
        t_rel = (rec["timestamp"] - start_us) / 1e6
        _, solids = _agents_in_range(agents_at(recording.keyframe_times_s, recording.agents, t_rel), ego_xy, cfg.seed)
        solids += world.buildings_near(ego_xy, BUILDING_RADIUS_M)
        if channel == LIDAR_CHANNEL:
            rng = np.random.default_rng([cfg.seed, _simulation_index(cfg, scene_index), 2, rec["timestamp"]])
            points, _ = cast_lidar(ego2global @ world.lidar2ego, solids, rng,
                                   beams=cfg.lidar_beams, azimuth_steps=cfg.lidar_azimuth_steps)
            write_pcd_bin(path, points)
            continue
        if ground_key != rec["sample_token"]:   # one ground texture per keyframe interval (the ego moves < 10 m)
            ground, ground_key = GroundScene.from_town(world.town, ego_xy, radius_m=90.0), rec["sample_token"]
        calib = cameras[channel]
        image = render_camera(ground, solids, ego2global @ cam2ego(calib), calib.intrinsic, calib.width, calib.height)
        write_bytes(path, encode_jpeg(image, cfg.jpeg_quality))


def _turn_signal(recording: SceneRecording, t_s: float) -> tuple[bool, bool]:
    """(left, right) indicator: on while a turn lies within the next 35 m of the route."""
    s, _, _ = recording.ego.state_at(np.array([t_s]))
    route = recording.ego.route
    left = right = False
    for i in range(route.index_at(float(s[0])), len(route.lanes)):
        if route.offsets_m[i] > s[0] + 35.0:
            break
        turn = route.lanes[i].turn
        left |= turn == "left"
        right |= turn == "right"
    return left, right


def _describe(recording: SceneRecording, annotations: list[dict], categories: list[str], tok: dict) -> str:
    """A nuScenes-style scene description from what happened: manoeuvres, waits, who was around."""
    route, times = recording.ego.route, recording.keyframe_times_s
    s, v, _ = recording.ego.state_at(times)
    parts = []
    for i, lane in enumerate(route.lanes):
        mid = route.offsets_m[i] + lane.path.length_m / 2
        if lane.is_connector and s[0] <= mid <= s[-1]:
            parts.append({"left": "turn left", "right": "turn right", "straight": "straight through intersection"}[lane.turn])
    parts = parts or ["drive straight"]
    stopped = v < 0.3
    if stopped.sum() >= 4:
        at_line = any(route.lanes[route.index_at(float(x))].ends_at_intersection for x in s[stopped])
        parts.append("wait at intersection" if at_line else "stop")
    if sum(c.startswith("human.pedestrian") for c in categories) >= 10:
        parts.append("many peds")
    if any(c.startswith("vehicle.bus") for c in categories):
        parts.append("bus")
    if "vehicle.construction" in categories:
        parts.append("construction site")
    parked = tok["attribute"]["vehicle.parked"]
    if any(parked in a["attribute_tokens"] for a in annotations):
        parts.append("parked cars")
    return ", ".join(dict.fromkeys(parts)).capitalize()


# ---------------------------------------------------------------------------------------------- entry point

def synthesize(cfg: SynthConfig, progress: bool = True) -> SynthSummary:
    """Write a synthetic nuScenes-format dataset to ``cfg.out_dir``; returns what was written."""
    t0 = time.time()
    out = Path(cfg.out_dir)
    cfg = SynthConfig(**{**asdict(cfg), "out_dir": out})
    splits = scene_names(cfg.version, cfg.num_scenes)
    names = sorted(n for ns in splits.values() for n in ns)
    out.mkdir(parents=True, exist_ok=True)
    town = build_town(cfg.location, cfg.seed)
    _write_maps(cfg, town)
    static = _static_tables(cfg, names)
    tables = TableSet(out, cfg.version)
    try:
        for name, records in static.items():
            tables[name].extend(records)
        jobs = list(enumerate(names))
        bar = progress_bar(len(jobs), progress, "scene", "synth")
        if cfg.workers > 1:
            ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
            with ctx.Pool(cfg.workers, initializer=_init_worker, initargs=(cfg,)) as pool:
                for result in pool.imap(_synthesize_scene, jobs):
                    _append(tables, result)
                    bar.update(1)
        else:
            _init_worker(cfg)
            for job in jobs:
                _append(tables, _synthesize_scene(job))
                bar.update(1)
        bar.close()
        counts = {name: w.count for name, w in tables.writers.items()}
        tables.close()
    except BaseException:
        tables.abort()
        raise
    write_json(out / SPLITS_FILE, splits_document(splits), compact=False)
    return SynthSummary(str(out), cfg.version, counts, time.time() - t0)


def _append(tables: TableSet, result: dict) -> None:
    for name, records in result.items():
        tables[name].extend(records)


def _write_maps(cfg: SynthConfig, town: Town) -> None:
    maps = cfg.out_dir / "maps"
    for loc in LOCATIONS:
        payload = town_to_map_expansion(town) if loc == cfg.location else empty_map_expansion(town.canvas_edge_m)
        write_map_expansion(maps / "expansion" / f"{loc}.json", payload)
        png = maps / f"{make_token(cfg.seed, 'map', loc)}.png"
        if loc == cfg.location:
            write_semantic_prior_png(png, town)
        else:
            write_bytes(png, encode_png(np.zeros((20, 20), np.uint8)))

