"""Box corners in the devkit's convention."""
from __future__ import annotations

import numpy as np
import pytest

from genad_data.boxes import box_corners, box_corners_batch


def test_hand_computed_yaw_90():
    # w=2 (y), l=4 (x), h=1; yaw +90°: local +x (front) → global +y
    c = box_corners([10.0, 20.0, 1.0], [2.0, 4.0, 1.0], np.pi / 2)
    expected_first = np.array([10.0 - 1.0, 20.0 + 2.0, 1.5])      # front-left-top: local (2, 1, 0.5)
    np.testing.assert_allclose(c[0], expected_first, atol=1e-12)
    np.testing.assert_allclose(c[6], [10.0 + 1.0, 20.0 - 2.0, 0.5], atol=1e-12)   # back-right-bottom
    np.testing.assert_allclose(c.mean(axis=0), [10.0, 20.0, 1.0], atol=1e-12)
    assert np.all(c[:4, 1] > 20.0) and np.all(c[4:, 1] < 20.0)   # first four face forward


def test_batch_matches_single():
    rng = np.random.default_rng(0)
    centers, sizes, yaws = rng.normal(size=(5, 3)), rng.uniform(0.5, 5, (5, 3)), rng.uniform(-3, 3, 5)
    batch = box_corners_batch(centers, sizes, yaws)
    assert batch.shape == (5, 8, 3)
    for i in range(5):
        np.testing.assert_allclose(batch[i], box_corners(centers[i], sizes[i], yaws[i]))


@pytest.mark.devkit
def test_matches_devkit_box_corners(devkit):
    rng = np.random.default_rng(1)
    cases = [(rng.normal(size=3).tolist(), rng.uniform(0.5, 5, 3).tolist(), float(rng.uniform(-3, 3))) for _ in range(4)]
    code = """
from nuscenes.utils.data_classes import Box
from pyquaternion import Quaternion
RESULT = [Box(c, s, Quaternion(axis=[0, 0, 1], angle=y)).corners().T.tolist() for c, s, y in ARGS["cases"]]
"""
    result = devkit(code, cases=cases)
    for (c, s, y), ref in zip(cases, result):
        np.testing.assert_allclose(box_corners(c, s, y), np.array(ref), atol=1e-9)
