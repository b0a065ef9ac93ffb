"""Planning L2 / collision / boundary metrics: hand-computed cases for every protocol (genad_eval.planning).

All scenes are built by hand in the ego frame (x forward, y left). The factory's LiDAR sits 0.985793 m ahead of
the ego origin, yawed −90° (LiDAR x = right = −y_ego, LiDAR y = forward = x_ego), so the ego box (4.084 × 1.85 m,
centre 0.5 m ahead of the LiDAR origin) spans x ∈ [p − 0.556, p + 3.528], y ∈ [q − 0.925, q + 0.925] for an
ego-origin position (p, q) and the current heading.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from genad_data.convert.vector_map import resample_polyline
import pytest

from genad_eval import planning as P
from genad_eval.ground_truth import FutureBoxes, SampleGT
from tests.genad_eval.gt_fields import planar_transforms

LIDAR_X = 0.985793
LIDAR2EGO = np.array([[0.0, 1.0, 0.0, LIDAR_X],
                      [-1.0, 0.0, 0.0, 0.0],
                      [0.0, 0.0, 1.0, 1.84],
                      [0.0, 0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------------------------------------
# factory
# ----------------------------------------------------------------------------------------------------------

@dataclass
class Agent:
    """A box annotated now (ego frame) and, unless ``future`` says otherwise, standing still."""

    center: tuple
    size_wl: tuple = (2.0, 1.0)
    yaw: float = 0.0
    category: str = "vehicle.car"
    lidar: int = 10
    radar: int = 0
    visibility: int = 4
    future: list | None = None        # 6 × (x, y, yaw), ego frame of now
    future_mask: list | None = None   # 6 bools (the instance is annotated at that keyframe)

    def pose(self, k):
        return tuple(self.future[k]) if self.future is not None else (self.center[0], self.center[1], self.yaw)

    def present(self, k):
        return True if self.future_mask is None else bool(self.future_mask[k])


def _future_boxes(items):
    m = len(items)
    return FutureBoxes(
        center=np.array([[x, y, 0.8] for (x, y, _), _a in items]).reshape(m, 3),
        size_wlh=np.array([[a.size_wl[0], a.size_wl[1], 1.5] for _p, a in items]).reshape(m, 3),
        yaw=np.array([yaw for (_x, _y, yaw), _a in items], float),
        label=np.zeros(m, np.int64),
        category=tuple(a.category for _p, a in items),
        visibility=np.array([a.visibility for _p, a in items], np.int64),
        num_lidar_pts=np.array([a.lidar for _p, a in items], np.int64),
        num_radar_pts=np.array([a.radar for _p, a in items], np.int64),
        instance=tuple(f"i{j}" for j in range(m)))


def make_gt(path, *, token="s0", yaw=None, mask=None, agents=(), later=(), boundaries=(), lidar2ego=LIDAR2EGO):
    """SampleGT with the ego origin's future ``path`` (6, 2), ``agents`` annotated now (their future boxes are
    the future annotations), ``later`` = (step, Agent) boxes annotated only at that future keyframe, and
    road-boundary polylines."""
    path = np.asarray(path, float)
    mask = np.ones(6, bool) if mask is None else np.asarray(mask, bool)
    yaw = np.zeros(6) if yaw is None else np.asarray(yaw, float)
    agents = list(agents)
    n = len(agents)
    future = []
    for k in range(6):
        if not mask[k]:
            future.append(None)
            continue
        items = [(a.pose(k), a) for a in agents if a.present(k)] + [(a.pose(k), a) for s, a in later if s == k]
        future.append(_future_boxes(items))
    poses = np.zeros((n, 6, 3))
    fmask = np.zeros((n, 6), bool)
    for i, a in enumerate(agents):
        for k in range(6):
            poses[i, k] = a.pose(k)
            fmask[i, k] = a.present(k) and mask[k]
    return SampleGT(
        token=token, scene_name="scene-0", index_in_scene=0, timestamp_us=0,
        ego2global=np.eye(4), lidar2ego=lidar2ego, ego_velocity=np.zeros(2), ego_acceleration=np.zeros(2),
        ego_yaw_rate=0.0, can_bus=np.zeros(18), command=2,
        ego_history_poses=np.zeros((4, 3)), ego_history_mask=np.zeros(4, bool),
        ego_future_poses=np.concatenate([np.where(mask[:, None], path, 0.0), yaw[:, None]], axis=1),
        ego_future_mask=mask,
        future_ego2ego=planar_transforms(np.concatenate([np.where(mask[:, None], path, 0.0), yaw[:, None]], axis=1)),
        box_center=np.array([[a.center[0], a.center[1], 0.8] for a in agents]).reshape(n, 3),
        box_size_wlh=np.array([[a.size_wl[0], a.size_wl[1], 1.5] for a in agents]).reshape(n, 3),
        box_yaw=np.array([a.yaw for a in agents], float),
        box_velocity=np.zeros((n, 2)), box_label=np.zeros(n, np.int64),
        box_category=tuple(a.category for a in agents), box_attribute=tuple("" for _ in agents),
        box_visibility=np.array([a.visibility for a in agents], np.int64),
        box_num_lidar_pts=np.array([a.lidar for a in agents], np.int64),
        box_num_radar_pts=np.array([a.radar for a in agents], np.int64),
        box_instance=tuple(f"i{j}" for j in range(n)),
        box_future_poses=poses, box_future_mask=fmask, box_future_z=np.full((n, 6), 0.8), future_boxes=tuple(future),
        map_class=np.full(len(boundaries), 2, np.int64), map_points=tuple(np.asarray(b, float) for b in boundaries),
        map_lidar_class=np.zeros(0, np.int64), map_lidar_points=(),
        map_bevplanner_class=np.full(len(boundaries), 2, np.int64),
        map_bevplanner_points=tuple(np.asarray(b, float) for b in boundaries))


def straight(step_m, lateral=None):
    """(6, 2) path at ``step_m`` per step along x, optional per-step y."""
    x = step_m * np.arange(1, 7, dtype=float)
    y = np.zeros(6) if lateral is None else np.asarray(lateral, float)
    return np.stack([x, y], axis=1)


def away(x, y, k_at):
    """Future poses: at (x, y) only at step ``k_at``, 12 m to the left (far from every path) otherwise."""
    return [(x, y, 0.0) if k == k_at else (x, 12.0, 0.0) for k in range(6)]


ALL = (P.GENAD, P.VAD, P.UNIAD, P.BEVPLANNER, P.STRICT)


# ----------------------------------------------------------------------------------------------------------
# L2 conventions
# ----------------------------------------------------------------------------------------------------------

def _l2_example():
    gt = straight(2.0)
    a = (make_gt(gt, token="A"), gt.copy())                                  # errors 0
    b = (make_gt(gt, token="B"), gt + np.stack([np.zeros(6), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]], 1))
    e_c = np.array([0.0, 0.5, 1.0, 1.0, 2.0, 3.0])                           # along (0.6, 0.8): |·| = e
    c = (make_gt(gt, token="C"), gt + e_c[:, None] * np.array([0.6, 0.8]))
    return [a, b, c]


def test_l2_at_versus_upto_three_samples():
    m = P.evaluate_planning(_l2_example(), "ego", P.VAD)
    # at T (index 2T-1): A 0, B [0.2, 0.4, 0.6], C [0.5, 1.0, 3.0]
    assert m["l2_at_1s"] == pytest.approx((0 + 0.2 + 0.5) / 3)          # 0.2333
    assert m["l2_at_2s"] == pytest.approx((0 + 0.4 + 1.0) / 3)          # 0.4667
    assert m["l2_at_3s"] == pytest.approx((0 + 0.6 + 3.0) / 3)          # 1.2
    # up to T: B 0.15 / 0.25 / 0.35; C 0.25 / 0.625 / 1.25
    assert m["l2_upto_1s"] == pytest.approx((0 + 0.15 + 0.25) / 3)      # 0.1333
    assert m["l2_upto_2s"] == pytest.approx((0 + 0.25 + 0.625) / 3)     # 0.2917
    assert m["l2_upto_3s"] == pytest.approx((0 + 0.35 + 1.25) / 3)      # 0.5333
    assert m["l2_at_avg"] == pytest.approx(1.9 / 3)                     # (0.2333 + 0.4667 + 1.2) / 3 = 0.6333
    assert m["l2_upto_avg"] == pytest.approx((0.4 + 0.875 + 1.6) / 9)   # 0.3194
    assert m["samples"] == 3
    assert m["collision_upto_3s"] == 0.0
    # the helpers on their own
    err = P.l2_errors(np.array([[[0, 0]] * 6]), np.array([[[3, 4]] * 6]))
    assert err.tolist() == [[5.0] * 6]
    assert P.l2_upto(np.array([[1, 2, 3, 4, 5, 6.0]]), 2).tolist() == [2.5]
    assert P.l2_at(np.array([[1, 2, 3, 4, 5, 6.0]]), 2).tolist() == [4.0]


@pytest.mark.parametrize("settings", ALL, ids=lambda s: s.name)
def test_avg_keys_are_the_mean_of_the_horizons(settings):
    pairs = _l2_example()
    # plus a sample whose prediction hits a car at steps 3..6 (k = 2..5), so the collision keys are non-zero
    car = Agent((11.0, 3.0), size_wl=(2.0, 2.0))              # x ∈ [10, 12], y ∈ [2, 4]
    gt = straight(1.0)
    pred = straight(1.0) + np.array([[0, 0], [0, 0], [5, 3], [5, 3], [5, 3], [5, 3]])
    pairs.append((make_gt(gt, token="D", agents=[car]), pred))
    m = P.evaluate_planning(pairs, "ego", settings)
    prefixes = ["l2_at", "l2_upto", "collision_at", "collision_upto", "collision_any"]
    if settings.boundary:
        prefixes += ["boundary_at", "boundary_upto", "boundary_any"]
    else:
        assert not any(k.startswith("boundary") for k in m)
    for p in prefixes:
        assert m[f"{p}_avg"] == pytest.approx((m[f"{p}_1s"] + m[f"{p}_2s"] + m[f"{p}_3s"]) / 3)
    # the car: pred at (8, 3) from k = 2 → box x ∈ [7.44, 11.53], y ∈ [2.08, 3.93]: hit at k = 2..5 everywhere
    assert m["collision_at_1s"] == 0.0
    assert m["collision_at_2s"] == pytest.approx(0.25) and m["collision_at_3s"] == pytest.approx(0.25)
    assert m["collision_upto_2s"] == pytest.approx(0.5 / 4)   # steps 3, 4 of 4 in one sample of four
    assert m["collision_upto_3s"] == pytest.approx(4 / 6 / 4)
    assert m["collision_any_1s"] == 0.0 and m["collision_any_3s"] == pytest.approx(0.25)


# ----------------------------------------------------------------------------------------------------------
# denominators: truncated futures
# ----------------------------------------------------------------------------------------------------------

def test_truncated_future_vad_skips_uniad_masks():
    # sample A: full future, GT 1 m/step, pred 3 m to the left (e = 3 at every step); a car that is at
    # (7.5, 3) only at step 6 (x ∈ [7, 8], y ∈ [2, 4]): pred box at (6, 3) spans x ∈ [5.44, 9.53],
    # y ∈ [2.08, 3.93] → hit at k = 5 only; the GT box (y ≤ 0.925) never hits.
    car = Agent((7.5, 12.0), size_wl=(2.0, 1.0), future=away(7.5, 3.0, 5))
    gt_a = straight(1.0)
    a = (make_gt(gt_a, token="A", agents=[car]), gt_a + [0.0, 3.0])
    # sample B: only 4 future keyframes; errors 0.5 at the valid steps, garbage (but on nothing) after
    mask = [True, True, True, True, False, False]
    gt_b = straight(1.0)
    pred_b = gt_b + [0.0, 0.5]
    pred_b[4:] = [[40.0, 40.0], [50.0, 50.0]]
    b = (make_gt(gt_b, token="B", mask=mask), pred_b)

    vad = P.evaluate_planning([a, b], "ego", P.VAD)
    assert vad["samples"] == 1                                  # B skipped (fut_valid_flag)
    assert vad["l2_at_3s"] == pytest.approx(3.0) and vad["l2_upto_1s"] == pytest.approx(3.0)
    assert vad["collision_at_3s"] == 1.0 and vad["collision_at_2s"] == 0.0
    assert vad["collision_upto_3s"] == pytest.approx(1 / 6) and vad["collision_any_3s"] == 1.0

    uni = P.score_planning([a, b], "ego", P.UNIAD)
    m = uni.metrics()
    assert m["samples"] == 2                                    # B kept, in every denominator
    assert uni.l2[1].tolist() == pytest.approx([0.5, 0.5, 0.5, 0.5, 0.0, 0.0])   # masked L2
    assert m["l2_at_1s"] == pytest.approx((3.0 + 0.5) / 2)      # 1.75
    assert m["l2_at_3s"] == pytest.approx((3.0 + 0.0) / 2)      # 1.5: B's zero dilutes
    assert m["l2_upto_3s"] == pytest.approx((3.0 + 2.0 / 6) / 2)  # 1.6667
    assert m["l2_upto_2s"] == pytest.approx((3.0 + 0.5) / 2)
    assert uni.gt_collision[1, 4:].all() and not uni.gt_collision[1, :4].any()   # 255-filled → GT-collided
    assert uni.collision[1].tolist() == [0.0] * 6
    assert m["collision_at_3s"] == pytest.approx(0.5)           # A's hit over 2 samples
    assert m["collision_upto_3s"] == pytest.approx(1 / 6 / 2)
    assert m["collision_any_3s"] == pytest.approx(0.5)


# ----------------------------------------------------------------------------------------------------------
# GT-collision masking
# ----------------------------------------------------------------------------------------------------------

def test_gt_collision_masks_the_step_but_keeps_it_in_the_denominator():
    # GT 2 m/step; pred = GT except steps 5, 6 → (10, 3), (12, 3) (step 6 moves straight: heading 0 for the
    # heading-aware boxes too).
    # car O1 at (8, 0) only at step 3 (k = 2): GT box at (6, 0) spans x ∈ [5.44, 9.53] → GT and pred hit at k = 2.
    # car O2 at (14, 3) (x ∈ [13.5, 14.5], y ∈ [2, 4]) only at step 6: the pred box at (12, 3)
    # (x ∈ [11.44, 15.53], y ∈ [2.08, 3.93]) hits, the GT box at (12, 0) (y ≤ 0.925) does not.
    o1 = Agent((8.0, 12.0), future=away(8.0, 0.0, 2))
    o2 = Agent((14.0, 12.0), future=away(14.0, 3.0, 5))
    gt = straight(2.0)
    pred = gt.copy()
    pred[4:] = [[10.0, 3.0], [12.0, 3.0]]
    pairs = [(make_gt(gt, agents=[o1, o2]), pred)]
    for settings in (P.VAD, P.UNIAD, P.BEVPLANNER, P.STRICT):
        sc = P.score_planning(pairs, "ego", settings)
        assert sc.pred_collision_raw[0].tolist() == [False, False, True, False, False, True], settings.name
        assert sc.gt_collision[0].tolist() == [False, False, True, False, False, False], settings.name
        assert sc.collision[0].tolist() == [0, 0, 0, 0, 0, 1], settings.name
        m = sc.metrics()
        assert m["collision_upto_2s"] == 0.0                  # k = 2 masked
        assert m["collision_upto_3s"] == pytest.approx(1 / 6)  # masked step still counted: 1 of 6
        assert m["collision_any_2s"] == 0.0 and m["collision_any_3s"] == 1.0
    unmasked = P.evaluate_planning(pairs, "ego", replace(P.VAD, mask_gt_collisions=False))
    assert unmasked["collision_upto_2s"] == pytest.approx(1 / 4)
    assert unmasked["collision_upto_3s"] == pytest.approx(2 / 6)


# ----------------------------------------------------------------------------------------------------------
# grid border clamping
# ----------------------------------------------------------------------------------------------------------

def test_grid_clamping_vad_versus_strict():
    # A car at (49.75, 0), x ∈ [49.25, 50.25], at step 6 only (annotated now at (20, 12), inside VAD's window:
    # LiDAR (−12, 19.0); at steps 1–5 at (49.75, 12), off every path). VAD raster (ego frame; native (u, v) = (−y, x)): rows round((−v + 50)/0.5) = 0..2
    # → forward cells i_v 197..199, the top border. The pred jumps to x = 60 at step 6: its cells
    # i_v = floor(60/0.5) + 99..106 = 219..226 are clamped onto row 199 → collision under VAD/GenAD;
    # strict (no grid, exact box x ∈ [59.44, 63.53]) → no collision; VAD without clamping → none.
    car = Agent((20.0, 12.0), future=away(49.75, 0.0, 5))
    gt = straight(1.0)
    pred = np.array([[10, 0], [20, 0], [30, 0], [40, 0], [45, 0], [60, 0]], float)
    pairs = [(make_gt(gt, agents=[car]), pred)]
    assert P.evaluate_planning(pairs, "ego", P.VAD)["collision_at_3s"] == 1.0
    assert P.evaluate_planning(pairs, "ego", P.GENAD)["collision_at_3s"] == 1.0
    assert P.evaluate_planning(pairs, "ego", replace(P.VAD, clamp_to_grid=False))["collision_at_3s"] == 0.0
    assert P.evaluate_planning(pairs, "ego", P.STRICT)["collision_at_3s"] == 0.0
    # the footprint helper: the clamped cells all sit on the border row
    cells = P.ego_footprint_cells(np.array([[0.0, 60.0]] * 6), np.zeros(6), P.VAD, 0.5 + LIDAR_X,
                                  np.array([0.0, 1.0]))
    assert set(cells[5][:, 1].tolist()) == {199} and len(cells[5]) == 32


# ----------------------------------------------------------------------------------------------------------
# obstacle classes (quirk Q1)
# ----------------------------------------------------------------------------------------------------------

def test_vad_obstacle_class_quirk():
    # a pedestrian standing at (7.5, 3) (0.8 × 0.8 m: x ∈ [7.1, 7.9], y ∈ [2.6, 3.4]); the pred runs 3 m to the
    # left of the GT: at step 6 its box at (6, 3) spans x ∈ [5.44, 9.53], y ∈ [2.08, 3.93] and covers it;
    # the GT (1 m/step, y = 0, box y ≤ 0.925) never reaches y = 2.6.
    gt = straight(1.0)
    pred = gt + [0.0, 3.0]
    pairs = []
    for tok, cat in (("adult", "human.pedestrian.adult"), ("police", "human.pedestrian.police_officer")):
        ped = Agent((7.5, 3.0), size_wl=(0.8, 0.8), category=cat)
        pairs.append((make_gt(gt, token=tok, agents=[ped]), pred))
    vad = P.score_planning(pairs, "ego", P.VAD)
    assert vad.collision[:, 5].tolist() == [0.0, 1.0]          # adult (category index 0) is not an obstacle
    assert P.evaluate_planning(pairs, "ego", P.GENAD)["collision_at_3s"] == pytest.approx(0.5)
    assert P.score_planning(pairs, "ego", P.STRICT).collision[:, 5].tolist() == [1.0, 1.0]
    assert P.evaluate_planning(pairs, "ego", P.UNIAD)["collision_at_3s"] == 0.0        # vehicles only
    assert P.evaluate_planning(pairs, "ego", P.BEVPLANNER)["collision_at_3s"] == 0.0
    # the category tables
    assert "human.pedestrian.adult" not in P.VAD.obstacle_categories
    assert "vehicle.truck" not in P.VAD.obstacle_categories and "vehicle.bus.rigid" not in P.VAD.obstacle_categories
    assert set(P.VAD.obstacle_categories) == {
        "human.pedestrian.police_officer", "human.pedestrian.construction_worker", "vehicle.car",
        "vehicle.construction", "vehicle.trailer", "movable_object.barrier", "movable_object.trafficcone"}
    assert "human.pedestrian.adult" in P.STRICT.obstacle_categories


def test_vad_window_and_point_filters():
    # a car at (7.5, 16) (x ∈ [7, 8], y ∈ [15, 17]) is at LiDAR x = −y_ego = −16, outside VAD's (−15, 15):
    # the pred 16 m to the left (box at (6, 16): x ∈ [5.44, 9.53], y ∈ [15.08, 16.93]) hits it only without
    # the window.
    gt = straight(1.0)
    far = Agent((7.5, 16.0), size_wl=(2.0, 1.0))
    pairs = [(make_gt(gt, agents=[far]), gt + [0.0, 16.0])]
    assert P.evaluate_planning(pairs, "ego", P.VAD)["collision_at_3s"] == 0.0            # outside the window
    assert P.evaluate_planning(pairs, "ego", replace(P.VAD, agent_window_lidar=None))["collision_at_3s"] == 1.0
    # a car at (7.5, 3) with no LiDAR point (3 radar points), the pred 3 m to the left hits it at step 6
    pred2 = gt + [0.0, 3.0]
    empty = Agent((7.5, 3.0), size_wl=(2.0, 1.0), lidar=0, radar=3)
    pairs2 = [(make_gt(gt, agents=[empty]), pred2)]
    assert P.evaluate_planning(pairs2, "ego", P.VAD)["collision_at_3s"] == 0.0           # 0 LiDAR points
    assert P.evaluate_planning(pairs2, "ego", P.BEVPLANNER)["collision_at_3s"] == 1.0    # radar counts
    assert P.evaluate_planning(pairs2, "ego", P.UNIAD)["collision_at_3s"] == 1.0         # no point filter


# ----------------------------------------------------------------------------------------------------------
# heading-aware box
# ----------------------------------------------------------------------------------------------------------

def test_heading_aware_box_versus_fixed_box():
    # pred turns left: (2,0) (4,0) (6,0) (8,0) (10,2) (10,4): the last step moves (0, 2) → heading 90°.
    # fixed box at (10, 4): x ∈ [9.44, 13.53], y ∈ [3.08, 4.93].
    # rotated box (heading 90°, centre 1.486 m to the left of (10, 4)): x ∈ [9.08, 10.93], y ∈ [3.44, 7.53].
    # sample L: a 0.6 m car at (10, 6.5) at step 6 → rotated hits, fixed misses.
    # sample F: a 0.6 m car at (13, 4) at step 6 → fixed hits, rotated misses.
    pred = np.array([[2, 0], [4, 0], [6, 0], [8, 0], [10, 2], [10, 4]], float)
    gt = straight(1.5)                                   # 1.5 m steps ≥ 1 m: BEV-Planner keeps heading 0
    small = dict(size_wl=(0.6, 0.6))
    pairs = [(make_gt(gt, token="L", later=[(5, Agent((10.0, 6.5), **small))]), pred),
             (make_gt(gt, token="F", later=[(5, Agent((13.0, 4.0), **small))]), pred)]
    for settings, expected in ((P.UNIAD, [0.0, 1.0]), (P.BEVPLANNER, [1.0, 0.0]), (P.STRICT, [1.0, 0.0])):
        sc = P.score_planning(pairs, "ego", settings)
        assert sc.collision[:, 5].tolist() == expected, settings.name
        assert not sc.collision[:, :5].any()
    # the heading rules on their own
    fwd = np.array([1.0, 0.0])
    h = P.displacement_headings(pred, fwd, 1.0)
    assert h[5] == pytest.approx(np.pi / 2) and h[4] == pytest.approx(np.pi / 4) and h[0] == 0.0
    slow = np.array([[0.5, 0.0], [0.5, 0.9], [1, 1], [1, 1], [1, 1], [1, 1]])
    assert P.displacement_headings(slow, fwd, 1.0).tolist() == [0.0] * 6     # < 1 m per step: reset to 0
    yaw = P.path_yaw_headings(pred, fwd, 0.5)
    assert yaw[5] == pytest.approx(np.pi / 2)                      # (10,4) − (10,2)
    assert yaw[4] == pytest.approx(np.arctan2(4, 2))               # chord (10,4) − (8,0)
    assert yaw[0] == 0.0


def test_footprint_cell_counts():
    # VAD box in the LiDAR frame: 8 cells along × 4 across (metrics.md §2.1); BEV-Planner in the ego frame at
    # 0.1 m: 41 × 18 = 738 cells (§2.4)
    vad = P.ego_footprint_cells(np.zeros((6, 2)), np.zeros(6), P.VAD, 0.5, np.array([0.0, 1.0]))
    assert len(vad[0]) == 32
    assert sorted(set(vad[0][:, 1].tolist())) == list(range(97, 105))   # rows: forward
    assert sorted(set(vad[0][:, 0].tolist())) == list(range(98, 102))
    bev = P.ego_footprint_cells(np.zeros((6, 2)), np.zeros(6), P.BEVPLANNER, 0.5 + LIDAR_X, np.array([1.0, 0.0]))
    assert len(bev[0]) == 738


def test_obstacle_rounding_rules():
    # LiDAR-frame box x ∈ [−0.2, 0.8] (right), y ∈ [9.6, 10.6] (forward), native = LiDAR (x, y).
    corners = P.box_corners_2d(np.array([[0.3, 10.1]]), np.array([0.0]), np.array([1.0]), np.array([1.0]))
    vad = P.obstacle_raster(corners, P.VAD)
    # VAD: cols round((x + 50)/0.5) = 100..102; image rows round((−y + 50)/0.5) = 79..81 → i_v = 118..120
    iu, iv = np.nonzero(vad)
    assert sorted(set(iu.tolist())) == [100, 101, 102] and sorted(set(iv.tolist())) == [118, 119, 120]
    uni = P.obstacle_raster(corners, P.UNIAD)
    # UniAD: rows round((y + 50)/0.5) = 119..121
    iu, iv = np.nonzero(uni)
    assert sorted(set(iu.tolist())) == [100, 101, 102] and sorted(set(iv.tolist())) == [119, 120, 121]
    bev = P.obstacle_raster(corners, P.BEVPLANNER)
    # BEV-Planner: int((p + 49.95)/0.1): x 497..507, y 595..605
    iu, iv = np.nonzero(bev)
    assert (iu.min(), iu.max(), iv.min(), iv.max()) == (497, 507, 595, 605)


# ----------------------------------------------------------------------------------------------------------
# road boundary
# ----------------------------------------------------------------------------------------------------------

def test_boundary_intersection_bevplanner():
    # a boundary across the road at x = 12.5 (y from −10 to 10). GT 1 m/step: its box reaches at most 9.53.
    # pred 2 m/step: boxes reach 5.53, 7.53, 9.53, 11.53, 13.53, 15.53 and start at p − 0.556 → the boxes at
    # (10, 0) [9.44, 13.53] and (12, 0) [11.44, 15.53] cross it (k = 4, 5). BEV-Planner raster: the line is
    # pixel column int((12.5 + 49.95)/0.1) = 624, the footprint at (10, 0) covers columns 594..634.
    line = [[12.5, -10.0], [12.5, 10.0]]
    pairs = [(make_gt(straight(1.0), boundaries=[line]), straight(2.0))]
    for settings in (P.BEVPLANNER, P.STRICT):
        sc = P.score_planning(pairs, "ego", settings)
        assert sc.boundary[0].tolist() == [0, 0, 0, 0, 1, 1], settings.name
        m = sc.metrics()
        assert m["boundary_at_2s"] == 0.0 and m["boundary_at_3s"] == 1.0
        assert m["boundary_upto_3s"] == pytest.approx(2 / 6)
        assert m["boundary_any_2s"] == 0.0 and m["boundary_any_3s"] == 1.0
        assert m["boundary_any_avg"] == pytest.approx(1 / 3)
        assert m["collision_any_3s"] == 0.0
    assert "boundary_any_3s" not in P.evaluate_planning(pairs, "ego", P.VAD)
    # the GT itself crossing the boundary masks that step: a boundary at x = 9.0 is crossed by the GT box at
    # (6, 0) [5.44, 9.53] (k = 5) and by the pred boxes at (6, 0) and (8, 0) (k = 2, 3)
    pairs = [(make_gt(straight(1.0), boundaries=[[[9.0, -10.0], [9.0, 10.0]]]), straight(2.0))]
    sc = P.score_planning(pairs, "ego", P.BEVPLANNER)
    assert sc.gt_boundary[0].tolist() == [False] * 5 + [True]
    assert sc.boundary[0].tolist() == [0, 0, 1, 1, 0, 0]
    # polyline resampling (BEV-Planner's 20 points)
    r = resample_polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 9.0]]), 20)
    assert r.shape == (20, 2) and np.allclose(r[0], 0) and np.allclose(r[-1], [10, 9]) and np.allclose(r[1], [1, 0])


# ----------------------------------------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------------------------------------

def test_ego_and_lidar_frames_give_the_same_collisions():
    # a realistic LiDAR mount (0.12° off −90°, small lateral offset); straight-heading paths, so the LiDAR
    # origin's path is the ego origin's path shifted by the LiDAR offset.
    yaw = -np.pi / 2 + 0.002
    l2e = np.eye(4)
    l2e[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    l2e[:3, 3] = [0.943, 0.01, 1.84]
    # pred drifts left 0.5 m/step; car A at (11.5, 3) (y ∈ [2.2, 3.8]) at step 5 → pred box at (10, 2)
    # (y ∈ [1.08, 2.93], x ∈ [9.44, 13.53]) hits (also rotated 14°); car B at (12, 5.5) at step 6 misses.
    a = Agent((11.5, 12.0), size_wl=(1.6, 1.0), future=away(11.5, 3.0, 4))
    b = Agent((12.0, 12.0), size_wl=(1.0, 1.0), future=away(12.0, 5.5, 5))
    gt_path = straight(2.0)
    pred_e = straight(2.0, lateral=[0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    gt = make_gt(gt_path, agents=[a, b], lidar2ego=l2e)
    inv = np.linalg.inv(l2e)
    pred_l = (pred_e + l2e[:2, 3]) @ inv[:2, :2].T + inv[:2, 3]
    for settings in ALL:
        e = P.score_planning([(gt, pred_e)], "ego", settings)
        li = P.score_planning([(gt, pred_l)], "lidar", settings)
        assert e.collision[0].tolist() == [0, 0, 0, 0, 1, 0], settings.name
        assert li.collision[0].tolist() == e.collision[0].tolist(), settings.name
        assert li.gt_collision.tolist() == e.gt_collision.tolist()
        np.testing.assert_allclose(li.l2, e.l2, atol=1e-9)      # straight heading: same errors


# ----------------------------------------------------------------------------------------------------------
# the fast path equals the full-grid reference implementation
# ----------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("settings", [P.VAD, P.UNIAD, P.BEVPLANNER, replace(P.VAD, clamp_to_grid=False)],
                         ids=["vad", "uniad", "bevplanner", "vad-noclamp"])
def test_patch_rasterisation_matches_full_grid(settings):
    rng = np.random.default_rng(7)
    pairs = []
    for s in range(6):
        gt_path = np.cumsum(rng.uniform([0.5, -0.5], [3.0, 0.5], (6, 2)), axis=0)
        pred = gt_path + rng.normal(0, 1.5, (6, 2))
        if s == 5:
            pred[4:] = [[45.0, 0.5], [62.0, 1.0]]                 # leaves the grid
        agents = []
        for _ in range(25):
            x, y = rng.uniform(-5, 20), rng.uniform(-6, 6)
            fut = [(x + rng.normal(0, 1), y + rng.normal(0, 1), rng.uniform(-3, 3)) for _ in range(6)]
            if s == 5:
                fut[5] = (49.7, rng.uniform(-1, 1), 0.3)
            agents.append(Agent((x, y), size_wl=tuple(rng.uniform(0.4, 2.5, 2)), yaw=rng.uniform(-3, 3),
                                category="vehicle.car", future=fut))
        lines = [rng.uniform(-5, 25, (3, 2)) for _ in range(3)]
        pairs.append((make_gt(gt_path, token=f"r{s}", agents=agents, boundaries=lines), pred))
    sett = replace(settings, boundary=True, boundary_resample_pts=20)
    sc = P.score_planning(pairs, "ego", sett)
    nf = P.native_frame("ego", sett.raster)
    expect_hits = expect_b = 0
    for s, (gt, pred) in enumerate(pairs):
        path_n = np.asarray(pred) @ nf.rotation.T
        gt_n = np.asarray(gt.ego_future_poses[:, :2]) @ nf.rotation.T
        if sett.box_heading == "displacement":
            hp = P.displacement_headings(path_n, nf.forward)
            hg = P.displacement_headings(gt_n, nf.forward)
        else:
            hp = hg = np.zeros(6)
        cells_p = P.ego_footprint_cells(path_n, hp, sett, 0.5 + LIDAR_X, nf.forward)
        cells_g = P.ego_footprint_cells(gt_n, hg, sett, 0.5 + LIDAR_X, nf.forward)
        segs = []
        for pts in gt.map_points:
            r = resample_polyline(pts, 20)
            segs.append(np.stack([r[:-1], r[1:]], axis=1))
        braster = P.boundary_raster(np.concatenate(segs) @ nf.rotation.T, sett)
        for k in range(6):
            fb = gt.future_boxes[k]
            c = fb.center[:, :2] @ nf.rotation.T
            corners = P.box_corners_2d(c, fb.yaw + nf.yaw_offset, fb.size_wlh[:, 1], fb.size_wlh[:, 0])
            occ = P.obstacle_raster(corners, sett)
            ph = occ[cells_p[k][:, 0], cells_p[k][:, 1]].any() if len(cells_p[k]) else False
            gh = occ[cells_g[k][:, 0], cells_g[k][:, 1]].any() if len(cells_g[k]) else False
            assert sc.pred_collision_raw[s, k] == ph and sc.gt_collision[s, k] == gh, (s, k)
            pb = braster[cells_p[k][:, 0], cells_p[k][:, 1]].any() if len(cells_p[k]) else False
            assert sc.pred_boundary_raw[s, k] == pb, (s, k)
            expect_hits += ph
            expect_b += pb
    assert expect_hits > 3 and expect_b > 1       # the random scenes do exercise the hit path


def test_presets_and_validation():
    assert set(P.PRESETS) == {"genad", "vad", "uniad", "bevplanner", "strict"}
    assert replace(P.GENAD, name="vad") == P.VAD
    with pytest.raises(ValueError):
        P.PlanningSettings(raster="nope")
    with pytest.raises(ValueError):
        P.PlanningSettings(obstacle_categories=("vehicle.spaceship",))
    empty = P.evaluate_planning([], "ego", P.STRICT)
    assert empty["samples"] == 0 and np.isnan(empty["l2_at_1s"]) and "boundary_any_3s" in empty


def test_gt_path_and_exact_geometry_match_the_references():
    # the vectorised GT path equals genad_eval.frames.gt_plan_path (realistic mount, turning GT), and the
    # exact (strict) footprint test equals shapely on whole scenes, in both frames
    import shapely

    from genad_eval.frames import eval_from_ego, gt_plan_path, points_to, yaws_to
    rng = np.random.default_rng(3)
    yaw0 = -np.pi / 2 + 0.002
    l2e = np.eye(4)
    l2e[:2, :2] = [[np.cos(yaw0), -np.sin(yaw0)], [np.sin(yaw0), np.cos(yaw0)]]
    l2e[:3, 3] = [0.943, 0.01, 1.84]
    pairs = []
    for s in range(8):
        path = np.cumsum(rng.uniform([0.5, -0.8], [3.0, 0.8], (6, 2)), axis=0)
        agents = [Agent((rng.uniform(-5, 20), rng.uniform(-5, 5)), size_wl=tuple(rng.uniform(0.4, 3, 2)),
                        yaw=rng.uniform(-3, 3), category="human.pedestrian.adult") for _ in range(20)]
        gt = make_gt(path, token=f"x{s}", yaw=np.cumsum(rng.normal(0, 0.1, 6)), agents=agents,
                     boundaries=[rng.uniform(-5, 25, (4, 2))], lidar2ego=l2e)
        pairs.append((gt, path + rng.normal(0, 1.0, (6, 2))))
    for frame in ("ego", "lidar"):
        zero = [(g, np.zeros((6, 2))) for g, _ in pairs]
        sc = P.score_planning(zero, frame, P.VAD)
        ref = np.array([np.linalg.norm(gt_plan_path(g, frame), axis=1) for g, _ in pairs])
        np.testing.assert_allclose(sc.l2, ref, atol=1e-12)
        fp = pairs if frame == "ego" else [
            (g, points_to(eval_from_ego(g, frame), p + g.lidar2ego[:2, 3])) for g, p in pairs]
        sc = P.score_planning(fp, frame, P.STRICT)
        fwd = np.array([1.0, 0.0]) if frame == "ego" else np.array([0.0, 1.0])
        off = 0.5 + (l2e[0, 3] if frame == "ego" else 0.0)
        n_hits = 0
        for s, (g, p) in enumerate(fp):
            t = eval_from_ego(g, frame)
            heads = P.path_yaw_headings(p, fwd, P.STRICT.heading_min_step_m)
            gt_heads = yaws_to(t, g.ego_future_poses[:, 2]) - (0.0 if frame == "ego" else np.pi / 2)
            lines = shapely.LineString(points_to(t, g.map_points[0]))
            for k in range(6):
                fb = g.future_boxes[k]
                obs = shapely.MultiPolygon([shapely.Polygon(c) for c in P.box_corners_2d(
                    points_to(t, fb.center)[:, :2], yaws_to(t, fb.yaw), fb.size_wlh[:, 1], fb.size_wlh[:, 0])])
                cases = ((p[k], heads[k], sc.pred_collision_raw[s, k], sc.pred_boundary_raw[s, k]),
                         (gt_plan_path(g, frame)[k], gt_heads[k], sc.gt_collision[s, k], sc.gt_boundary[s, k]))
                for path_k, h, got, got_b in cases:
                    d = np.cos(h) * fwd + np.sin(h) * np.array([-fwd[1], fwd[0]])
                    box = shapely.Polygon(P.box_corners_2d((path_k + off * d)[None], [np.arctan2(d[1], d[0])],
                                                           [4.084], [1.85])[0])
                    assert got == box.intersects(obs), (frame, s, k)
                    assert got_b == box.intersects(lines), (frame, s, k)
                    n_hits += got
        assert n_hits > 5


def test_settings_evaluated_together_give_each_settings_own_metrics_and_errors():
    pairs = _l2_example()
    settings = list(P.PRESETS.values())
    many = P.evaluate_planning_many(pairs, "ego", settings)
    assert [str(m) for m in many] == [str(P.evaluate_planning(pairs, "ego", st)) for st in settings]
    for bad, message in ((None, "sample B: no planned path"), (np.zeros((5, 2)), "sample B: plan must be")):
        with pytest.raises(ValueError, match=message):
            P.evaluate_planning_many([pairs[0], (pairs[1][0], bad), pairs[2]], "ego", settings)
