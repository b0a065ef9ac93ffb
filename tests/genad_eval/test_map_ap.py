"""Vectorised-map AP on hand-built samples, expected values worked out by hand.

Unless a test says otherwise the LiDAR calibration is the identity, so ego = LiDAR = evaluation frame. The
ground truth is what the shards store on VAD's patch (``map_lidar_*``); the cut rules of the converter and the
training targets are tested in tests/genad_data (test_map_cut, convert/test_vector_map).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from genad_data.classes import MAP_CLASSES
from genad_data.convert.vector_map import resample_polyline
from genad_eval import map_ap
from genad_eval.map_ap import VAD, chamfer_distance, chamfer_matrix, evaluate_map, evaluate_map_detailed, gt_map
from genad_eval.predictions import MapPredictions
from tests.genad_eval.test_motion import lidar2ego, sample_gt


def map_predictions(*items) -> MapPredictions:
    """Predicted map elements from (class name, score, points (P, 2)) tuples."""
    return MapPredictions(label=np.array([MAP_CLASSES.index(c) for c, _, _ in items], dtype=np.int64),
                          score=np.array([s for _, s, _ in items], dtype=np.float64),
                          points=tuple(np.asarray(p, dtype=np.float64) for _, _, p in items))


def segment(x0, y0, x1, y1, n=100):
    return resample_polyline(np.array([[x0, y0], [x1, y1]], dtype=np.float64), n)


# ------------------------------------------------------------------------------------------------ Chamfer, gate

def test_chamfer_of_parallel_segments_1_m_apart_is_1():
    a, b = segment(0, 0, 10, 0), segment(0, 1, 10, 1)
    # every point's nearest neighbour is straight across (same x samples): both means are 1
    assert chamfer_distance(a, b) == pytest.approx(1.0, abs=1e-12)
    assert chamfer_matrix([a], [b])[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert chamfer_matrix([a], [b], cutoff=1.5)[0, 0] == pytest.approx(1.0, abs=1e-12)


def test_buffer_gate_far_pairs_get_cd_100():
    a = segment(0, 0, 10, 0)
    far = segment(0, 5, 10, 5)            # 5 m apart: the 2 m buffers leave a 1 m gap
    near = segment(0, 3.9, 10, 3.9)       # 3.9 m: the buffers overlap by 0.1 m
    m = chamfer_matrix([a], [far, near])
    assert m[0, 0] == 100.0 and m[0, 1] == pytest.approx(3.9)
    # collinear, end to end with a 0.5 m gap: CD = ½ (1.0 + 1.0) = 1.0 (mean distance 1.5 − x over x ∈ [0, 1] and
    # g − 1 over g ∈ [1.5, 2.5]), but the flat caps keep the buffers apart → 100 (Q11)
    p, g = segment(0, 0, 1, 0), segment(1.5, 0, 2.5, 0)
    assert chamfer_distance(p, g) == pytest.approx(1.0)
    assert chamfer_matrix([p], [g])[0, 0] == 100.0
    assert np.isinf(chamfer_matrix([p], [g], cutoff=1.5)[0, 0])   # the fast path: not a match below the cutoff
    # a zero-length prediction has an empty buffer and never matches (Q11)
    dot = np.repeat([[5.0, 0.0]], 100, axis=0)
    assert chamfer_matrix([dot], [a])[0, 0] == 100.0
    assert np.isinf(chamfer_matrix([dot], [a], cutoff=1.5)[0, 0])
    assert map_ap.buffers_intersect(a, near) and not map_ap.buffers_intersect(a, far)


def _tricky_lines(rng, n):
    """Polylines in the configurations where pruning and gating could go wrong."""
    lines = []
    wave = np.c_[np.linspace(-10, 10, 20), 2 * np.sin(np.linspace(0, 3, 20))]
    base = [segment(-10, 0, 10, 0), resample_polyline(wave, 100),
            resample_polyline(np.array([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], float), 100),          # closed ring
            resample_polyline(np.array([[0, 0], [5, 0], [0, 0.5]], float), 100)]                       # hairpin
    for _ in range(n):
        kind = rng.integers(6)
        b = base[rng.integers(len(base))]
        angle = rng.uniform(-0.5, 0.5)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        shift = rng.uniform(-3, 3, 2)
        if kind == 0:      # a noisy copy
            line = b + rng.normal(scale=rng.uniform(0.01, 1.0), size=b.shape)
        elif kind == 1:    # offset sideways by 3.5–4.5 m (the gate's edge)
            line = b + np.array([0, rng.uniform(3.5, 4.5)])
        elif kind == 2:    # a short piece
            i = rng.integers(0, 90)
            line = resample_polyline(b[i:i + rng.integers(2, 10)], 100)
        elif kind == 3:    # collinear, shifted along
            line = b + np.array([rng.uniform(15, 25), 0])
        elif kind == 4:    # zero length
            line = np.repeat(b[:1], 100, axis=0)
        else:              # rotated and shifted
            line = b @ rot.T + shift
        lines.append(line)
    return lines


def test_fast_chamfer_matrix_agrees_with_the_all_pairs_reference():
    rng = np.random.default_rng(0)
    pred, gt = _tricky_lines(rng, 60), _tricky_lines(rng, 40)
    ref = chamfer_matrix(pred, gt)                        # VAD: every gated pair exact, 100 elsewhere
    fast = chamfer_matrix(pred, gt, cutoff=1.5)
    below = ref <= 1.5
    assert below.sum() > 50 and ((ref > 1.5) & (ref < 100)).sum() > 50   # both kinds of pair occur
    np.testing.assert_allclose(fast[below], ref[below], rtol=0, atol=1e-12)
    assert np.all(np.isinf(fast[~below]))


# ------------------------------------------------------------------------------------------------ AP

def _three_element_sample(l2e=None):
    gt = sample_gt(l2e=l2e, map_elements=[("divider", [(-10, 0), (10, 0)]), ("divider", [(-10, 10), (10, 10)])])
    pred = map_predictions(("divider", 0.9, [(-10, 0.3), (10, 0.3)]),    # GT 1, CD 0.3
                           ("divider", 0.8, [(-10, 0.7), (10, 0.7)]),    # best GT is GT 1 again (CD 0.7): FP
                           ("divider", 0.7, [(-10, 11.2), (10, 11.2)]))  # GT 2, CD 1.2
    return gt, pred


def test_map_ap_of_a_three_element_example_by_hand():
    gt, pred = _three_element_sample()
    ev = evaluate_map_detailed([(gt, pred)], "lidar", VAD)
    m = ev.metrics
    # thr 0.5 and 1.0: TP, FP, FP → recall 0.5, 0.5, 0.5; precision 1, 1/2, 1/3 → AP = 0.5 · 1 = 0.5
    assert m["ap.divider.0.5"] == pytest.approx(0.5) and m["ap.divider.1.0"] == pytest.approx(0.5)
    np.testing.assert_allclose(ev.curves["divider"][0.5].precision, [1, 1 / 2, 1 / 3])
    # thr 1.5: TP, FP, TP → recall 0.5, 0.5, 1; precision 1, 1/2, 2/3; envelope 1, 2/3, 2/3
    #           → AP = 0.5 · 1 + 0.5 · 2/3 = 5/6
    assert m["ap.divider.1.5"] == pytest.approx(5 / 6)
    np.testing.assert_allclose(ev.curves["divider"][1.5].recall, [0.5, 0.5, 1.0])
    np.testing.assert_allclose(ev.curves["divider"][1.5].precision, [1, 1 / 2, 2 / 3])
    assert m["ap.divider.mean"] == pytest.approx((0.5 + 0.5 + 5 / 6) / 3)          # 0.6111
    # no crossing or boundary GT: AP 0, and the reported mAP still averages the three classes (Q11)
    assert m["ap.ped_crossing.mean"] == 0.0 and m["ap.boundary.mean"] == 0.0
    assert m["map.0.5"] == pytest.approx(0.5 / 3) and m["map.1.5"] == pytest.approx(5 / 18)
    assert m["map.mean"] == pytest.approx((0.5 + 0.5 + 5 / 6) / 9)                 # 0.2037
    assert set(m) == {f"ap.{c}.{t}" for c in MAP_CLASSES for t in ("0.5", "1.0", "1.5", "mean")} | \
        {"map.0.5", "map.1.0", "map.1.5", "map.mean"}
    assert ev.num_gt == {"divider": 2, "ped_crossing": 0, "boundary": 0}
    assert ev.num_pred == {"divider": 3, "ped_crossing": 0, "boundary": 0}


def test_the_dataset_sort_mixes_samples_by_score():
    # sample a: one GT, an FP at 0.9 (far away) and the TP at 0.5; sample b: one GT, a TP at 0.7
    # dataset order 0.9 FP, 0.7 TP, 0.5 TP → precision 0, 1/2, 2/3 at recall 0, 1/2, 1 → AP = 0.5 · 2/3 + 0.5 · 2/3
    gt_a = sample_gt("a", map_elements=[("boundary", [(-10, 0), (10, 0)])])
    gt_b = sample_gt("b", map_elements=[("boundary", [(-10, 0), (10, 0)])])
    pa = map_predictions(("boundary", 0.9, [(-10, 20), (10, 20)]), ("boundary", 0.5, [(-10, 0), (10, 0)]))
    pb = map_predictions(("boundary", 0.7, [(-10, 0.1), (10, 0.1)]))
    m = evaluate_map([(gt_a, pa), (gt_b, pb)], "lidar", VAD)
    assert m["ap.boundary.0.5"] == pytest.approx(2 / 3)


def test_top_k_and_short_predictions():
    gt = sample_gt(map_elements=[("divider", [(-10, 0), (10, 0)])])
    junk = [("divider", 0.5 + i / 1000, [(-10, 25), (10, 25)]) for i in range(55)]     # 55 far-away FPs
    pred = map_predictions(("divider", 0.1, [(-10, 0), (10, 0)]),      # the TP, but 56th by score: cut by top-50
                           ("divider", 0.99, [(3, 3)]), *junk)          # one point: dropped, not an FP
    ev = evaluate_map_detailed([(gt, pred)], "lidar", VAD)
    assert ev.num_pred["divider"] == 49 and ev.metrics["ap.divider.mean"] == 0.0
    ev_all = evaluate_map_detailed([(gt, pred)], "lidar", map_ap.MapSettings(top_k=None))
    assert ev_all.num_pred["divider"] == 56
    assert ev_all.metrics["ap.divider.0.5"] == pytest.approx(1 / 56)          # the TP comes last


def test_ego_frame_gt_is_the_lidar_patch_moved_on_the_ground_plane():
    """The stored VAD-patch polylines (lidar ground-plane frame) in the ego frame: through the global map frame,
    with each pose's (x, y) and the devkit's yaw (image of the x axis), computed here by hand."""
    from genad_data.frames import euler_to_quaternion, transform_matrix

    ego2global = transform_matrix([100.0, 50.0, 3.0], euler_to_quaternion(0.7, 0.03, -0.02))   # a sloped road
    l2e = transform_matrix([0.94, 0.0, 1.84], euler_to_quaternion(np.radians(-89.88), 0.009, 0.011))
    line = np.array([(-1.0, -20.0), (-1.0, 20.0), (4.0, 25.0)])
    gt = replace(sample_gt(l2e=l2e, map_elements=[("divider", line)]), ego2global=ego2global)

    def ground(m):     # (x, y, yaw) of a pose on the map plane
        return m[0, 3], m[1, 3], np.arctan2(m[1, 0], m[0, 0])

    lx, ly, lyaw = ground(ego2global @ l2e)
    ex, ey, eyaw = ground(ego2global)
    rot = lambda a: np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    expected = (line @ rot(lyaw).T + [lx, ly] - [ex, ey]) @ rot(-eyaw).T
    (c, got), = map_ap.gt_map(gt, "ego")
    assert c == 0
    np.testing.assert_allclose(got, expected, atol=1e-9)
    (_, as_stored), = map_ap.gt_map(gt, "lidar")
    np.testing.assert_array_equal(as_stored, line)
    # a planar rigid motion: the Chamfer distance of any two polylines is the same in both frames
    other = line + [0.3, -0.2]
    moved = [p for _, p in map_ap.gt_map(replace(gt, map_lidar_points=(other,)), "ego")][0]
    assert chamfer_distance(resample_polyline(got, 100), resample_polyline(moved, 100)) == pytest.approx(
        chamfer_distance(resample_polyline(line, 100), resample_polyline(other, 100)), abs=1e-9)


def _random_map(rng, token, l2e):
    elements = []
    for k in range(6):     # dividers, some leaving the patch
        y = rng.uniform(-14, 14)
        x0, x1 = rng.uniform(-40, -5), rng.uniform(5, 40)
        elements.append(("divider", np.c_[np.linspace(x0, x1, 8), y + 0.05 * np.linspace(x0, x1, 8)]))
    for k in range(2):     # crossings (clockwise rectangles)
        cx, cy = rng.uniform(-25, 25), rng.uniform(-10, 10)
        elements.append(("ped_crossing", [(cx, cy), (cx, cy + 4), (cx + 6, cy + 4), (cx + 6, cy), (cx, cy)]))
    elements.append(("boundary", [(-40, -12), (-40, 12), (40, 12), (40, -12), (-40, -12)]))
    elements.append(("boundary", np.c_[np.linspace(-20, 20, 30), -8 + 2 * np.sin(np.linspace(-20, 20, 30) / 5)]))
    return sample_gt(token, l2e=l2e, map_elements=elements)


@pytest.mark.parametrize("frame", ["ego", "lidar"])
def test_oracle_predictions_score_ap_1(frame):
    rng = np.random.default_rng(5)
    l2e = lidar2ego(-89.88, (0.94, 0.0, 1.84))
    samples = []
    for i in range(4):
        gt = _random_map(rng, f"s{i}", l2e)
        cut = gt_map(gt, frame)
        pred = map_predictions(*[(MAP_CLASSES[c], float(rng.uniform()), line) for c, line in cut])
        samples.append((gt, pred))
    m = evaluate_map(samples, frame, VAD)
    assert all(v == pytest.approx(1.0) for v in m.values()), m


def test_fast_scoring_matches_a_plain_reference_implementation():
    """The whole pipeline against a direct implementation of the rules on VAD's all-pairs matrix."""
    rng = np.random.default_rng(11)
    samples = []
    for i in range(6):
        gt = _random_map(rng, f"s{i}", None)
        items = []
        for c, line in gt_map(gt, "lidar"):
            for _ in range(rng.integers(0, 3)):           # duplicates compete for the same GT
                noisy = resample_polyline(line, 20) + rng.normal(scale=rng.uniform(0.05, 1.5), size=(20, 2))
                items.append((MAP_CLASSES[c], float(rng.uniform()), noisy))
        for _ in range(10):
            c = MAP_CLASSES[rng.integers(3)]
            start = rng.uniform(-15, 15, 2)
            items.append((c, float(rng.uniform()), start + np.linspace(0, rng.uniform(1, 20), 20)[:, None]
                          * rng.normal(size=2)))
        samples.append((gt, map_predictions(*items)))

    scores = {c: [] for c in range(3)}
    tps = {c: [] for c in range(3)}
    num_gt = {c: 0 for c in range(3)}
    for gt, pred in samples:
        gts = [(c, resample_polyline(line, 100)) for c, line in gt_map(gt, "lidar")]
        order = np.argsort(-pred.score, kind="stable")[:50]
        for c in range(3):
            g = [line for k, line in gts if k == c]
            num_gt[c] += len(g)
            idx = [i for i in order if pred.label[i] == c]
            p = [resample_polyline(pred.points[i], 100) for i in idx]
            cd = chamfer_matrix(p, g) if g else np.zeros((len(p), 0))
            tp = np.zeros((3, len(p)), dtype=bool)
            for t, thr in enumerate((0.5, 1.0, 1.5)):
                covered = set()
                for k in range(len(p)):
                    if not g:
                        break
                    j = int(np.argmin(cd[k]))
                    if cd[k, j] <= thr and j not in covered:
                        covered.add(j)
                        tp[t, k] = True
            scores[c].append(pred.score[idx])
            tps[c].append(tp)
    ev = evaluate_map_detailed(samples, "lidar", VAD)
    for c, name in enumerate(MAP_CLASSES):
        s, tp = np.concatenate(scores[c]), np.concatenate(tps[c], axis=1)
        order = np.argsort(-s, kind="stable")
        for t, thr in enumerate((0.5, 1.0, 1.5)):
            ctp = np.cumsum(tp[t, order])
            np.testing.assert_allclose(ev.curves[name][thr].recall, ctp / num_gt[c])
            np.testing.assert_allclose(ev.curves[name][thr].precision, ctp / np.arange(1, len(s) + 1))
    assert 0.0 < ev.metrics["map.mean"] < 1.0


def test_workers_give_the_serial_result(monkeypatch):
    monkeypatch.setattr(map_ap, "_SAMPLE_BATCH", 2)
    rng = np.random.default_rng(2)
    samples = []
    for i in range(5):
        gt = _random_map(rng, f"s{i}", None)
        pred = map_predictions(*[(MAP_CLASSES[c], float(rng.uniform()), p + rng.normal(scale=0.5, size=p.shape))
                                 for c, p in gt_map(gt, "lidar")])
        samples.append((gt, pred))
    serial = evaluate_map_detailed(samples, "lidar", VAD)
    parallel = evaluate_map_detailed(samples, "lidar", VAD, workers=2)
    assert serial.metrics == parallel.metrics
    np.testing.assert_array_equal(serial.curves["divider"][1.0].precision, parallel.curves["divider"][1.0].precision)


def test_resample_groups_gives_the_points_of_resampling_each_group_alone():
    """Bit for bit, also for the selected rows only, with rings, repeated points, single points and zero lengths."""
    from genad_data.polylines import resample_polylines

    rng = np.random.default_rng(5)
    for trial in range(120):
        groups = []
        for _ in range(int(rng.integers(1, 9))):
            group = []
            for _ in range(int(rng.integers(0, 7))):
                n_pts = int(rng.choice([1, 2, 3, 7, 20]))
                pts = np.cumsum(rng.normal(0, rng.choice([1e-7, 0.5, 30.0]), (n_pts, 2)), axis=0) + rng.normal(0, 1e3, 2)
                kind = rng.random()
                if kind < 0.15 and n_pts > 2:
                    pts[-1] = pts[0]
                elif kind < 0.3 and n_pts > 1:
                    pts[1] = pts[0]
                elif kind < 0.4:
                    pts[:] = pts[0]
                group.append(pts)
            groups.append(group)
        n = int(rng.choice([2, 20, 100]))
        ref = [resample_polylines(g, n) if g else np.zeros((0, n, 2)) for g in groups]
        ref = np.concatenate(ref)
        got = map_ap.resample_groups(groups, n)
        assert got.shape == ref.shape and np.array_equal(got, ref)
        select = rng.random(len(ref)) < 0.4
        assert np.array_equal(map_ap.resample_groups(groups, n, select), ref[select])
