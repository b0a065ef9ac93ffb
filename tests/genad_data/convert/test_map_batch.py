"""The batched map extraction (``LocationMap.scene_map_columns`` / ``vectors_many``, ``RouteMap.scene_columns``)
against the per-patch rules it replaces, on a synthetic town.

Dividers and crossings must be bit for bit what clipping every element to the patch gives; boundaries (cut from a
block's union instead of the union of the clipped pieces) the same polylines up to the start vertex of a closed
ring, the order within the class and 1e-9 m.
"""
from __future__ import annotations

import numpy as np
import pytest
import shapely

from genad_data.convert.route_map import interpolate_points
from genad_data.convert.vector_map import (BOUNDARY, BOUNDARY_CELL_M, DIVIDER, PED_CROSSING, RING_MARGIN_M,
                                           LocalPatch, LocationMap, global_polygons, to_local_each)
from genad_data.frames import pose_matrix_2d
from genad_data.nuscenes.map_expansion import MapExpansion
from genad_data.shards.schema import (BEVPLANNER_MAP_PATCH_X_M, BEVPLANNER_MAP_PATCH_Y_M, MAP_PATCH_X_M,
                                      MAP_PATCH_Y_M, VAD_MAP_PATCH_X_M, VAD_MAP_PATCH_Y_M)
from genad_data.synth.generate import SynthConfig, synthesize

LOCATION = "singapore-onenorth"
TOL_M = 1e-9


@pytest.fixture(scope="module")
def town_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("town")
    synthesize(SynthConfig(out_dir=root, num_scenes=1, keyframes_per_scene=4, write_images=False, seed=2),
               progress=False)
    return root / "maps" / "expansion" / f"{LOCATION}.json"


@pytest.fixture(scope="module")
def town(town_path):
    return LocationMap(MapExpansion(town_path))


def _random_patches(location_map: LocationMap, n: int, seed: int) -> list[LocalPatch]:
    """Patches of the three map kinds and a few larger than a grid cell, anywhere on the map, any heading."""
    polygons = np.concatenate([layer.geometries for layer in location_map._boundary_sources])
    x0, y0, x1, y1 = shapely.total_bounds(polygons)
    rng = np.random.default_rng(seed)
    ranges = [(MAP_PATCH_X_M, MAP_PATCH_Y_M), (VAD_MAP_PATCH_X_M, VAD_MAP_PATCH_Y_M),
              (BEVPLANNER_MAP_PATCH_X_M, BEVPLANNER_MAP_PATCH_Y_M), ((-70.0, 90.0), (-60.0, 55.0))]
    return [LocalPatch((float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))), float(rng.uniform(-np.pi, np.pi)),
                       *ranges[i % len(ranges)]) for i in range(n)]


# ---------------------------------------------------------------------------------------- the per-patch rule

def _line_parts(geometry) -> list:
    if geometry.is_empty:
        return []
    if geometry.geom_type == "LineString":
        return [geometry]
    if geometry.geom_type in ("MultiLineString", "GeometryCollection"):
        return [line for part in shapely.get_parts(geometry) for line in _line_parts(part)]
    return []


def _ring_lines(union, clip_box) -> list:
    polygons = [p for p in shapely.get_parts(union) if p.geom_type == "Polygon" and not p.is_empty]
    rings = ([shapely.reverse(p.exterior) if p.exterior.is_ccw else p.exterior for p in polygons]
             + [r if r.is_ccw else shapely.reverse(r) for p in polygons for r in p.interiors])
    out = []
    for ring in rings:
        lines = _line_parts(shapely.intersection(ring, clip_box))
        if len(lines) > 1:
            lines = _line_parts(shapely.line_merge(shapely.MultiLineString(lines)))
        out += lines
    return out


def _per_patch_vectors(location_map: LocationMap, patch: LocalPatch) -> list[tuple[int, np.ndarray]]:
    """VAD's rule on one patch as written: every element clipped to the patch (global frame), crossings and
    boundaries the union of the clipped pieces, rotated into the patch's frame, rings cut by the grown / shrunk box."""
    area = patch.global_polygon()

    def clipped(layer):
        index = np.sort(layer.tree.query(area, predicate="intersects"))
        pieces = shapely.intersection(layer.geometries[index], area)
        return pieces[~shapely.is_empty(pieces)]

    def union(pieces):
        return shapely.unary_union([p for g in pieces for p in shapely.get_parts(g)
                                    if p.geom_type == "Polygon" and not p.is_empty])

    out = []
    for layer in location_map._dividers:
        for geometry in shapely.transform(clipped(layer), patch.to_local):
            out += [(DIVIDER, shapely.get_coordinates(line)) for line in _line_parts(geometry)]
    crossings = shapely.transform(union(clipped(location_map._crossings)), patch.to_local)
    out += [(PED_CROSSING, shapely.get_coordinates(line))
            for line in _ring_lines(crossings, patch.box(+RING_MARGIN_M))]
    roads = shapely.unary_union([union(clipped(layer)) for layer in location_map._boundary_sources])
    out += [(BOUNDARY, shapely.get_coordinates(line))
            for line in _ring_lines(shapely.transform(roads, patch.to_local), patch.box(-RING_MARGIN_M))]
    return out


def _canonical(points: np.ndarray) -> np.ndarray:
    """A closed ring from its lexicographically smallest vertex (same direction); an open line as it is."""
    if len(points) > 2 and np.array_equal(points[0], points[-1]):
        ring = points[:-1]
        key = np.round(ring, 6)
        start = min(range(len(ring)), key=lambda i: (key[i, 0], key[i, 1]))
        ring = np.roll(ring, -start, axis=0)
        return np.vstack([ring, ring[:1]])
    return points


def _assert_same_polylines(ours: list[np.ndarray], theirs: list[np.ndarray]) -> None:
    assert len(ours) == len(theirs)
    left = [_canonical(p) for p in theirs]
    for p in (_canonical(q) for q in ours):
        match = [i for i, q in enumerate(left) if q.shape == p.shape and np.abs(q - p).max() <= TOL_M]
        assert match, f"no counterpart for a polyline of {len(p)} vertices starting at {p[0]}"
        left.pop(match[0])


# ---------------------------------------------------------------------------------------------------- tests

def test_vectors_equal_the_per_patch_rule(town):
    patches = _random_patches(town, 160, seed=0)
    assert max(np.ptp(shapely.get_coordinates(p.global_polygon()), axis=0).max() for p in patches) > BOUNDARY_CELL_M
    counts = np.zeros(3, dtype=int)
    for patch, ours in zip(patches, town.vectors_many(patches)):
        theirs = _per_patch_vectors(town, patch)
        for cls in (DIVIDER, PED_CROSSING):              # clipped per patch: the same arrays, in the same order
            a, b = [p for c, p in ours if c == cls], [p for c, p in theirs if c == cls]
            assert len(a) == len(b) and all(np.array_equal(p, q) for p, q in zip(a, b))
        _assert_same_polylines([p for c, p in ours if c == BOUNDARY], [p for c, p in theirs if c == BOUNDARY])
        counts += np.bincount([c for c, _ in ours], minlength=3)
    assert (counts > 50).all(), counts                   # the patches do meet every class


def test_scene_map_columns_equal_map_columns_in_any_order(town_path):
    rng = np.random.default_rng(1)
    poses = [pose_matrix_2d(float(x), float(y), float(a))
             for x, y, a in zip(rng.uniform(0, 650, 30), rng.uniform(0, 650, 30), rng.uniform(-np.pi, np.pi, 30))]
    lidar2ego = pose_matrix_2d(0.9, 0.1, -np.pi / 2)
    together = LocationMap(MapExpansion(town_path)).scene_map_columns(poses, [lidar2ego] * len(poses))
    fresh = LocationMap(MapExpansion(town_path))         # other unions built first: the values do not depend on it
    one_by_one = [fresh.map_columns(p, lidar2ego) for p in poses[::-1]][::-1]
    assert together == one_by_one
    assert any(len(row["map_class"]) for row in together)


def test_route_scene_columns_equal_columns_per_keyframe(town_path):
    route_map = LocationMap(MapExpansion(town_path)).route
    lane = next(i for i, successors in enumerate(route_map._outgoing) if successors)
    path = np.concatenate([route_map._lanes[lane].centreline, route_map._lanes[route_map._outgoing[lane][0]].centreline])
    poses = [pose_matrix_2d(x, y, yaw) for x, y, yaw in path[::4]]
    poses.append(pose_matrix_2d(-500.0, -500.0, 0.0))      # off the map: no route, nothing to clip
    together = route_map.scene_columns(poses)
    assert together == [route_map.columns(poses, k) for k in range(len(poses))]
    assert len(together[0]["pdms_route_m"]) > 100 and together[-1]["pdms_route_m"] == []


def test_interpolate_points_is_shapely_line_interpolate_point_bit_for_bit():
    rng = np.random.default_rng(2)
    for _ in range(300):
        steps = rng.normal(0.0, 1.0, (int(rng.integers(2, 200)), 2)) * rng.choice([0.01, 1.0, 5.0])
        steps[rng.random(len(steps)) < 0.05] = 0.0                  # repeated points: zero-length segments
        points = np.cumsum(steps, axis=0) + rng.uniform(-3000.0, 3000.0, 2)
        line = shapely.LineString(points)
        s = np.concatenate([rng.uniform(-line.length, 1.2 * line.length, 50), [0.0, line.length, 1e-300],
                            np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        expected = shapely.get_coordinates(shapely.line_interpolate_point(line, s))
        np.testing.assert_array_equal(interpolate_points(points, s), expected)


def test_to_local_each_is_one_transform_per_geometry_bit_for_bit():
    rng = np.random.default_rng(3)
    patches = [LocalPatch((float(x), float(y)), float(a), (-30.0, 30.0), (-15.0, 15.0))
               for x, y, a in rng.uniform(-900.0, 900.0, (5, 3))]
    geometries, owner = [], []
    for i in range(len(patches)):
        for _ in range(int(rng.integers(0, 6))):
            c = rng.uniform(-1000.0, 1000.0, 2)
            geometries.append(rng.choice([shapely.Point(*c), shapely.LineString([c, c + rng.normal(0, 9, 2)]),
                                          shapely.box(*c, *(c + 4.0)), shapely.Polygon(),
                                          shapely.MultiPoint([c, c + 1.0])]))
            owner.append(i)
    ours = to_local_each(np.array(geometries, dtype=object), np.array(owner), patches)
    for g, i, mine in zip(geometries, owner, ours):
        assert shapely.equals_identical(mine, shapely.transform(g, patches[i].to_local))


def test_global_polygons_are_global_polygon():
    rng = np.random.default_rng(4)
    patches = [LocalPatch((float(x), float(y)), float(a), (-35.0, 36.0), (-20.0, 20.0))
               for x, y, a in rng.uniform(-900.0, 900.0, (20, 3))]
    assert all(shapely.equals_identical(a, p.global_polygon()) for a, p in zip(global_polygons(patches), patches))


def test_a_lane_strictly_inside_a_patch_is_clipped_as_by_any_area_that_holds_it(town):
    """``RouteMap._clipped_lanes`` reuses one clipping of a lane for every patch that holds it strictly inside
    (GEOS's overlay rebuilds such a polygon from its own edges only): the WKB must be that of clipping it to the
    patch itself, rotated patches of every size included."""
    route_map = town.route
    rng = np.random.default_rng(5)
    x0, y0, x1, y1 = shapely.total_bounds(route_map._lane_polygons)
    patches = [LocalPatch((float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))), float(rng.uniform(-np.pi, np.pi)),
                          (-30.0, 90.0), (-60.0, 60.0)) for _ in range(40)]
    areas = global_polygons(patches)
    inside = 0
    for j, (wkb, _, lanes) in enumerate(route_map._clipped_lanes(areas, patches)):
        clipped = shapely.intersection(route_map._lane_polygons[lanes], areas[j])
        local = shapely.simplify(shapely.transform(clipped, patches[j].to_local), 0.02, preserve_topology=True)
        assert wkb == list(shapely.to_wkb(local))
        inside += int(shapely.contains_properly(areas[j], route_map._lane_polygons[lanes]).sum())
    assert inside > 100
