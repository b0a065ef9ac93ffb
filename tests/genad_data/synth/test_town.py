"""The procedural town: determinism, connectivity, topology and geometry."""
from __future__ import annotations


import numpy as np
import pytest
import shapely

from genad_data.synth.town import build_town


@pytest.fixture(scope="module", params=[0, 7])
def town(request):
    return build_town("boston-seaport", request.param)


def test_deterministic():
    a = build_town("singapore-onenorth", 3)
    b = build_town("singapore-onenorth", 3)
    assert list(a.lanes) == list(b.lanes)
    for t in a.lanes:
        assert a.lanes[t] == b.lanes[t]
    assert [bl.polygon.wkb for bl in a.blocks] == [bl.polygon.wkb for bl in b.blocks]
    assert len(a.buildings) == len(b.buildings)
    assert list(build_town("singapore-onenorth", 4).lanes) != list(a.lanes)


def test_tokens_unique_hex(town):
    tokens = list(town.lanes)
    assert len(set(tokens)) == len(tokens)
    assert all(len(t) == 32 and int(t, 16) >= 0 for t in tokens)


def test_size(town):
    w, h = town.canvas_edge_m
    assert 550 < w < 800 and 550 < h < 800


def test_connectivity_symmetric_and_poses_match(town):
    lanes = town.lanes
    for tok, lane in lanes.items():
        for o in lane.outgoing:
            assert tok in lanes[o].incoming
            np.testing.assert_allclose(lane.path.end_pose[:2], lanes[o].path.start_pose[:2], atol=1e-6)
            dyaw = (lane.path.end_pose[2] - lanes[o].path.start_pose[2] + np.pi) % (2 * np.pi) - np.pi
            assert abs(dyaw) < 1e-6
        for i in lane.incoming:
            assert tok in lanes[i].outgoing
        if lane.is_connector:
            assert len(lane.incoming) == 1 and len(lane.outgoing) == 1
        if lane.ends_at_intersection:
            assert lane.outgoing and lane.stop_s_m is not None and 0 < lane.stop_s_m < lane.path.length_m


def test_topology(town):
    arms = {i.num_arms for i in town.intersections}
    assert {3, 4} <= arms
    assert sum(r.curved for r in town.roads) >= 3
    turns = {l.turn for l in town.lanes.values() if l.is_connector}
    assert turns == {"left", "right", "straight"}
    assert any(r.median is not None for r in town.roads)
    assert {b.kind for b in town.blocks} >= {"building", "carpark", "construction"}
    assert any(r.end_intersection is None for r in town.roads)  # dead ends at the canvas edge


def test_crossings_on_lanes(town):
    crossed = set()
    for lane in town.lanes.values():
        for ci, s0, s1 in lane.crossings:
            assert 0 <= s0 < s1 <= lane.path.length_m + 1e-6
            mid = lane.path.poses_at(np.array([(s0 + s1) / 2]))[0]
            assert town.crosswalks[ci].polygon.buffer(1e-6).contains(shapely.Point(mid[:2]))
            crossed.add(ci)
        if lane.ends_at_intersection:
            assert lane.crossings and lane.crossings[-1][1] > lane.stop_s_m
    assert crossed == set(range(len(town.crosswalks)))


def test_sidewalks_and_blocks_off_road(town):
    road = shapely.union_all([r.polygon for r in town.roads] + [i.polygon for i in town.intersections])
    for s in town.sidewalks:
        assert s.intersection(road).area < 1e-3
    for b in town.blocks:
        assert b.polygon.intersection(road).area < 1e-3
    for building in town.buildings:
        assert building.footprint.distance(road) > 4.5 + 1.0 - 1e-6
    sidewalk = shapely.union_all(town.sidewalks)
    on_walk = [e for e in town.ped_edges if e.crosswalk is None]
    pts = np.concatenate([e.polyline for e in on_walk])
    assert sidewalk.buffer(1e-3).contains(shapely.MultiPoint(pts))


def test_ped_network(town):
    n = len(town.ped_nodes)
    cross = [e for e in town.ped_edges if e.crosswalk is not None]
    assert len(cross) == len(town.crosswalks)
    degree = np.zeros(n, int)
    for e in town.ped_edges:
        assert 0 <= e.a < n and 0 <= e.b < n
        np.testing.assert_allclose(e.polyline[0], town.ped_nodes[e.a], atol=1e-3)
        np.testing.assert_allclose(e.polyline[-1], town.ped_nodes[e.b], atol=1e-3)
        degree[e.a] += 1
        degree[e.b] += 1
    # every crosswalk end joins the sidewalk network
    for e in cross:
        assert degree[e.a] >= 2 and degree[e.b] >= 2
