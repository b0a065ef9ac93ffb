"""The frame window: which previous keyframes, padding at the scene start, ego motion and prev_valid."""
from __future__ import annotations

import math

import numpy as np

from genad_data.frames import pose_matrix_2d
from genad_model.training.history import pad_history, relative_motion, select_history, window_motion


def test_eval_takes_the_immediately_previous_keyframes_oldest_first():
    assert select_history([7, 6, 5, 4], 2, 3, None) == [6, 7]
    assert select_history([7], 2, 3, None) == [None, 7]            # one keyframe into the scene
    assert select_history([], 2, 3, None) == [None, None]


def test_training_draws_history_frames_of_the_pool_sorted_in_time():
    previous = [9, 8, 7, 6]
    seen = set()
    for epoch in range(12):
        pick = select_history(previous, 2, 3, np.random.default_rng((0, epoch, 9)))
        assert len(pick) == 2 and set(pick) <= {9, 8, 7} and pick == sorted(pick)
        seen.add(tuple(pick))
        assert pick == select_history(previous, 2, 3, np.random.default_rng((0, epoch, 9)))   # same key, same pick
    assert seen == {(8, 9), (7, 9), (7, 8)}                        # all 3 choices over the epochs
    # near the scene start the slots before it are missing, as upstream
    picks = {tuple(select_history([4], 2, 3, np.random.default_rng((0, e, 5)))) for e in range(12)}
    assert picks == {(None, 4), (None, None)}


def test_padding_invalid_reuses_the_current_keyframe_and_duplicate_the_oldest_present():
    rows, present = pad_history([None, 7], 8, "invalid")
    assert rows == [8, 7, 8] and present.tolist() == [False, True, True]
    rows, present = pad_history([None, 7], 8, "duplicate")
    assert rows == [7, 7, 8] and present.tolist() == [True, True, True]
    rows, present = pad_history([None, None], 8, "duplicate")
    assert rows == [8, 8, 8] and present.tolist() == [True, True, True]


def test_relative_motion_of_hand_poses():
    # previous ego at (10, 5) heading 90° (facing +y global); current at (10, 7) heading 120°:
    # 2 m straight ahead of the previous pose, turned 30° left
    prev, cur = pose_matrix_2d(10, 5, math.pi / 2), pose_matrix_2d(10, 7, 2 * math.pi / 3)
    np.testing.assert_allclose(relative_motion(prev, cur), [2.0, 0.0, math.pi / 6], atol=1e-12)
    # current 1 m to the previous pose's left (global −x when facing +y), same heading
    np.testing.assert_allclose(relative_motion(prev, pose_matrix_2d(9, 5, math.pi / 2)), [0, 1, 0], atol=1e-12)


def test_prev_valid_and_motion_at_the_scene_start():
    poses = np.stack([pose_matrix_2d(0, 0, 0), pose_matrix_2d(3, 0, 0), pose_matrix_2d(3, 0, 0)])
    # "invalid" padding: row 0 is the current keyframe standing in for a missing one
    motion, valid = window_motion(poses, np.array([False, True, True]))
    assert valid.tolist() == [False, False, True]
    np.testing.assert_allclose(motion[:2], 0)
    # every row present: row 1 moved 3 m forward from row 0
    motion, valid = window_motion(np.stack([pose_matrix_2d(0, 0, 0), pose_matrix_2d(3, 0, 0),
                                            pose_matrix_2d(6, 0, 0)]), np.ones(3, bool))
    assert valid.tolist() == [False, True, True]
    np.testing.assert_allclose(motion, [[0, 0, 0], [3, 0, 0], [3, 0, 0]], atol=1e-6)
    assert motion.dtype == np.float32
