"""Motion metrics (EPA, minADE, minFDE, miss rate) on hand-built samples, expected values worked out by hand.

Unless a test says otherwise the LiDAR calibration is the identity, so the ego, LiDAR and evaluation frames
coincide and the GT window is x ∈ (−15, 15), y ∈ (−30, 30) of the ego frame. Trajectories are absolute positions.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_eval import motion
from genad_eval.frames import eval_from_ego, points_to
from genad_eval.ground_truth import SampleGT
from genad_eval.motion import GENAD, STRICT, VAD, accumulate_motion, evaluate_motion
from genad_eval.predictions import AgentPredictions

STEPS = np.arange(1, 7, dtype=np.float64)


# ------------------------------------------------------------------------------------------------ factory

def lidar2ego(yaw_deg: float = -90.0, translation=(1.0, 0.0, 1.8)) -> np.ndarray:
    """A LIDAR_TOP calibration (lidar → ego): a yaw about z and a translation. The default (exactly −90°) gives
    lidar (x, y) = (−y_ego, x_ego − 1)."""
    a = np.deg2rad(yaw_deg)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    m[:3, 3] = translation
    return m


def sample_gt(token: str = "t", *, l2e: np.ndarray | None = None, boxes=(), map_elements=()) -> SampleGT:
    """A keyframe (ego frame). ``boxes``: dicts with ``center`` (x, y[, z]), ``label`` (class name or −1) and
    optionally ``future`` (6, 2) centres, ``mask`` (6,), ``lidar_pts``; ``map_elements``: (class name, points)."""
    n = len(boxes)
    center, future = np.zeros((n, 3)), np.zeros((n, 6, 3))
    mask = np.ones((n, 6), dtype=bool)
    label, lidar_pts = np.full(n, -1, dtype=np.int64), np.full(n, 10, dtype=np.int64)
    for i, b in enumerate(boxes):
        c = np.asarray(b["center"], dtype=np.float64)
        center[i, :len(c)] = c
        label[i] = b["label"] if isinstance(b["label"], int) else DETECTION_CLASSES.index(b["label"])
        future[i, :, :2] = np.asarray(b.get("future", np.repeat(c[None, :2], 6, axis=0)), dtype=np.float64)
        mask[i] = np.asarray(b.get("mask", np.ones(6)), dtype=bool)
        lidar_pts[i] = b.get("lidar_pts", 10)
    # the map elements are given on VAD's patch (lidar ground-plane frame), and serve as every stored map
    classes = np.array([MAP_CLASSES.index(c) for c, _ in map_elements], dtype=np.int64)
    polylines = tuple(np.asarray(p, dtype=np.float64) for _, p in map_elements)
    return SampleGT(
        token=token, scene_name="scene-0001", index_in_scene=0, timestamp_us=0, ego2global=np.eye(4),
        lidar2ego=np.eye(4) if l2e is None else l2e, ego_velocity=np.zeros(2), ego_acceleration=np.zeros(2),
        ego_yaw_rate=0.0, can_bus=np.zeros(18), command=2, ego_history_poses=np.zeros((4, 3)),
        ego_history_mask=np.zeros(4, dtype=bool), ego_future_poses=np.zeros((6, 3)),
        ego_future_mask=np.ones(6, dtype=bool), future_ego2ego=np.tile(np.eye(4), (6, 1, 1)), box_center=center, box_size_wlh=np.ones((n, 3)), box_yaw=np.zeros(n),
        box_velocity=np.zeros((n, 2)), box_label=label, box_category=("",) * n, box_attribute=("",) * n,
        box_visibility=np.full(n, 4), box_num_lidar_pts=lidar_pts, box_num_radar_pts=np.zeros(n, dtype=np.int64),
        box_instance=tuple(f"i{i}" for i in range(n)), box_future_poses=future, box_future_mask=mask,
        box_future_z=np.repeat(center[:, 2:3], 6, axis=1), future_boxes=(None,) * 6,
        map_class=classes, map_points=polylines, map_lidar_class=classes, map_lidar_points=polylines,
        map_bevplanner_class=classes, map_bevplanner_points=polylines)


def agents(*items) -> AgentPredictions:
    """Predicted agents from (centre (x, y), class name, score, trajectories (modes, 6, 2)) tuples."""
    n = len(items)
    return AgentPredictions(
        center=np.array([[c[0], c[1], 0.0] for c, *_ in items]).reshape(n, 3), size_wlh=np.ones((n, 3)),
        yaw=np.zeros(n), velocity=np.zeros((n, 2)),
        label=np.array([DETECTION_CLASSES.index(lab) for _, lab, _, _ in items], dtype=np.int64),
        score=np.array([s for _, _, s, _ in items], dtype=np.float64), attribute=(None,) * n,
        trajectories=tuple(np.asarray(t, dtype=np.float64).reshape(-1, 6, 2) for *_, t in items),
        trajectory_scores=tuple(np.ones(np.asarray(t).reshape(-1, 6, 2).shape[0]) for *_, t in items))


def still(x: float, y: float) -> np.ndarray:
    """A trajectory (1 mode) standing at (x, y)."""
    return np.tile([x, y], (1, 6, 1)).astype(np.float64)


# ------------------------------------------------------------------------------------------------ tests

def test_epa_with_a_hit_a_miss_and_a_false_positive():
    gt = sample_gt(boxes=[
        {"center": (0, 5), "label": "car", "future": np.c_[STEPS, np.full(6, 5.0)]},     # A drives +1 m/step in x
        {"center": (5, -10), "label": "truck"},                                           # B stands still
    ])
    pred = agents(
        ((0.5, 5), "car", 0.9, np.c_[STEPS, np.full(6, 5.3)][None]),       # on A: every error 0.3 → hit
        ((5.5, -10), "truck", 0.8, np.c_[np.full(6, 5.5), -10 + 0.5 * STEPS][None]),   # on B: drifts away → miss
        ((10, 20), "car", 0.7, still(10, 20)),                             # nothing there: false positive
        ((0, 5), "car", 0.5, still(0, 5)),                                 # score ≤ 0.6: not evaluated
    )
    # B's errors: sqrt(0.5² + (0.5 k)²) = 0.5 sqrt(1 + k²), k = 1..6
    b_err = 0.5 * np.sqrt(1 + STEPS ** 2)
    assert b_err[-1] == pytest.approx(3.0414, abs=1e-4)                    # > 2 m: a miss
    r = evaluate_motion([(gt, pred)], "lidar", VAD)["car"]
    assert r["epa"] == pytest.approx((1 - 0.5 * 1) / 2)                     # (hit − 0.5 fp) / gt = 0.25
    assert r["min_ade"] == pytest.approx((0.3 + b_err.mean()) / 2)          # (0.3 + 1.84312) / 2 = 1.07156
    assert r["min_fde"] == pytest.approx((0.3 + b_err[-1]) / 2)             # (0.3 + 3.04138) / 2 = 1.67069
    assert r["miss_rate"] == pytest.approx(0.5)
    counts = accumulate_motion([(gt, pred)], "lidar", VAD)["car"]
    assert (counts.num_gt, counts.num_hit, counts.num_miss, counts.num_fp) == (2, 1, 1, 1)
    ped = evaluate_motion([(gt, pred)], "lidar", VAD)["pedestrian"]
    assert all(math.isnan(v) for v in ped.values())                        # no pedestrian at all


def test_dataset_reduction_sums_over_samples():
    # sample 1: one car hit; sample 2: one car, only a false positive → EPA = (1 − 0.5) / 2, not a mean of ratios
    gt1 = sample_gt("a", boxes=[{"center": (0, 0), "label": "car"}])
    gt2 = sample_gt("b", boxes=[{"center": (0, 0), "label": "car"}])
    p1 = agents(((0, 0), "car", 0.9, still(0, 0)))
    p2 = agents(((9, 9), "car", 0.9, still(9, 9)))
    r = evaluate_motion([(gt1, p1), (gt2, p2)], "lidar", VAD)["car"]
    assert r["epa"] == pytest.approx(0.25)
    assert r["min_ade"] == 0.0 and r["miss_rate"] == 0.0


def test_min_ade_and_min_fde_choose_their_modes_independently():
    gt = sample_gt(boxes=[
        {"center": (0, 0), "label": "car", "future": np.c_[STEPS, np.zeros(6)]},
        # a partially annotated GT: mask 1 1 1 0 1 1 → valid prefix of 3 steps (the later 1s do not count)
        {"center": (10, 0), "label": "car", "future": np.c_[10 + STEPS, np.zeros(6)], "mask": [1, 1, 1, 0, 1, 1]},
    ])
    m0 = np.c_[STEPS, np.zeros(6)]
    m0[5] = (6, 3)                                      # exact for 5 steps, 3 m off at the end: ADE 0.5, FDE 3
    m1 = np.c_[STEPS, np.ones(6)]                       # 1 m off everywhere: ADE 1, FDE 1
    partial = np.c_[10 + STEPS, np.full(6, 0.6)]
    partial[3:] = 100.0                                 # beyond the prefix: ignored
    pred = agents(((0, 0), "car", 0.9, np.stack([m0, m1])), ((10, 0), "car", 0.9, partial[None]))
    c = accumulate_motion([(gt, pred)], "lidar", VAD)["car"]
    # minADE of GT 1 = 0.5 (mode 0), minFDE = 1 (mode 1) → a hit; GT 2: ADE 0.6 over 3 steps, no FDE, not a GT
    assert (c.num_gt, c.num_hit, c.num_miss, c.num_fp) == (1, 1, 0, 0)     # GT 2 absorbs its prediction (Q10)
    assert (c.num_ade, c.num_fde) == (2, 1)
    assert c.sum_ade == pytest.approx(0.5 + 0.6)
    assert c.sum_fde == pytest.approx(1.0)
    r = evaluate_motion([(gt, pred)], "lidar", VAD)["car"]
    assert r["min_ade"] == pytest.approx(0.55) and r["min_fde"] == pytest.approx(1.0) and r["epa"] == 1.0


def test_score_threshold_is_strict_and_the_match_gate_is_2_m():
    gt = sample_gt(boxes=[{"center": (0, 0), "label": "car"}])
    at_threshold = agents(((0, 0), "car", 0.6, still(0, 0)))             # score 0.6 is not > 0.6: dropped
    c = accumulate_motion([(gt, at_threshold)], "lidar", VAD)["car"]
    assert (c.num_gt, c.num_hit, c.num_fp) == (1, 0, 0)
    too_far = agents(((2.1, 0), "car", 0.61, still(2.1, 0)))              # 2.1 m: no match, a false positive
    assert evaluate_motion([(gt, too_far)], "lidar", VAD)["car"]["epa"] == pytest.approx(-0.5)
    at_gate = agents(((2.0, 0), "car", 0.61, still(2.0, 0)))              # exactly 2 m: matched; FDE 2.0 ≤ 2: hit
    r = evaluate_motion([(gt, at_gate)], "lidar", VAD)["car"]
    assert r["epa"] == 1.0 and r["min_fde"] == pytest.approx(2.0) and r["miss_rate"] == 0.0


def test_hungarian_matching_minimises_the_total_distance():
    # greedy by score would give the 0.9 prediction GT 1 (0.5 m) and leave the other prediction 2.5 m from GT 0;
    # the assignment pairs prediction 0 → GT 0 (1.5 m) and prediction 1 → GT 1 (0.5 m)
    gt = sample_gt(boxes=[{"center": (0, 0), "label": "car"}, {"center": (2, 0), "label": "car"}])
    pred = agents(((1.5, 0), "car", 0.9, still(1.5, 0)), ((2.5, 0), "car", 0.8, still(2.5, 0)))
    pairs = motion.match_agents(pred.center, pred.label, np.array([[0.0, 0.0], [2.0, 0.0]]),
                                np.array([0, 0]), VAD)
    assert sorted(pairs) == [(0, 0), (1, 1)]
    c = accumulate_motion([(gt, pred)], "lidar", VAD)["car"]
    assert (c.num_hit, c.num_fp) == (2, 0)


def test_buckets_differ_between_vad_and_genad():
    gt = sample_gt(boxes=[{"center": (0, 0), "label": "motorcycle"},
                          {"center": (5, 5), "label": "construction_vehicle"}])
    pred = agents(((0, 0), "motorcycle", 0.9, still(0, 0)), ((5, 5), "construction_vehicle", 0.9, still(5, 5)))
    # VAD: neither class has a bucket → no GT, no FP (the motorcycle prediction is matched, the other ignored)
    vad = accumulate_motion([(gt, pred)], "lidar", VAD)["car"]
    assert (vad.num_gt, vad.num_hit, vad.num_fp) == (0, 0, 0)
    assert math.isnan(evaluate_motion([(gt, pred)], "lidar", VAD)["car"]["epa"])
    # GenAD: both count as cars; the motorcycle is hit; construction vehicles are not matchable (Q10): the GT is
    # never hit and its prediction is a false positive → EPA = (1 − 0.5) / 2
    genad = accumulate_motion([(gt, pred)], "lidar", GENAD)["car"]
    assert (genad.num_gt, genad.num_hit, genad.num_fp) == (2, 1, 1)
    assert evaluate_motion([(gt, pred)], "lidar", GENAD)["car"]["epa"] == pytest.approx(0.25)
    # ours: every bucketed class is matchable
    assert evaluate_motion([(gt, pred)], "lidar", STRICT)["car"]["epa"] == 1.0


def test_class_agnostic_vs_class_aware_matching():
    gt = sample_gt(boxes=[{"center": (0, 0), "label": "car"}])
    pred = agents(((0.2, 0), "pedestrian", 0.9, still(0, 0)))
    vad = accumulate_motion([(gt, pred)], "lidar", VAD)
    assert vad["car"].num_hit == 1 and vad["pedestrian"].num_fp == 0       # VAD: any dynamic class matches
    strict = accumulate_motion([(gt, pred)], "lidar", STRICT)
    assert strict["car"].num_hit == 0 and strict["pedestrian"].num_fp == 1


def test_gt_set_lidar_points_classes_and_the_lidar_frame_window():
    # LiDAR at (1, 0) in the ego frame, yawed −90°: lidar (x, y) = (−y_ego, x_ego − 1); the window
    # |x_l| < 15, |y_l| < 30 is |y_ego| < 15, x_ego ∈ (−29, 31) — whatever the evaluation frame
    l2e = lidar2ego()
    boxes = [{"center": (30.5, 0, 1.8), "label": "car"},          # y_l = 29.5: in
             {"center": (-29.5, 0, 1.8), "label": "car"},         # y_l = −30.5: out
             {"center": (0, 14.9, 1.8), "label": "pedestrian"},   # x_l = −14.9: in
             {"center": (0, -15.1, 1.8), "label": "pedestrian"},  # x_l = 15.1: out
             {"center": (0, 0, 1.8), "label": "car", "lidar_pts": 0},   # no LiDAR point: out
             {"center": (3, 3, 1.8), "label": -1}]                # not a detection class: out
    gt = sample_gt(l2e=l2e, boxes=boxes)
    for frame in ("ego", "lidar"):
        got = motion.motion_gt(gt, frame, VAD)
        assert [DETECTION_CLASSES[i] for i in got.label] == ["car", "pedestrian"]
        to_eval = eval_from_ego(gt, frame)
        expected = points_to(to_eval, np.array([[30.5, 0, 1.8], [0, 14.9, 1.8]]))[:, :2]
        np.testing.assert_allclose(got.center, expected, atol=1e-12)
        # perfect predictions in that frame: EPA 1 for both buckets
        pred = agents(*[(c, DETECTION_CLASSES[lab], 0.9, np.tile(c, (1, 6, 1)))
                        for c, lab in zip(got.center, got.label)])
        r = evaluate_motion([(gt, pred)], frame, VAD)
        assert r["car"]["epa"] == 1.0 and r["pedestrian"]["epa"] == 1.0
    np.testing.assert_allclose(motion.motion_gt(gt, "lidar", VAD).center, [[0, 29.5], [-14.9, -1]], atol=1e-9)


def test_strict_does_not_charge_predictions_outside_the_window():
    gt = sample_gt(boxes=[{"center": (0, 0), "label": "car"}])
    pred = agents(((0, 0), "car", 0.9, still(0, 0)), ((0, 31), "car", 0.9, still(0, 31)))   # y = 31: outside
    assert evaluate_motion([(gt, pred)], "lidar", VAD)["car"]["epa"] == pytest.approx(0.5)   # Q10
    assert evaluate_motion([(gt, pred)], "lidar", STRICT)["car"]["epa"] == 1.0


def _random_scene(rng, token, l2e):
    boxes, k = [], 0
    while len(boxes) < 12:
        c = rng.uniform([-28, -14], [30, 14])
        if any(np.hypot(*(c - np.asarray(b["center"][:2]))) < 3.0 for b in boxes):
            continue                                   # keep agents apart so the oracle matching is unambiguous
        v = rng.normal(size=2)
        boxes.append({"center": (*c, 1.8), "label": ["car", "truck", "bus", "trailer", "pedestrian"][k % 5],
                      "future": c + STEPS[:, None] * v})
        k += 1
    return sample_gt(token, l2e=l2e, boxes=boxes)


@pytest.mark.parametrize("frame", ["ego", "lidar"])
def test_oracle_predictions_score_perfectly(frame):
    rng = np.random.default_rng(3)
    l2e = lidar2ego(-89.88, (0.94, 0.0, 1.84))
    samples = []
    for i in range(5):
        gt = _random_scene(rng, f"s{i}", l2e)
        got = motion.motion_gt(gt, frame, VAD)
        pred = agents(*[(c, DETECTION_CLASSES[lab], 0.9, f[None]) for c, lab, f in
                        zip(got.center, got.label, got.future)])
        samples.append((gt, pred))
    for settings in (VAD, GENAD, STRICT):
        r = evaluate_motion(samples, frame, settings)
        for bucket in ("car", "pedestrian"):
            assert r[bucket]["epa"] == 1.0
            assert r[bucket]["min_ade"] == pytest.approx(0.0, abs=1e-9)
            assert r[bucket]["min_fde"] == pytest.approx(0.0, abs=1e-9)
            assert r[bucket]["miss_rate"] == 0.0


def test_no_predictions():
    gt = sample_gt(boxes=[{"center": (0, 0), "label": "car"}])
    empty = agents()
    for pred in (empty, None):
        r = evaluate_motion([(gt, pred)], "lidar", VAD)["car"]
        assert r["epa"] == 0.0 and math.isnan(r["min_ade"])


def test_counts_add_every_field():
    from dataclasses import fields

    from genad_eval.motion import MotionCounts

    a = MotionCounts(*range(1, 9))
    a.add(MotionCounts(*[10 * i for i in range(1, 9)]))
    assert [getattr(a, f.name) for f in fields(a)] == [11 * i for i in range(1, 9)]
