"""Arcline paths: closed forms and equality with the devkit's discretisation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from genad_data.synth.arcline import ArcPath, PathPiece, discretize_like_devkit

R = 12.0
PATHS = {
    "straight": ArcPath((10.0, 5.0, 0.3), (PathPiece("S", 40.0),)),
    "left_arc": ArcPath((0.0, 0.0, 0.0), (PathPiece("L", math.pi / 2 * R, R),)),
    "right_arc": ArcPath((3.0, -2.0, 2.0), (PathPiece("R", 1.3 * R, R),)),
    "sls": ArcPath((100.0, 50.0, -1.0), (PathPiece("S", 3.0), PathPiece("L", 9.0, 8.0), PathPiece("S", 4.0))),
    "s_bend": ArcPath((0.0, 0.0, math.pi / 2), (PathPiece("L", 20.0, 60.0), PathPiece("R", 20.0, 60.0))),
    "multi": ArcPath((5.0, 5.0, 3.0), (PathPiece("S", 10.0), PathPiece("R", 15.0, 30.0), PathPiece("S", 7.5),
                                       PathPiece("L", 15.0, 20.0), PathPiece("S", 0.2), PathPiece("R", 5.0, 10.0))),
}


def test_quarter_circle_end_pose():
    end = PATHS["left_arc"].end_pose
    np.testing.assert_allclose(end, (R, R, math.pi / 2), atol=1e-9)
    mid = PATHS["left_arc"].poses_at(np.array([math.pi / 4 * R]))[0]
    np.testing.assert_allclose(mid, (R * math.sin(math.pi / 4), R - R * math.cos(math.pi / 4), math.pi / 4), atol=1e-9)


def test_right_arc_and_straight_closed_forms():
    p = ArcPath((0.0, 0.0, 0.0), (PathPiece("R", math.pi * 5.0, 5.0),))
    np.testing.assert_allclose(p.end_pose[:2], (0.0, -10.0), atol=1e-9)
    assert abs(abs(p.end_pose[2]) - math.pi) < 1e-9
    s = PATHS["straight"]
    np.testing.assert_allclose(s.end_pose, (10 + 40 * math.cos(0.3), 5 + 40 * math.sin(0.3), 0.3), atol=1e-9)
    assert s.length_m == pytest.approx(40.0)


def test_poses_at_clipped_and_polyline_ends():
    p = PATHS["multi"]
    poses = p.poses_at(np.array([-5.0, 0.0, p.length_m, p.length_m + 3]))
    np.testing.assert_allclose(poses[0], poses[1])
    np.testing.assert_allclose(poses[2], poses[3])
    np.testing.assert_allclose(poses[2], p.end_pose, atol=1e-9)
    line = p.polyline(0.5)
    np.testing.assert_allclose(line[0], (5.0, 5.0, 3.0), atol=1e-12)
    np.testing.assert_allclose(line[-1], p.end_pose, atol=1e-9)
    steps = np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1)
    assert steps.max() <= 0.5 + 1e-9


def test_records_are_valid_shapes_and_chain():
    for path in PATHS.values():
        records = path.to_arcline_records()
        for r in records:
            assert r["shape"] in ("LSL", "LSR", "RSL", "RSR")
            assert len(r["segment_length"]) == 3 and r["radius"] > 0
        for a, b in zip(records, records[1:]):
            np.testing.assert_allclose(a["end_pose"], b["start_pose"], atol=1e-9)
        np.testing.assert_allclose(records[-1]["end_pose"], path.end_pose, atol=1e-9)
        assert sum(sum(r["segment_length"]) for r in records) == pytest.approx(path.length_m)


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    a, b = line[:-1, None, :2], line[1:, None, :2]
    p = points[None, :, :2]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1).min(axis=0)


def test_own_discretisation_lies_on_path():
    for path in PATHS.values():
        pts = discretize_like_devkit(path.to_arcline_records(), 0.5)
        assert _distance_to_polyline(pts, path.polyline(0.01)).max() < 1e-4


@pytest.mark.devkit
def test_discretisation_equals_devkit(devkit):
    records = {name: p.to_arcline_records() for name, p in PATHS.items()}
    code = """
from nuscenes.map_expansion.arcline_path_utils import discretize_lane
RESULT = {name: {str(res): discretize_lane(recs, res) for res in (0.5, 1.0, 2.3)} for name, recs in ARGS['records'].items()}
"""
    result = devkit(code, records=records)
    for name, recs in records.items():
        for res in (0.5, 1.0, 2.3):
            theirs = np.array(result[name][str(res)])
            ours = discretize_like_devkit(recs, res)
            assert theirs.shape == ours.shape, name
            np.testing.assert_allclose(ours[:, :2], theirs[:, :2], atol=1e-6, err_msg=name)
            dyaw = (ours[:, 2] - theirs[:, 2] + np.pi) % (2 * np.pi) - np.pi
            assert np.abs(dyaw).max() < 1e-6, name
