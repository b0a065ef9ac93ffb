"""The reference planner stops where the logged ego comes to rest (nuScenes has no traffic-light states), until the
log leaves that rest."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from genad_eval.pdms.constants import PdmsSettings, ReferenceParams
from genad_eval.pdms.reference import reference_planner
from genad_eval.pdms.scene import SceneBatch
from genad_eval.pdms.score import score_pdms
from genad_eval.pdms.shard_scenes import log_stop
from tests.genad_eval.pdms.hand_scenes import make_scene


def test_the_log_stops_where_a_keyframe_step_is_slower_than_half_a_metre_per_second():
    moving = np.array([[5.0 * k, 0.0, 0.0] for k in range(1, 7)])
    xy, until = log_stop(moving, np.ones(6, bool))
    assert np.isnan(xy).all() and until == np.inf
    stopping = np.array([[4, 0, 0], [7, 0, 0], [9, 0, 0], [10, 0, 0], [10.2, 0, 0], [10.2, 0, 0]], float)
    xy, until = log_stop(stopping, np.ones(6, bool))
    np.testing.assert_array_equal(xy, [10.2, 0.0])                 # 0.2 m in 0.5 s
    assert until == np.inf                                          # and it stays there: the stop holds
    assert np.isnan(log_stop(stopping, np.array([1, 1, 1, 0, 0, 0], bool))[0]).all()   # the log ends first


def test_a_rest_the_log_leaves_holds_until_its_last_keyframe_at_rest():
    """Steps (m per 0.5 s) 4, 3, 0.1, 0.1, 2, 3: at rest at keyframe 3 (t = 1.5 s, the first step < 0.25 m),
    still at keyframe 4 (2.0 s), gone in the step 2.0 → 2.5 s (2 m ≥ 0.25 m): held until 2.0 s. An ego at rest
    at t = 0 that drives off in its second step: at rest at keyframe 1, held until 0.5 s."""
    x = np.cumsum([4.0, 3.0, 0.1, 0.1, 2.0, 3.0])
    xy, until = log_stop(np.stack([x, np.zeros(6), np.zeros(6)], 1), np.ones(6, bool))
    np.testing.assert_allclose(xy, [7.1, 0.0])
    assert until == 2.0
    x = np.array([0.0, 0.375, 1.5, 3.375, 6.0, 9.375])
    xy, until = log_stop(np.stack([x, np.zeros(6), np.zeros(6)], 1), np.ones(6, bool))
    np.testing.assert_array_equal(xy, [0.0, 0.0])
    assert until == 0.5


def test_a_plan_that_stops_where_the_log_stops_makes_full_progress():
    """At 8 m/s on an empty road the log brakes evenly to rest 12 m ahead (a = 8² / (2 · 12) = 2.67 m/s²,
    x(t) = 8 t − 4/3 t², at rest at 3 s). Without light states the reference would drive on (> 20 m) and the
    logged plan's EP would be ≈ 12 / 24; with the virtual stop it stops at the same place (up to the IDM's
    discrete braking, ≈ 1 m), so the logged plan's EP is ≈ 1."""
    t = 0.5 * np.arange(1, 7)
    plan = np.stack([8.0 * t - 4.0 / 3.0 * t ** 2, np.zeros(6)], 1)[None]
    scene = replace(make_scene(v=8.0), log_stop_xy=np.array([12.0, 0.0]))
    stopped = score_pdms([scene], plan).rows[0]
    free = score_pdms([scene], plan, PdmsSettings(reference=ReferenceParams(stop_where_the_log_stops=False))).rows[0]
    assert free["reference_progress_m"] > 20.0 and free["ep"] < 0.7
    assert stopped["reference_progress_m"] < 14.0 and stopped["ep"] > 0.9
    assert stopped["progress_m"] == free["progress_m"]          # the plan itself is tracked the same way
    same = score_pdms([scene], plan, PdmsSettings(reference=ReferenceParams(release_when_the_log_leaves=False)))
    assert same.rows[0]["reference_progress_m"] == stopped["reference_progress_m"]   # stays at rest: no release


def test_an_ego_at_rest_that_drives_off_gives_a_stationary_plan_no_progress():
    """The ego is at rest at t = 0 (v = 0) on the empty straight road, waits 0.5 s and drives off at 3 m/s²:
    x = 1.5 (t − 0.5)², waypoints 0, 0.375, 1.5, 3.375, 6, 9.375 m. The log is at rest at keyframe 1 (0.5 s,
    0 m moved) and leaves in the next step (0.375 m in 0.5 s ≥ 0.25 m): the virtual stop at the origin holds
    until 0.5 s. The reference's IDM is held at the stop (gap = min_gap = s*, acceleration 0) through the
    leader updates at steps 0, 2, 4, released at step 6 (0.6 s), then accelerates at a = 1.5 m/s² (the free-road
    term (v / 15)^10 < 1e-6 and (s* / gap)² < 0.002 with the path end ≈ 196 m ahead): v_n = 0.15 (n − 6) m/s,
    s(3 s) = Σ_{n=6}^{29} 0.1 · 0.15 (n − 6) = 0.015 · 276 = 4.14 m of IDM rollout; tracked (0.2 s acceleration
    delay) a little less, still above the 3.75 m threshold. The stationary plan: progress 0, so EP = 0 / q_ref
    = 0 and PDMS = (5 TTC + 2 C) / 12 = 7/12. Held for the whole horizon (the rule before), the reference would
    stay at the origin, Q ≤ 3.75 m and EP 1 for the stationary plan."""
    t = 0.5 * np.arange(1, 7)
    x = 1.5 * np.maximum(t - 0.5, 0.0) ** 2
    xy, until = log_stop(np.stack([x, np.zeros(6), np.zeros(6)], 1), np.ones(6, bool))
    scene = replace(make_scene(v=0.0), log_stop_xy=xy, log_stop_until_s=until)
    ref = reference_planner(SceneBatch.stack([scene]))
    np.testing.assert_allclose(ref.poses[0, :8, 0], 0.0, atol=1e-9)   # v > 0 from step 7: x > 0 from 0.8 s
    np.testing.assert_allclose(ref.poses[0, -1, 0], 4.14, atol=0.01)
    still = np.zeros((1, 6, 2))
    row = score_pdms([scene], still).rows[0]
    assert 3.75 < row["reference_progress_m"] <= 4.14
    assert row["ep"] == 0.0 and row["ttc"] == 1.0 and row["comfort"] == 1.0
    np.testing.assert_allclose(row["pdms"], 7.0 / 12.0)
    logged = score_pdms([scene], np.stack([x, np.zeros(6)], 1)[None]).rows[0]
    assert logged["ep"] == 1.0 and logged["progress_m"] > row["reference_progress_m"]   # the log outruns it
    held = PdmsSettings(reference=ReferenceParams(release_when_the_log_leaves=False))
    old = score_pdms([scene], still, held).rows[0]
    assert old["reference_progress_m"] < 0.01 and old["ep"] == 1.0
