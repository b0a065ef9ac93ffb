"""Agents and buildings as box-part solids."""
from __future__ import annotations

import numpy as np
import pytest
import shapely

from genad_data.boxes import box_corners_batch
from genad_data.classes import CATEGORIES
from genad_data.synth.lidar import points_in_box
from genad_data.synth.solids import BUILDING_INSTANCE_ID, building_solid, solid_for


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("with_rider", [True, False])
def test_parts_inside_annotation_box(category, with_rider):
    center, size, yaw = np.array([12.0, -3.0, 0.9]), np.array([1.9, 4.6, 1.8]), 0.7
    s = solid_for(category, center, size, yaw, color_seed=3, instance_id=7, with_rider=with_rider)
    assert s.instance_id == 7 and s.num_parts >= 1
    assert s.colors_rgb.dtype == np.uint8 and s.colors_rgb.shape == (s.num_parts, 3)
    corners = box_corners_batch(s.centers, s.sizes_wlh, s.yaws).reshape(-1, 3)
    assert points_in_box(corners, center, size, yaw, tolerance_m=1e-9).all()
    assert np.all(s.intensities >= 0) and np.all(s.intensities <= 255)


def test_colours_vary_per_instance_but_are_deterministic():
    make = lambda seed: solid_for("vehicle.car", [0, 0, 0.8], [1.9, 4.5, 1.6], 0.0, seed, seed)  # noqa: E731
    np.testing.assert_array_equal(make(1).colors_rgb, make(1).colors_rgb)
    assert len({tuple(make(k).colors_rgb[0]) for k in range(20)}) > 5


def test_category_shapes():
    car = solid_for("vehicle.car", [0, 0, 0.8], [1.9, 4.5, 1.6], 0.0, 0, 0)
    assert car.num_parts == 2 and car.centers[1, 2] > car.centers[0, 2]          # cabin on top
    cone = solid_for("movable_object.trafficcone", [0, 0, 0.4], [0.4, 0.4, 0.8], 0.0, 0, 1)
    assert np.all(np.diff(cone.sizes_wlh[:, 0]) < 0)                              # shrinking stack
    assert cone.colors_rgb[1, 0] > 200 and cone.colors_rgb[1, 2] < 80              # orange
    ped = solid_for("human.pedestrian.adult", [0, 0, 0.9], [0.7, 0.7, 1.8], 0.0, 0, 2)
    assert ped.num_parts == 3
    bike = solid_for("vehicle.bicycle", [0, 0, 0.8], [0.6, 1.8, 1.6], 0.0, 0, 3, with_rider=False)
    rider = solid_for("vehicle.bicycle", [0, 0, 0.8], [0.6, 1.8, 1.6], 0.0, 0, 3, with_rider=True)
    assert rider.num_parts > bike.num_parts
    with pytest.raises(ValueError):
        solid_for("vehicle.spaceship", [0, 0, 0], [1, 1, 1], 0.0, 0, 0)


def test_building_solid_covers_footprint():
    footprint = shapely.Polygon([(0, 0), (20, 5), (17, 17), (-3, 12)])
    b = building_solid(footprint, 12.0, color_seed=0)
    assert b.instance_id == BUILDING_INSTANCE_ID == -1 and b.num_parts == 1
    assert b.box_center[2] == pytest.approx(6.0) and b.box_size_wlh[2] == pytest.approx(12.0)
    pts = np.c_[np.asarray(footprint.exterior.coords), np.full(5, 1.0)]
    assert points_in_box(pts, b.box_center, b.box_size_wlh, b.box_yaw, tolerance_m=1e-6).all()
    assert b.box_size_wlh[0] * b.box_size_wlh[1] == pytest.approx(footprint.minimum_rotated_rectangle.area)
