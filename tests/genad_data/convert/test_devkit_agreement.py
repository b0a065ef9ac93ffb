"""The ego, box and camera columns agree with what nuscenes-devkit 1.2.0 computes, sample by sample.

One synthetic set (2 scenes x 10 keyframes, no rendered images) is made harder before the comparison: every
ego pose gets a small roll / pitch and height and the scenes are bent into a left and a right turn (so that
VAD's command takes all three values), every box gets a small roll / pitch, and one track loses annotations
(gaps: NaN and centred velocities across them, masked future steps). Camera files are one tiny JPEG each.
The devkit runs once, in its own environment, and returns everything the tests compare.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from genad_data.classes import CAMERA_CHANNELS
from genad_data.convert.boxes import box_columns
from genad_data.convert.cameras import camera_columns
from genad_data.convert.ego import ego_columns, keyframe_ego2global
from genad_data.frames import euler_to_quaternion, matrix_to_quaternion, quaternion_to_matrix
from genad_data.nuscenes.can_bus import CanBus
from genad_data.nuscenes.tables import NuScenesTables
from genad_data.synth.generate import SynthConfig, synthesize

VERSION = "v1.0-mini"
TURN_RAD_PER_SAMPLE = (0.12, -0.12)   # scene 0 bends left, scene 1 right
KEEP_OF_GAPPED_TRACK = (0, 1, 5, 9)   # annotation indices kept on the gapped track


def _load(root: Path, table: str) -> list[dict]:
    return json.loads((root / VERSION / f"{table}.json").read_text())


def _save(root: Path, table: str, records: list[dict]) -> None:
    (root / VERSION / f"{table}.json").write_text(json.dumps(records))


def _scene_chains(samples: list[dict], scenes: list[dict]) -> list[list[dict]]:
    by_token = {s["token"]: s for s in samples}
    chains = []
    for scene in scenes:
        chain, token = [], scene["first_sample_token"]
        while token:
            chain.append(by_token[token])
            token = by_token[token]["next"]
        chains.append(chain)
    return chains


def _perturb(root: Path, rng: np.random.Generator) -> None:
    """Turns, tilts and a gapped track (see the module docstring); dummy JPEGs for the cameras."""
    samples, scenes, sds = _load(root, "sample"), _load(root, "scene"), _load(root, "sample_data")
    poses = {p["token"]: p for p in _load(root, "ego_pose")}
    chains = _scene_chains(samples, scenes)
    sds_of: dict[str, list[dict]] = {}
    for sd in sds:
        sds_of.setdefault(sd["sample_token"], []).append(sd)
    for chain, omega in zip(chains, TURN_RAD_PER_SAMPLE):
        lidar0 = next(sd for sd in sds_of[chain[0]["token"]] if "LIDAR_TOP" in sd["filename"])
        pivot = np.array(poses[lidar0["ego_pose_token"]]["translation"])
        for k, sample in enumerate(chain):
            turn = quaternion_to_matrix(euler_to_quaternion(omega * k))
            for sd in sds_of[sample["token"]]:
                pose = poses[sd["ego_pose_token"]]
                tilt = quaternion_to_matrix(euler_to_quaternion(0.0, *rng.uniform(-0.03, 0.03, 2)))
                pose["translation"] = (pivot + turn @ (np.array(pose["translation"]) - pivot)
                                       + [0, 0, rng.uniform(0.0, 0.2)]).tolist()
                pose["rotation"] = matrix_to_quaternion(turn @ quaternion_to_matrix(pose["rotation"]) @ tilt).tolist()
    _save(root, "ego_pose", list(poses.values()))

    anns = _load(root, "sample_annotation")
    for ann in anns:
        tilt = quaternion_to_matrix(euler_to_quaternion(0.0, *rng.uniform(-0.05, 0.05, 2)))
        ann["rotation"] = matrix_to_quaternion(quaternion_to_matrix(ann["rotation"]) @ tilt).tolist()
    by_instance: dict[str, list[dict]] = {}
    for ann in anns:
        by_instance.setdefault(ann["instance_token"], []).append(ann)
    order = {s["token"]: i for chain in chains for i, s in enumerate(chain)}
    longest = max(by_instance.values(), key=len)
    assert len(longest) == 10, "the synthetic set should have a track seen in all 10 keyframes"
    longest.sort(key=lambda a: order[a["sample_token"]])
    kept = [longest[i] for i in KEEP_OF_GAPPED_TRACK]
    dropped = {a["token"] for a in longest} - {a["token"] for a in kept}
    for i, ann in enumerate(kept):
        ann["prev"] = kept[i - 1]["token"] if i else ""
        ann["next"] = kept[i + 1]["token"] if i + 1 < len(kept) else ""
    _save(root, "sample_annotation", [a for a in anns if a["token"] not in dropped])
    instances = _load(root, "instance")
    for inst in instances:
        if inst["token"] == kept[0]["instance_token"]:
            inst.update(nbr_annotations=len(kept), first_annotation_token=kept[0]["token"],
                        last_annotation_token=kept[-1]["token"])
    _save(root, "instance", instances)

    jpeg = cv2.imencode(".jpg", np.full((180, 320, 3), 128, np.uint8))[1].tobytes()
    for sd in sds:
        if sd["fileformat"] == "jpg":
            path = root / sd["filename"]
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(jpeg)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("devkit_agreement")
    synthesize(SynthConfig(out_dir=root, version=VERSION, num_scenes=2, keyframes_per_scene=10, image_width=320,
                           image_height=180, seed=1, write_images=False), progress=False)
    _perturb(root, np.random.default_rng(7))
    return root


_DEVKIT = """
import numpy as np
from pyquaternion import Quaternion
from nuscenes.nuscenes import NuScenes
from nuscenes.can_bus.can_bus_api import NuScenesCanBus
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.utils.geometry_utils import BoxVisibility, transform_matrix, view_points

nusc = NuScenes(version=ARGS["version"], dataroot=ARGS["root"], verbose=False)
can = NuScenesCanBus(dataroot=ARGS["root"])

def to_ego(box, pose):
    box.translate(-np.array(pose["translation"]))
    box.rotate(Quaternion(pose["rotation"]).inverse)
    return box

def lidar_origin(sample):
    sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    return np.array(pose["translation"]) + Quaternion(pose["rotation"]).rotate(cs["translation"])

out = {}
for scene in nusc.scene:
    pose_msgs = can.get_messages(scene["name"], "pose")
    token = scene["first_sample_token"]
    while token:
        sample = nusc.get("sample", token)
        lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        pose = nusc.get("ego_pose", lidar["ego_pose_token"])
        cs = nusc.get("calibrated_sensor", lidar["calibrated_sensor_token"])
        q_ego = Quaternion(pose["rotation"])
        nexts, t = [], sample["next"]
        while t and len(nexts) < 6:
            nexts.append(nusc.get("sample", t))
            t = nexts[-1]["next"]
        step_of = {s["token"]: i + 1 for i, s in enumerate(nexts)}

        # ego futures (ego_pose of the LIDAR_TOP keyframes) in the current ego frame
        ego_future = []
        for s in nexts:
            p = nusc.get("ego_pose", nusc.get("sample_data", s["data"]["LIDAR_TOP"])["ego_pose_token"])
            d = q_ego.inverse.rotate(np.array(p["translation"]) - np.array(pose["translation"]))
            ego_future.append([d[0], d[1], quaternion_yaw(q_ego.inverse * Quaternion(p["rotation"]))])

        # VAD's command, written independently: LiDAR origins of the next 6 samples in the current lidar frame
        path = [lidar_origin(s) for s in nexts]
        final = path[-1] if path else lidar_origin(sample)
        local = Quaternion(cs["rotation"]).inverse.rotate(
            q_ego.inverse.rotate(final - np.array(pose["translation"])) - np.array(cs["translation"]))
        command = 0 if local[0] >= 2 else (1 if local[0] <= -2 else 2)

        # boxes: lidar-frame boxes of get_sample_data, taken to ego with the lidar calibration
        _, lidar_boxes, _ = nusc.get_sample_data(lidar["token"])
        boxes = {}
        for box in lidar_boxes:
            box.rotate(Quaternion(cs["rotation"]))
            box.translate(np.array(cs["translation"]))
            v = nusc.box_velocity(box.token)
            v_ego = q_ego.inverse.rotate(np.array([v[0], v[1], 0.0]))
            future, ann = [], nusc.get("sample_annotation", box.token)
            while ann["next"]:
                ann = nusc.get("sample_annotation", ann["next"])
                if ann["sample_token"] not in step_of:
                    break
                fb = to_ego(nusc.get_box(ann["token"]), pose)
                future.append([step_of[ann["sample_token"]], fb.center[0], fb.center[1], quaternion_yaw(fb.orientation)])
            boxes[box.token] = {"center": box.center.tolist(), "wlh": box.wlh.tolist(),
                                "yaw": quaternion_yaw(box.orientation), "velocity": v_ego[:2].tolist(),
                                "future": future, "ego_corners": box.corners().T.tolist()}

        # cameras: boxes in each camera frame (the camera's own ego pose) projected with view_points
        cams = {}
        for channel in ARGS["cameras"]:
            sd = nusc.get("sample_data", sample["data"][channel])
            ccs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            _, cam_boxes, k = nusc.get_sample_data(sd["token"], box_vis_level=BoxVisibility.NONE)
            proj = {}
            for box in cam_boxes:
                corners = box.corners()
                proj[box.token] = {"pixels": view_points(corners, k, normalize=True)[:2].T.tolist(),
                                   "depth": corners[2].tolist()}
            cams[channel] = {"intrinsic": k.tolist(), "timestamp": sd["timestamp"],
                             "cam2ego": transform_matrix(ccs["translation"], Quaternion(ccs["rotation"])).tolist(),
                             "boxes": proj}

        utimes = [m["utime"] for m in pose_msgs]
        before = [i for i, u in enumerate(utimes) if u <= sample["timestamp"]]
        msg = pose_msgs[before[-1] if before else 0]
        out[token] = {
            "ego2global": transform_matrix(pose["translation"], q_ego).tolist(),
            "lidar2ego": transform_matrix(cs["translation"], Quaternion(cs["rotation"])).tolist(),
            "anns": sample["anns"], "ego_future": ego_future, "command": command, "boxes": boxes, "cams": cams,
            "can": {"vel": msg["vel"], "accel": msg["accel"], "rotation_rate": msg["rotation_rate"]},
        }
        token = sample["next"]
RESULT = out
"""


@pytest.fixture(scope="module")
def both(dataset, devkit):
    """(ours, devkit's): per sample token, our columns and what the devkit computed."""
    reference = devkit(_DEVKIT, root=str(dataset), version=VERSION, cameras=list(CAMERA_CHANNELS))
    tables = NuScenesTables.load(dataset, VERSION)
    can_bus = CanBus(dataset)
    ours = {}
    for scene in tables.records["scene"]:
        samples, token = [], scene["first_sample_token"]
        while token:
            samples.append(tables.get("sample", token))
            token = samples[-1]["next"]
        can = can_bus.scene_pose_messages(scene["name"])
        assert can is not None
        for k, sample in enumerate(samples):
            ego2global = keyframe_ego2global(tables, sample)
            ours[sample["token"]] = {"ego": ego_columns(tables, samples, k, can),
                                     "ego_no_can": ego_columns(tables, samples, k, None),
                                     "boxes": box_columns(tables, sample, ego2global),
                                     "cams": camera_columns(tables, sample, ego2global)}
    assert sorted(ours) == sorted(reference)
    return ours, reference


def _yaw_close(a, b, tol=1e-4) -> bool:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi) <= tol


@pytest.mark.devkit
def test_poses_futures_command_and_can_state_agree(both):
    ours, ref = both
    commands = set()
    for token, r in ref.items():
        ego = ours[token]["ego"]
        np.testing.assert_allclose(np.reshape(ego["ego2global"], (4, 4)), r["ego2global"], atol=1e-9)
        np.testing.assert_allclose(np.reshape(ego["lidar2ego"], (4, 4)), r["lidar2ego"], atol=1e-9)
        n = len(r["ego_future"])
        assert ego["ego_future_mask"] == [True] * n + [False] * (6 - n)
        future = np.reshape(ego["ego_future_poses"], (6, 3))
        for i, (x, y, yaw) in enumerate(r["ego_future"]):
            np.testing.assert_allclose(future[i, :2], [x, y], atol=1e-4)
            assert _yaw_close(future[i, 2], yaw)
        assert np.all(future[n:] == 0.0)
        assert ego["driving_command"] == r["command"], token
        commands.add(r["command"])
        assert ego["ego_state_source"] == "can_bus" and ours[token]["ego_no_can"]["ego_state_source"] == "poses"
        assert ego["ego_velocity_mps"] == r["can"]["vel"][:2]
        assert ego["ego_acceleration_mps2"] == r["can"]["accel"][:2]
        assert ego["ego_yaw_rate_radps"] == r["can"]["rotation_rate"][2]
        assert ego["can_bus"][7:16] == [*r["can"]["accel"], *r["can"]["rotation_rate"], *r["can"]["vel"]]
    assert commands == {0, 1, 2}


@pytest.mark.devkit
def test_boxes_velocities_and_futures_agree(both):
    ours, ref = both
    n_boxes = n_nan = n_future = n_gap = 0
    for token, r in ref.items():
        cols = ours[token]["boxes"]
        assert cols["box_instance_token"] == [] or len(cols["box_center_m"]) == len(r["anns"])
        for i, ann in enumerate(r["anns"]):
            b = r["boxes"][ann]
            np.testing.assert_allclose(cols["box_center_m"][i], b["center"], atol=1e-4)
            np.testing.assert_allclose(cols["box_size_wlh_m"][i], b["wlh"], atol=1e-9)
            assert _yaw_close(cols["box_yaw_rad"][i], b["yaw"]), (token, ann)
            v = np.array(cols["box_velocity_mps"][i])
            v_ref = np.array(b["velocity"], dtype=float)
            assert np.array_equal(np.isnan(v), np.isnan(v_ref)), (token, ann, v, v_ref)
            np.testing.assert_allclose(v[~np.isnan(v)], v_ref[~np.isnan(v_ref)], atol=1e-4)
            mask = cols["box_future_mask"][i]
            poses = np.reshape(cols["box_future_poses"][i], (6, 3))
            steps = {s: (x, y, yaw) for s, x, y, yaw in b["future"]}
            assert mask == [s in steps for s in range(1, 7)], (token, ann)
            for s, (x, y, yaw) in steps.items():
                np.testing.assert_allclose(poses[s - 1, :2], [x, y], atol=1e-4)
                assert _yaw_close(poses[s - 1, 2], yaw)
            n_boxes += 1
            n_nan += bool(np.isnan(v).any())
            n_future += len(steps)
            n_gap += any(not mask[s] and any(mask[s + 1:]) for s in range(6))
    assert n_boxes > 200 and n_nan >= 3 and n_future > 500 and n_gap >= 1


@pytest.mark.devkit
def test_camera_intrinsics_and_projection_agree(both):
    ours, ref = both
    n_points = 0
    for token, r in ref.items():
        cams = ours[token]["cams"]
        box_rows = {t: i for i, t in enumerate(r["anns"])}
        assert cams["cam_channel"] == list(CAMERA_CHANNELS)
        for c, channel in enumerate(CAMERA_CHANNELS):
            rc = r["cams"][channel]
            np.testing.assert_allclose(np.reshape(cams["cam_intrinsic"][c], (3, 3)), rc["intrinsic"], atol=1e-12)
            np.testing.assert_allclose(np.reshape(cams["cam2ego"][c], (4, 4)), rc["cam2ego"], atol=1e-9)
            assert cams["cam_timestamp_us"][c] == rc["timestamp"]
            ego2img = np.reshape(cams["ego2img"][c], (4, 4))
            for ann, proj in rc["boxes"].items():
                assert ann in box_rows
                corners = np.array(r["boxes"][ann]["ego_corners"])             # the devkit's, keyframe ego frame
                h = np.c_[corners, np.ones(8)] @ ego2img.T
                front = np.array(proj["depth"]) > 0.5
                np.testing.assert_allclose(h[:, 2], proj["depth"], atol=1e-6)
                np.testing.assert_allclose(h[front, :2] / h[front, 2:3], np.array(proj["pixels"])[front], atol=1e-3)
                n_points += int(front.sum())
    assert n_points > 1000
