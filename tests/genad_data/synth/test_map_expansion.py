"""Map-expansion output: structure, and loading / queries under the official devkit."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import shapely

from genad_data.synth.arcline import discretize_like_devkit
from genad_data.synth.map_expansion import (DICT_LAYERS, LIST_LAYERS, empty_map_expansion, town_to_map_expansion,
                                            write_map_expansion, write_semantic_prior_png)
from genad_data.synth.town import build_town

LOCATION = "boston-seaport"


@pytest.fixture(scope="module")
def town():
    return build_town(LOCATION, 1)


@pytest.fixture(scope="module")
def map_dict(town):
    return town_to_map_expansion(town)


def test_layers_and_references(map_dict):
    assert map_dict["version"] == "1.3"
    for name in LIST_LAYERS:
        assert isinstance(map_dict[name], list) and map_dict[name], name
    nodes = {n["token"] for n in map_dict["node"]}
    lines = {l["token"] for l in map_dict["line"]}
    polys = {p["token"] for p in map_dict["polygon"]}
    for p in map_dict["polygon"]:
        assert set(p["exterior_node_tokens"]) <= nodes
    for name in ("road_segment", "road_block", "lane", "ped_crossing", "walkway", "stop_line", "carpark_area", "lane_connector"):
        assert all(r["polygon_token"] in polys for r in map_dict[name]), name
    for name in ("road_divider", "lane_divider", "traffic_light"):
        assert all(r["line_token"] in lines for r in map_dict[name]), name
    tokens = [r["token"] for name in LIST_LAYERS for r in map_dict[name]]
    assert len(tokens) == len(set(tokens))
    assert {s["stop_line_type"] for s in map_dict["stop_line"]} <= {"PED_CROSSING", "TRAFFIC_LIGHT"}


def test_empty_and_writers(tmp_path, town):
    empty = empty_map_expansion((100.0, 200.0))
    assert all(empty[k] == [] for k in LIST_LAYERS) and all(empty[k] == {} for k in DICT_LAYERS)
    write_map_expansion(tmp_path / "e.json", empty)
    assert json.loads((tmp_path / "e.json").read_text()) == empty
    write_semantic_prior_png(tmp_path / "p.png", town, px_per_m=2)
    img = cv2.imread(str(tmp_path / "p.png"), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (int(np.ceil(town.canvas_edge_m[1] * 2)), int(np.ceil(town.canvas_edge_m[0] * 2)))
    lane = next(l for l in town.lanes.values() if not l.is_connector)
    x, y, _ = lane.path.poses_at(np.array([lane.path.length_m / 2]))[0]
    assert img[int(img.shape[0] - y * 2), int(x * 2)] > 0
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.devkit
def test_devkit_loads_and_queries(tmp_path, devkit, town, map_dict):
    write_map_expansion(tmp_path / "maps" / "expansion" / f"{LOCATION}.json", map_dict)
    road_lanes = [t for t, l in town.lanes.items() if not l.is_connector][::7]
    connectors = [t for t, l in town.lanes.items() if l.is_connector and l.turn != "straight"][::9]
    probes = {t: town.lanes[t].path.poses_at(np.array([town.lanes[t].path.length_m / 2]))[0].tolist()
              for t in road_lanes + connectors}
    median_seg = [r["token"] for r, road in zip(map_dict["road_segment"], town.roads) if road.median is not None]
    code = """
from nuscenes.map_expansion.map_api import NuScenesMap
m = NuScenesMap(dataroot=ARGS['root'], map_name=ARGS['loc'])
out = {'patch': {}, 'on_point': {}, 'closest': {}, 'disc': {}, 'arc': {}}
for tok, (x, y, yaw) in ARGS['probes'].items():
    rec = m.get_records_in_patch((x - 40, y - 40, x + 40, y + 40), ['lane', 'ped_crossing', 'road_divider', 'lane_divider', 'lane_connector'])
    out['patch'][tok] = {k: len(v) for k, v in rec.items()} | {'has_self': tok in rec['lane'] + rec['lane_connector']}
    out['on_point'][tok] = m.layers_on_point(x, y, ['lane'])['lane']
    out['closest'][tok] = m.get_closest_lane(x, y, radius=2)
    out['disc'][tok] = m.discretize_lanes([tok], 0.5)[tok]
    out['arc'][tok] = len(m.get_arcline_path(tok))
out['holes'] = [len(m.extract_polygon(m.get('road_segment', t)['polygon_token']).interiors) for t in ARGS['median_seg']]
RESULT = out
"""
    res = devkit(code, root=str(tmp_path), loc=LOCATION, probes=probes, median_seg=median_seg)
    lanes_in_patch = 0
    for tok in probes:
        assert res["patch"][tok]["has_self"]
        lanes_in_patch += res["patch"][tok]["lane"]
        closest = res["closest"][tok]
        if tok in road_lanes:
            assert closest == tok
        else:  # crossing connectors (e.g. opposite left turns) may tie at the probe point
            probe = shapely.Point(probes[tok][:2])
            assert shapely.LineString(town.lanes[closest].path.polyline(0.1)[:, :2]).distance(probe) < 0.3
        assert res["arc"][tok] >= 1
        ours = discretize_like_devkit(map_dict["arcline_path_3"][tok], 0.5)
        theirs = np.array(res["disc"][tok])
        np.testing.assert_allclose(theirs[:, :2], ours[:, :2], atol=1e-3)
        curve = shapely.LineString(town.lanes[tok].path.polyline(0.05)[:, :2])
        assert shapely.distance(shapely.points(theirs[:, :2]), curve).max() < 1e-3
    for tok in road_lanes:
        assert res["on_point"][tok] == tok
    assert sum(res["patch"][t]["ped_crossing"] > 0 for t in probes) > len(probes) / 2
    assert all(res["patch"][t]["road_divider"] > 0 for t in probes)
    assert any(res["patch"][t]["lane_divider"] > 0 for t in probes)
    assert median_seg and all(h == 1 for h in res["holes"])
