"""Targets of hand-built keyframe rows: the box filter, NaN velocities, relative agent futures, the map cut to the
model patch with VAD's per-class rules, and the ring resampling (P distinct points)."""
from __future__ import annotations

import numpy as np
import pytest
import shapely

from genad_data.map_cut import BOUNDARY, DIVIDER, PED_CROSSING, cut_map
from genad_data.polylines import resample_polyline
from genad_model.training.data_config import DataConfig
from genad_model.training.targets import box_targets, ego_state, keyframe_targets, map_targets

X_RANGE, Y_RANGE = (-30.0, 30.0), (-15.0, 15.0)
BOUNDS = (-30.0, -15.0, 30.0, 15.0)
DATA = DataConfig(history_frames=2, image_hw=(96, 160), x_range_m=X_RANGE, y_range_m=Y_RANGE, map_points=6,
                  train=False)


def box_row(boxes: list[dict]) -> dict:
    """Box columns shaped as ``Keyframe`` from per-box dicts (defaults: a car with 5 LiDAR points at (10, 2, 1))."""
    full = [{"label": 0, "centre": (10.0, 2.0, 1.0), "size": (2.0, 4.5, 1.6), "yaw": 0.3, "velocity": (1.0, 0.0),
             "lidar": 5, "radar": 0, "future": np.zeros((6, 3)), "mask": np.zeros(6, bool)} | b for b in boxes]
    return {
        "box_label": np.array([b["label"] for b in full], dtype=np.int64),
        "box_center_m": np.array([b["centre"] for b in full], dtype=np.float64).reshape(-1, 3),
        "box_size_wlh_m": np.array([b["size"] for b in full], dtype=np.float64).reshape(-1, 3),
        "box_yaw_rad": np.array([b["yaw"] for b in full], dtype=np.float64),
        "box_velocity_mps": np.array([b["velocity"] for b in full], dtype=np.float64).reshape(-1, 2),
        "box_num_lidar_pts": np.array([b["lidar"] for b in full], dtype=np.int64),
        "box_num_radar_pts": np.array([b["radar"] for b in full], dtype=np.int64),
        "box_future_poses": np.array([b["future"] for b in full], dtype=np.float64).reshape(-1, 6, 3),
        "box_future_mask": np.array([b["mask"] for b in full], dtype=bool).reshape(-1, 6),
    }


# ------------------------------------------------------------------------------------------------ boxes

def test_boxes_are_filtered_by_class_points_and_range_and_nan_velocity_becomes_zero():
    row = box_row([
        {"velocity": (np.nan, np.nan)},                        # 0 kept, velocity → 0
        {"label": -1},                                          # 1 not a detection class
        {"label": 8, "lidar": 0, "radar": 0},                  # 2 no LiDAR or radar point
        {"label": 8, "lidar": 0, "radar": 2, "centre": (-29.9, -14.9, 0.9), "velocity": (1.5, -2.0)},  # 3 kept
        {"centre": (31.0, 0.0, 1.0)},                          # 4 ahead of the patch
        {"centre": (30.0, 0.0, 1.0)},                          # 5 on the edge: not strictly inside
        {"centre": (5.0, -15.5, 1.0)},                         # 6 right of the patch
        {"label": 10},                                          # 7 beyond the 10 classes
    ])
    boxes, labels, fut, mask = box_targets(row, X_RANGE, Y_RANGE, num_classes=10)
    assert labels.tolist() == [0, 8]
    np.testing.assert_allclose(boxes[0], [10, 2, 1, 2, 4.5, 1.6, 0.3, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(boxes[1], [-29.9, -14.9, 0.9, 2, 4.5, 1.6, 0.3, 1.5, -2.0], rtol=1e-6)
    assert boxes.dtype == np.float32 and fut.shape == (2, 6, 2) and mask.shape == (2, 6)


def test_agent_futures_are_relative_to_the_current_centre_and_zero_where_masked():
    future = np.array([[11, 2, 0], [12, 2.5, 0], [99, 99, 0], [14, 4, 0], [0, 0, 0], [0, 0, 0]], dtype=float)
    mask = np.array([True, True, False, True, False, False])
    row = box_row([{"future": future, "mask": mask}])       # centre (10, 2)
    _, _, fut, fut_mask = box_targets(row, X_RANGE, Y_RANGE, num_classes=10)
    np.testing.assert_allclose(fut[0], [[1, 0], [2, 0.5], [0, 0], [4, 2], [0, 0], [0, 0]])
    assert fut_mask[0].tolist() == mask.tolist()


def test_no_boxes_give_empty_arrays_of_the_right_shapes():
    boxes, labels, fut, mask = box_targets(box_row([]), X_RANGE, Y_RANGE, num_classes=10)
    assert boxes.shape == (0, 9) and labels.shape == (0,) and fut.shape == (0, 6, 2) and mask.shape == (0, 6)


# ------------------------------------------------------------------------------------------------ map

def test_a_closed_ring_resamples_to_p_distinct_points_whatever_its_start_vertex():
    # a 4 m × 2 m crossing (perimeter 12 m) given from two start vertices; P = 6 → one point every 2 m
    a = np.array([(0, 0), (4, 0), (4, 2), (0, 2), (0, 0)], dtype=float)
    b = np.array([(4, 0), (4, 2), (0, 2), (0, 0), (4, 0)], dtype=float)
    pa, la, ca = map_targets([PED_CROSSING], [a], BOUNDS, points=6)
    pb, _, cb = map_targets([PED_CROSSING], [b], BOUNDS, points=6)
    assert la.tolist() == [PED_CROSSING] and ca.tolist() == [True] and cb.tolist() == [True]
    np.testing.assert_allclose(pa[0], [(0, 0), (2, 0), (4, 0), (4, 2), (2, 2), (0, 2)], atol=1e-6)
    np.testing.assert_allclose(np.roll(pb[0], 2, axis=0), pa[0], atol=1e-6)    # the same points, shifted by 2
    assert len(np.unique(np.round(pa[0], 6), axis=0)) == 6                      # no repeated first point
    # direct resampling to P points would repeat the first point and space them 12/5 m apart
    np.testing.assert_allclose(resample_polyline(a, 6)[0], resample_polyline(a, 6)[-1])


def test_an_open_line_keeps_both_ends():
    pts, labels, closed = map_targets([DIVIDER], [np.array([(0, 1), (5, 1)], float)], BOUNDS, points=6)
    np.testing.assert_allclose(pts[0], np.c_[np.linspace(0, 5, 6), np.ones(6)], atol=1e-6)
    assert labels.tolist() == [DIVIDER] and closed.tolist() == [False]


def test_a_divider_crossing_the_patch_edge_is_clipped_exactly_at_the_edge():
    line = np.array([(20, 5), (40, 5)], dtype=float)
    cut = cut_map([DIVIDER], [line], BOUNDS)
    assert [c for c, _ in cut] == [DIVIDER]
    np.testing.assert_allclose(cut[0][1], [(20, 5), (30, 5)])
    pts, _, closed = map_targets([DIVIDER], [line], BOUNDS, points=6)
    np.testing.assert_allclose(pts[0], np.c_[np.linspace(20, 30, 6), np.full(6, 5.0)], atol=1e-5)
    assert closed.tolist() == [False]


def test_a_boundary_ring_is_clipped_0_2_m_inside_the_patch():
    road = np.array([(-40, -5), (40, -5), (40, 5), (-40, 5), (-40, -5)], dtype=float)   # cut at both ends
    cut = cut_map([BOUNDARY], [road], BOUNDS)
    assert [c for c, _ in cut] == [BOUNDARY, BOUNDARY]
    for (_, edge), y in zip(sorted(cut, key=lambda e: e[1][0, 1]), (-5, 5)):
        np.testing.assert_allclose(np.sort(edge[:, 0]), [-29.8, 29.8], atol=1e-9)
        np.testing.assert_allclose(edge[:, 1], [y, y], atol=1e-9)
    _, labels, closed = map_targets([BOUNDARY], [road], BOUNDS, points=6)
    assert labels.tolist() == [BOUNDARY, BOUNDARY] and closed.tolist() == [False, False]


def test_a_crossing_partly_outside_is_cut_as_an_area():
    crossing = np.array([(25, -2), (35, -2), (35, 2), (25, 2), (25, -2)], dtype=float)  # 10 × 4, half outside
    cut = cut_map([PED_CROSSING], [crossing], BOUNDS)
    assert len(cut) == 1
    ring = cut[0][1]
    np.testing.assert_allclose(ring[0], ring[-1])                                # still a closed ring
    assert shapely.Polygon(ring).area == pytest.approx(5 * 4)                    # x ∈ [25, 30], y ∈ [−2, 2]
    pts, labels, closed = map_targets([PED_CROSSING], [crossing], BOUNDS, points=6)
    assert labels.tolist() == [PED_CROSSING] and closed.tolist() == [True] and pts.shape == (1, 6, 2)
    # 6 points 3 m apart on the 18 m boundary of the cut rectangle, none repeated
    assert pts[0, :, 0].min() == pytest.approx(25) and pts[0, :, 0].max() == pytest.approx(30)
    on_edge = (np.isclose(pts[0, :, 0], 25) | np.isclose(pts[0, :, 0], 30) | np.isclose(np.abs(pts[0, :, 1]), 2))
    assert on_edge.all() and len(np.unique(np.round(pts[0], 5), axis=0)) == 6
    gaps = np.linalg.norm(np.diff(np.vstack([pts[0], pts[0][:1]]), axis=0), axis=1)
    assert np.all(gaps <= 3.0 + 1e-6)


def test_elements_outside_degenerate_or_too_short_are_dropped():
    elements = [np.array([(40, 0), (50, 0)], float),        # divider outside
                np.array([(1, 1), (1, 1)], float),           # zero length
                np.array([(2, 2)], float)]                   # one point
    pts, labels, closed = map_targets([DIVIDER, DIVIDER, BOUNDARY], elements, BOUNDS, points=6)
    assert pts.shape == (0, 6, 2) and labels.shape == (0,) and closed.shape == (0,)


# ------------------------------------------------------------------------------------------------ whole keyframe

def test_keyframe_targets_ego_future_command_and_state():
    future = np.c_[np.arange(1, 7) * 2.0, np.arange(1, 7) * 0.1, np.zeros(6)]
    mask = np.array([True] * 4 + [False] * 2)
    row = box_row([{}]) | {
        "map_class": np.array([DIVIDER]), "map_points_m": [np.array([(0, 1), (5, 1)], float)],
        "ego_future_poses": future, "ego_future_mask": mask, "driving_command": 1,
        "ego_velocity_mps": np.array([4.0, 0.1]), "ego_acceleration_mps2": np.array([0.5, -0.2]),
        "ego_yaw_rate_radps": 0.05}
    t = keyframe_targets(row, DATA)
    np.testing.assert_allclose(t.ego_future_xy, [(2, 0.1), (4, 0.2), (6, 0.3), (8, 0.4), (0, 0), (0, 0)], atol=1e-6)
    assert t.ego_future_mask.tolist() == mask.tolist() and t.command == 1
    assert t.boxes.shape == (1, 9) and t.map_points.shape == (1, 6, 2)
    np.testing.assert_allclose(ego_state(row), [4.0, 0.1, 0.5, -0.2, 0.05], rtol=1e-6)
