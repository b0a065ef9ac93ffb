"""Detection metrics against the official devkit (nuscenes-devkit 1.2.0) on the same seeded boxes.

The ground truth is made in the global frame (yaw-only boxes, z-free velocities, as nuScenes stores them) and
taken into the ego frame with the shards' converter rule; predictions are made in the ego / LiDAR frame and the
devkit side moves them to global with its own ``Box`` (as the mmdet3d formatter does), assigns missing
attributes, then runs ``add_center_dist``, ``filter_eval_boxes`` and ``DetectionEval.evaluate`` (accumulate,
calc_ap, calc_tp, DetectionMetrics / NDS) on a minimal stand-in for the NuScenes object.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from genad_data.classes import DETECTION_CLASSES
from genad_data.frames import euler_to_quaternion, transform_matrix, yaw_to_quaternion
from genad_eval import detection
from genad_eval.detection import NUSCENES, VAD
from tests.genad_eval.test_detection import CATEGORY_OF, make_gt, make_pred

ATTRS = {"car": ["vehicle.moving", "vehicle.parked", "vehicle.stopped"], "truck": ["vehicle.moving", "vehicle.parked"],
         "construction_vehicle": ["vehicle.parked", "vehicle.moving"], "bus": ["vehicle.moving", "vehicle.stopped"],
         "trailer": ["vehicle.parked", "vehicle.moving"], "barrier": [""], "traffic_cone": [""],
         "motorcycle": ["cycle.with_rider", "cycle.without_rider"], "bicycle": ["cycle.with_rider", "cycle.without_rider"],
         "pedestrian": ["pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"]}
#: no ground truth of construction vehicles (AP 0 by the devkit's rule), no predicted trailers
GT_CLASSES = [c for c in DETECTION_CLASSES if c != "construction_vehicle"]
PRED_CLASSES = [c for c in DETECTION_CLASSES if c != "trailer"]

DEVKIT_SNIPPET = r'''
import numpy as np
from pyquaternion import Quaternion
from nuscenes.utils.data_classes import Box
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes
from nuscenes.eval.detection.data_classes import DetectionBox
from nuscenes.eval.detection.evaluate import DetectionEval
from nuscenes.eval.detection.utils import category_to_detection_name

MOVING = {"car": "vehicle.moving", "construction_vehicle": "vehicle.moving", "bus": "vehicle.moving",
          "truck": "vehicle.moving", "trailer": "vehicle.moving", "bicycle": "cycle.with_rider",
          "motorcycle": "cycle.with_rider"}
STILL = {"pedestrian": "pedestrian.standing", "bus": "vehicle.stopped"}
DEFAULT = {"car": "vehicle.parked", "pedestrian": "pedestrian.moving", "trailer": "vehicle.parked",
           "truck": "vehicle.parked", "bus": "vehicle.moving", "motorcycle": "cycle.without_rider",
           "construction_vehicle": "vehicle.parked", "bicycle": "cycle.without_rider", "barrier": "",
           "traffic_cone": ""}


class FakeNusc:
    def __init__(self, samples):
        self.t = {"sample": {}, "sample_data": {}, "ego_pose": {}, "sample_annotation": {}}
        for s in samples:
            tok = s["token"]
            self.t["sample"][tok] = {"token": tok, "data": {"LIDAR_TOP": "sd" + tok},
                                     "anns": [a["token"] for a in s["gt"]]}
            self.t["sample_data"]["sd" + tok] = {"ego_pose_token": "ep" + tok}
            self.t["ego_pose"]["ep" + tok] = {"translation": s["e2g_t"], "rotation": s["e2g_q"]}
            for a in s["gt"]:
                self.t["sample_annotation"][a["token"]] = a

    def get(self, table, token):
        return self.t[table][token]


def gt_boxes(samples):
    boxes = EvalBoxes()
    for s in samples:
        out = []
        for a in s["gt"]:
            name = category_to_detection_name(a["category_name"])
            if name is None:
                continue
            b = DetectionBox(sample_token=s["token"], translation=tuple(a["translation"]), size=tuple(a["size"]),
                             rotation=tuple(a["rotation"]), velocity=tuple(a["velocity"]),
                             num_pts=a["num_lidar_pts"] + a["num_radar_pts"], detection_name=name,
                             detection_score=-1.0, attribute_name=a["attribute"])
            b.uid = a["token"]
            out.append(b)
        boxes.add_boxes(s["token"], out)
    return boxes


def pred_boxes(samples, frame, vad):
    boxes = EvalBoxes()
    for s in samples:
        out = []
        for k, p in enumerate(s["pred_" + frame]):
            if vad and p["score"] < 0.2:
                continue
            box = Box(p["center"], p["size"], Quaternion(axis=[0, 0, 1], radians=p["yaw"]),
                      velocity=(p["velocity"][0], p["velocity"][1], 0.0))
            if frame == "lidar":
                box.rotate(Quaternion(s["l2e_q"]))
                box.translate(np.array(s["l2e_t"]))
            if vad and not (abs(box.center[0]) <= 30 and abs(box.center[1]) <= 15):
                continue
            box.rotate(Quaternion(s["e2g_q"]))
            box.translate(np.array(s["e2g_t"]))
            attr = p["attribute"]
            if attr is None:
                speed = np.sqrt(box.velocity[0] ** 2 + box.velocity[1] ** 2)
                attr = MOVING.get(p["label"], DEFAULT[p["label"]]) if speed > 0.2 else STILL.get(p["label"], DEFAULT[p["label"]])
            b = DetectionBox(sample_token=s["token"], translation=tuple(box.center), size=tuple(box.wlh),
                             rotation=tuple(box.orientation.elements), velocity=tuple(box.velocity[:2]),
                             detection_name=p["label"], detection_score=float(p["score"]), attribute_name=attr)
            b.uid = k
            out.append(b)
        boxes.add_boxes(s["token"], out)
    return boxes


samples = ARGS["samples"]
nusc = FakeNusc(samples)
cfg = config_factory("detection_cvpr_2019")
RESULT = {}
for frame in ("ego", "lidar"):
    for vad in (False, True):
        gt = add_center_dist(nusc, gt_boxes(samples))
        pred = add_center_dist(nusc, pred_boxes(samples, frame, vad))
        if vad:   # VAD: the rectangle on the global-axis offset replaces the radial range
            far = {c: np.inf for c in cfg.class_range}
            gt, pred = filter_eval_boxes(nusc, gt, far), filter_eval_boxes(nusc, pred, far)
            for boxes in (gt, pred):
                for tok in boxes.sample_tokens:
                    boxes.boxes[tok] = [b for b in boxes[tok]
                                        if abs(b.ego_translation[0]) < 30 and abs(b.ego_translation[1]) < 15]
        else:
            gt, pred = filter_eval_boxes(nusc, gt, cfg.class_range), filter_eval_boxes(nusc, pred, cfg.class_range)
        ev = DetectionEval.__new__(DetectionEval)
        ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gt, pred, False
        metrics, md_list = ev.evaluate()
        nan = lambda x: None if x != x else float(x)
        RESULT[frame + ("_vad" if vad else "")] = {
            "map": metrics.mean_ap, "nds": metrics.nd_score,
            "ap": {c: {str(float(th)): metrics.get_label_ap(c, th) for th in cfg.dist_ths} for c in cfg.class_names},
            "tp": {c: {m: nan(metrics.get_label_tp(c, m)) for m in ("trans_err", "scale_err", "orient_err", "vel_err",
                                                                    "attr_err")} for c in cfg.class_names},
            "tp_errors": {m: nan(v) for m, v in metrics.tp_errors.items()},
            "gt_kept": {tok: [b.uid for b in gt[tok]] for tok in gt.sample_tokens},
            "pred_kept": {tok: [b.uid for b in pred[tok]] for tok in pred.sample_tokens},
            "precision": {c: md_list[(c, 2.0)].precision.tolist() for c in cfg.class_names},
        }
'''


def _scene(rng: np.random.Generator, n_samples: int = 8):
    """Seeded samples: (json for the devkit, our SampleGT and AgentPredictions in both frames)."""
    samples, ours = [], []
    for k in range(n_samples):
        token = f"sample{k}"
        e2g_t = np.r_[rng.uniform(300, 1500, 2), rng.uniform(-0.5, 0.5)]
        e2g_q = euler_to_quaternion(rng.uniform(-np.pi, np.pi), rng.normal(0, 0.02), rng.normal(0, 0.02))
        l2e_t = np.array([0.94, 0.0, 1.84]) + rng.normal(0, 0.01, 3)
        l2e_q = euler_to_quaternion(-np.pi / 2 + rng.normal(0, 0.01), rng.normal(0, 0.005), rng.normal(0, 0.005))
        e2g, l2e = transform_matrix(e2g_t, e2g_q), transform_matrix(l2e_t, l2e_q)
        R = e2g[:3, :3]

        # ---- ground truth, global frame
        cls = list(rng.choice(GT_CLASSES, 36)) + ["bicycle", "bicycle", "motorcycle", "car", "bicycle"]
        n = len(cls)
        dist = rng.uniform(0, 58, n)
        ang = rng.uniform(-np.pi, np.pi, n)
        off = np.c_[dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-0.5, 1.5, n)]
        # the last 5 go around a bicycle rack (4 inside it, the last bicycle just outside)
        rack_yaw_e = rng.uniform(-np.pi, np.pi)
        rack_c = np.array([8.0, -6.0, 0.6])
        rack_size = np.array([2.0, 6.0, 1.6])    # w, l, h
        ca, sa = np.cos(rack_yaw_e), np.sin(rack_yaw_e)
        local = np.array([[1.5, 0.3, 0.1], [-2.0, -0.5, 0.0], [0.5, 0.8, -0.2], [-0.2, 0.0, 0.3], [3.6, 0.0, 0.0]])
        off_rack = rack_c + np.c_[ca * local[:, 0] - sa * local[:, 1], sa * local[:, 0] + ca * local[:, 1], local[:, 2]]
        off[-5:] = off_rack
        trans = np.r_[off, [rack_c]] @ R.T + e2g_t          # global centres (placed around the ego)
        yaw_g = rng.uniform(-np.pi, np.pi, n + 1)
        yaw_g[-1] = rack_yaw_e + math.atan2(R[1, 0], R[0, 0])
        size = np.c_[rng.uniform(0.4, 3.0, n), rng.uniform(0.4, 8.0, n), rng.uniform(0.8, 3.5, n)]
        size = np.r_[size, [rack_size]]
        vel = rng.normal(0, 3, (n, 2))
        vel[rng.random(n) < 0.1] = np.nan
        lidar = rng.integers(0, 4, n)
        radar = np.where(rng.random(n) < 0.5, 0, rng.integers(0, 3, n))
        attrs = [ATTRS[c][rng.integers(len(ATTRS[c]))] if rng.random() > 0.1 else "" for c in cls]
        cats = [CATEGORY_OF[c] for c in cls]
        # two boxes outside the detection classes, plus the rack
        extra = [("animal", 2), ("movable_object.debris", 3)]
        gt_json = []
        for i in range(n):
            gt_json.append({"token": f"{token}_a{i}", "category_name": cats[i], "translation": trans[i].tolist(),
                            "size": size[i].tolist(), "rotation": yaw_to_quaternion(yaw_g[i]).tolist(),
                            "velocity": vel[i].tolist(),     # NaN where unknown (json writes NaN)
                            "num_lidar_pts": int(lidar[i]), "num_radar_pts": int(radar[i]), "attribute": attrs[i]})
        for name, i in extra:
            gt_json.append({"token": f"{token}_x{i}", "category_name": name, "translation": trans[i].tolist(),
                            "size": size[i].tolist(), "rotation": yaw_to_quaternion(0.0).tolist(),
                            "velocity": [0.0, 0.0], "num_lidar_pts": 5, "num_radar_pts": 0, "attribute": ""})
        gt_json.append({"token": f"{token}_rack", "category_name": "static_object.bicycle_rack",
                        "translation": trans[n].tolist(), "size": rack_size.tolist(),
                        "rotation": yaw_to_quaternion(yaw_g[n]).tolist(), "velocity": [0.0, 0.0],
                        "num_lidar_pts": 5, "num_radar_pts": 0, "attribute": ""})

        # ---- the same ground truth in the ego frame, by the converter's rule
        all_t = np.r_[trans[:n], trans[[i for _, i in extra]], trans[[n]]]
        all_yaw = np.r_[yaw_g[:n], [0.0, 0.0], yaw_g[[n]]]
        all_size = np.r_[size[:n], size[[i for _, i in extra]], size[[n]]]
        all_vel = np.r_[vel, np.zeros((3, 2))]
        center_e = (all_t - e2g_t) @ R                       # Rᵀ (x − t)
        heading_e = np.c_[np.cos(all_yaw), np.sin(all_yaw), np.zeros(len(all_yaw))] @ R
        vel_e = (np.c_[all_vel, np.zeros(len(all_vel))] @ R)[:, :2]
        g = make_gt(token, e2g, center_e, all_size, np.arctan2(heading_e[:, 1], heading_e[:, 0]), vel_e,
                    cats + [name for name, _ in extra] + ["static_object.bicycle_rack"],
                    attrs + ["", "", ""], np.r_[lidar, [5, 5, 5]], np.r_[radar, [0, 0, 0]], lidar2ego=l2e)

        # ---- predictions in the ego frame: noisy copies of most GT, duplicates, false positives
        src = np.flatnonzero(rng.random(n) < 0.8)
        src = np.r_[src, rng.choice(n, 6)]                  # duplicates
        m = len(src)
        noise = rng.choice([0.1, 0.4, 1.5], m)[:, None]
        p_center = center_e[src] + np.c_[rng.normal(0, 1, (m, 2)) * noise, rng.normal(0, 0.1, m)]
        p_size = size[src] * rng.uniform(0.7, 1.3, (m, 3))
        p_yaw = np.arctan2(heading_e[src, 1], heading_e[src, 0]) + rng.normal(0, 0.3, m)
        p_vel = np.nan_to_num(vel_e[src]) + rng.normal(0, 0.5, (m, 2))
        p_label = [cls[i] if rng.random() > 0.05 else PRED_CLASSES[rng.integers(len(PRED_CLASSES))] for i in src]
        p_label = [c if c != "trailer" else "truck" for c in p_label]
        n_fp = 12
        p_center = np.r_[p_center, np.c_[rng.uniform(-45, 45, (n_fp, 2)), rng.uniform(0, 1, n_fp)]]
        p_size = np.r_[p_size, rng.uniform(0.5, 4, (n_fp, 3))]
        p_yaw = np.r_[p_yaw, rng.uniform(-np.pi, np.pi, n_fp)]
        p_vel = np.r_[p_vel, rng.normal(0, 2, (n_fp, 2))]
        p_label += [PRED_CLASSES[i] for i in rng.integers(len(PRED_CLASSES), size=n_fp)]
        # half of the scores on a coarse grid: many ties, across samples too
        score = np.where(rng.random(m + n_fp) < 0.5, rng.integers(1, 10, m + n_fp) / 10, rng.uniform(0.05, 1, m + n_fp))
        p_attr = [None if rng.random() < 0.5 else ATTRS[c][rng.integers(len(ATTRS[c]))] or None for c in p_label]
        # a bicycle and a motorcycle prediction inside the rack, a car inside it (never filtered)
        inside = rack_c + np.array([0.3 * ca, 0.3 * sa, 0.0])
        p_center = np.r_[p_center, [inside, inside, inside]]
        p_size = np.r_[p_size, [[0.6, 1.8, 1.2]] * 3]
        p_yaw = np.r_[p_yaw, [0.0, 0.0, 0.0]]
        p_vel = np.r_[p_vel, np.zeros((3, 2))]
        p_label += ["bicycle", "motorcycle", "car"]
        score = np.r_[score, [0.95, 0.95, 0.95]]
        p_attr += [None, None, None]
        pred_ego = make_pred(p_center, p_size, p_yaw, p_vel, p_label, score, p_attr)

        # the same predictions in the LiDAR frame (yaw-only boxes there)
        inv = np.linalg.inv(l2e)
        c_l = p_center @ inv[:3, :3].T + inv[:3, 3]
        h_l = np.c_[np.cos(p_yaw), np.sin(p_yaw), np.zeros(len(p_yaw))] @ inv[:3, :3].T
        v_l = (np.c_[p_vel, np.zeros(len(p_vel))] @ inv[:3, :3].T)[:, :2]
        pred_lidar = make_pred(c_l, p_size, np.arctan2(h_l[:, 1], h_l[:, 0]), v_l, p_label, score, p_attr)

        def as_json(p):
            return [{"center": p.center[i].tolist(), "size": p.size_wlh[i].tolist(), "yaw": float(p.yaw[i]),
                     "velocity": p.velocity[i].tolist(), "label": DETECTION_CLASSES[p.label[i]],
                     "score": float(p.score[i]), "attribute": p.attribute[i]} for i in range(len(p.score))]

        samples.append({"token": token, "e2g_t": e2g_t.tolist(), "e2g_q": e2g_q.tolist(), "l2e_t": l2e_t.tolist(),
                        "l2e_q": l2e_q.tolist(), "gt": gt_json, "pred_ego": as_json(pred_ego),
                        "pred_lidar": as_json(pred_lidar)})
        ours.append((g, pred_ego, pred_lidar, [a["token"] for a in gt_json]))
    return samples, ours


@pytest.fixture(scope="module")
def devkit_run(devkit):
    samples, ours = _scene(np.random.default_rng(20240611))
    return devkit(DEVKIT_SNIPPET, samples=samples), ours


def _close(a, b, tol=1e-6):
    if a is None or (isinstance(a, float) and math.isnan(a)):
        return b is None or (isinstance(b, float) and math.isnan(b))
    return b is not None and not math.isnan(b) and abs(a - b) <= tol


CASES = [("ego", "ego", NUSCENES), ("lidar", "lidar", NUSCENES), ("ego_vad", "ego", VAD), ("lidar_vad", "lidar", VAD)]


@pytest.mark.devkit
@pytest.mark.parametrize("key, frame, settings", CASES, ids=[c[0] for c in CASES])
def test_metrics_equal_devkit(devkit_run, key, frame, settings):
    ref_all, ours = devkit_run
    ref = ref_all[key]
    pairs = [(g, pe if frame == "ego" else pl) for g, pe, pl, _ in ours]
    res = detection.compute_detection(pairs, frame, settings)
    m = res.metrics
    assert _close(m["map"], ref["map"]), (m["map"], ref["map"])
    assert _close(m["nds"], ref["nds"]), (m["nds"], ref["nds"])
    for cls in DETECTION_CLASSES:
        for th in ("0.5", "1.0", "2.0", "4.0"):
            assert _close(m["ap"][cls][th], ref["ap"][cls][th]), (cls, th, m["ap"][cls][th], ref["ap"][cls][th])
        for ours_name, dk_name in detection.TP_METRICS.items():
            a, b = m["tp_errors_per_class"][cls][ours_name], ref["tp"][cls][dk_name]
            assert _close(a, b), (cls, ours_name, a, b)
        np.testing.assert_allclose(res.curves[(cls, 2.0)].precision, ref["precision"][cls], atol=1e-9)
    for ours_name, dk_name in detection.TP_METRICS.items():
        assert _close(m["tp_errors"][ours_name], ref["tp_errors"][dk_name]), ours_name
    # the case is not degenerate
    assert 0.1 < m["map"] < 0.9 and sum(m["counts"]["gt"].values()) > 100, (m["map"], m["counts"])
    assert m["ap"]["construction_vehicle"]["2.0"] == 0.0 and m["ap"]["trailer"]["2.0"] == 0.0


@pytest.mark.devkit
@pytest.mark.parametrize("key, frame, settings", CASES, ids=[c[0] for c in CASES])
def test_filters_equal_devkit(devkit_run, key, frame, settings):
    """Range, zero-point and bike-rack filters keep exactly the boxes ``filter_eval_boxes`` keeps."""
    ref_all, ours = devkit_run
    ref = ref_all[key]
    pairs = [(g, pe if frame == "ego" else pl) for g, pe, pl, _ in ours]
    masks = detection.evaluated_masks(pairs, frame, settings)
    racked = 0
    for (g, _, _, tokens), (mg, mp) in zip(ours, masks):
        assert sorted(tokens[i] for i in np.flatnonzero(mg)) == sorted(ref["gt_kept"][g.token])
        assert np.flatnonzero(mp).tolist() == ref["pred_kept"][g.token]
        racked += int(not mp[-3]) + int(not mp[-2]) + int(mp[-1])
    assert racked == 3 * len(ours)      # the rack's two cycle predictions dropped, its car kept, in every sample
