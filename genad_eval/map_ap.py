"""Vectorised-map average precision with the Chamfer distance (VAD = GenAD = MapTR logic; ``metrics.md`` §4).

**Ground truth.** The shards store every keyframe's map vectorised by VAD's rules on VAD's evaluation patch itself
(``map_lidar_*``; ``genad_data.convert.vector_map``): 30 m × 60 m centred at the LiDAR origin, in the **lidar
ground-plane frame**, VAD's own map frame — origin at the LiDAR's global (x, y), x axis at the LiDAR's yaw
(``quaternion_yaw(lidar2global)``, x right ∈ [−15, 15], y forward ∈ [−30, 30]); the sensor's tilt is never applied,
as in VAD (the map is planar). So:

* ``frame == "lidar"`` (VAD/GenAD output): the GT is the stored polylines as they are — VAD's GT, also at the
  patch edge (a map cut out of a larger patch differs there: unions, ring splits, the 0.2 m margins);
* ``frame == "ego"``: the same physical, LiDAR-centred patch, its polylines moved into the ego frame by the
  planar transform lidar ground-plane → ego ground-plane (``genad_data.frames.lidar_ground2ego_ground``), the
  frame in which the shards' other maps and the ego-frame predictions live. A rigid planar motion leaves every
  Chamfer distance unchanged, so an ego-frame file of the same polylines scores exactly the LiDAR-frame numbers.

**Scoring** (per sample and class, then per class over the dataset):

1. predictions: the ``top_k`` (50) highest-scoring elements of the sample (all classes together, no score
   threshold), those with fewer than ``min_points`` points dropped; every GT polyline, and every prediction when
   ``same_sample_num``, resampled to ``num_points`` (100) points at equal arc length
   (``genad_data.polylines.resample_polylines``);
2. Chamfer distance CD(P, G) = ½ (mean_p min_g ‖p − g‖ + mean_g min_p ‖p − g‖) of the (resampled) point sets,
   computed only if the two polylines' buffers (``buffer_radius_m`` = 2 m, flat caps, mitre joins) intersect;
   otherwise CD = ``no_overlap_cd`` (100);
3. predictions in descending score: each takes the GT of smallest CD among *all* GTs of its class in the sample
   (lowest index on ties; no fall-back to the next best); TP if that CD ≤ threshold and that GT is not covered
   yet (it becomes covered), else FP; without GT, all FP;
4. per class and threshold: all predictions sorted by descending score (stable sort: ties keep sample order;
   VAD's ``argsort`` is unstable), cumulative TP/FP, recall = TP / num_GT, precision = TP / (TP + FP), and the
   VOC-2010 "area" AP (precision envelope integrated over the recall steps); AP = 0 for a class without GT or
   without predictions;
5. ``ap.<class>.<thr>``, ``ap.<class>.mean`` (mean over the thresholds), ``map.<thr>`` (mean over the 3 classes)
   and ``map.mean`` = mean over the classes of ``ap.<class>.mean`` (the reported mAP; classes without GT count
   as 0, Q11).

**Speed.** A sample's TP/FP only depend on which pairs have CD ≤ the largest threshold (1.5 m) and on the exact
CD of those pairs: a prediction whose best pair is above it is an FP at every threshold whichever GT it picks.
So instead of VAD's all-pairs matrix the evaluator computes, over batches of samples at once: the gap of the
pair's vertex bounding boxes (CD ≥ gap; only the polylines of the pairs within 1.5 m are resampled at all, by
``resample_groups``, which gives the points of resampling each sample's polylines together), the gap of the
resampled points' boxes, the exact CD for the pairs left (``map_kernels.nearest``, AVX2 where the CPU has it:
with it a coarse lower bound of CD, which removed ≈ 40 % of these pairs, cost more than it saved, so there is
none), and the buffer gate only for the pairs with CD ≤ 1.5 m — by a sufficient test (an interior vertex of one
polyline, which lies in its own buffer, lies inside the 2 m offset rectangle of a segment of the other, which
lies in the other's buffer; 5 cm margin at the sides and the flat caps) and, where that test does not decide,
by shapely's buffers. ``chamfer_matrix(..., cutoff=None)`` is the plain all-pairs matrix (VAD's), the
reference the tests compare with. ``workers > 1`` scores batches of samples in forked processes. Measured on a
2-core VM, one process, 1000 samples of the val-sized benchmark (50 predicted elements of 20 points kept per
sample): ≈ 2.0 ms per sample against the sparse GT map (10 elements), ≈ 4.6 ms against the nuScenes-dense one
(24 elements), before the AVX2 kernel; with it ≈ 1.6 ms against the dense map (1024 samples of the dense
benchmark, 100 predicted, cProfile off); docs/evaluation.md, Performance.

Presets: ``VAD`` (= ``GENAD`` = MapTR's logic). ``STRICT`` is the same object: the documented artefacts (Q11:
flat-cap gating of collinear pieces, zero-length predictions never matching, argmax-only matching as in VOC)
only decide pairs that are far from a TP at these thresholds or are the standard detection-AP rules, so a
different protocol would cost comparability for nothing. The settings are hashable: a caller scoring several
protocols can evaluate each distinct ``MapSettings`` once.
"""
from __future__ import annotations

import multiprocessing
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import shapely

from genad_data.classes import MAP_CLASSES
from genad_data.frames import lidar_ground2ego_ground
from genad_eval import map_kernels
from genad_eval.ground_truth import SampleGT
from genad_eval.prediction_reader import worker_pool
from genad_eval.predictions import MapPredictions

#: Margin (m) of the sufficient buffer test: GEOS's buffer simplifies its input by 1 % of the radius.
_GATE_MARGIN_M = 0.05
#: Shortest polyline (m) the sufficient buffer test is used for (shorter ones go to shapely).
_GATE_MIN_LENGTH_M = 0.1
#: Pairs per chunk of the exact Chamfer and the gate (the nearest-point kernel makes no (k, N, M) block, so larger
#: chunks only save per-chunk numpy calls; every value is per pair).
_PAIR_CHUNK = 512
#: Samples scored together.
_SAMPLE_BATCH = 128


@dataclass(frozen=True)
class MapSettings:
    """One map-AP protocol (see the module docstring)."""

    thresholds: tuple[float, ...] = (0.5, 1.0, 1.5)   # Chamfer thresholds (m)
    num_points: int = 100                 # resampled points per GT polyline (and prediction, if same_sample_num)
    same_sample_num: bool = True          # resample the predictions too (VAD's eval_use_same_gt_sample_num_flag)
    top_k: int | None = 50                # predictions kept per sample (by score, all classes); None keeps all
    min_points: int = 2                   # predictions with fewer points are dropped
    buffer_radius_m: float = 2.0          # buffer gate: flat caps, mitre joins
    no_overlap_cd: float = 100.0          # CD of a pair whose buffers do not intersect


VAD = MapSettings()
#: GenAD's map evaluation is VAD's (and MapTR's) unchanged.
GENAD = VAD
#: Ours: VAD's rules (module docstring). The same object, so equal settings can share one evaluation.
STRICT = VAD
PRESETS: dict[str, MapSettings] = {"vad": VAD, "genad": GENAD, "strict": STRICT}


@dataclass(frozen=True)
class PRCurve:
    """The precision-recall curve of one class at one threshold (predictions by descending score)."""

    score: np.ndarray        # (n,) descending
    recall: np.ndarray       # (n,)
    precision: np.ndarray    # (n,)
    num_gt: int
    ap: float


@dataclass(frozen=True)
class MapEvaluation:
    """``metrics`` as ``evaluate_map`` returns them, the PR curves ``curves[class][threshold]``, and the counts."""

    metrics: dict[str, float]
    curves: dict[str, dict[float, PRCurve]]
    num_gt: dict[str, int]
    num_pred: dict[str, int]


# ------------------------------------------------------------------------------------------------ ground truth

def _as_points(p) -> np.ndarray:
    """``np.asarray(p, dtype=np.float64).reshape(-1, 2)``, ``p`` itself where it already is such an array (the
    same values without two numpy calls per polyline)."""
    if type(p) is np.ndarray and p.dtype == np.float64 and p.ndim == 2 and p.shape[1] == 2:
        return p
    return np.asarray(p, dtype=np.float64).reshape(-1, 2)


def gt_map(gt: SampleGT, frame: str) -> list[tuple[int, np.ndarray]]:
    """(class id, raw polyline (P, 2)) of every GT map element of the sample on VAD's evaluation patch, in
    ``frame`` (module docstring), in the stored order: dividers, crossings, boundaries. Polylines of fewer than
    2 points (none are stored) are left out."""
    classes = np.asarray(gt.map_lidar_class, dtype=np.int64).reshape(-1)
    lines = [_as_points(p) for p in gt.map_lidar_points]
    if frame == "ego":
        m = lidar_ground2ego_ground(gt.ego2global, gt.lidar2ego)
        rotation, shift = m[:2, :2].T, m[:2, 2]
        lines = [p @ rotation + shift for p in lines]
    elif frame != "lidar":
        raise ValueError(f"unknown frame {frame!r}")
    return [(int(c), p) for c, p in zip(classes, lines) if len(p) >= 2]


# ------------------------------------------------------------------------------------------------ Chamfer

def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """½ (mean over a of the distance to the nearest point of b + the same from b to a); point sets (N, 2)."""
    d = np.linalg.norm(np.asarray(a, float)[:, None, :] - np.asarray(b, float)[None, :, :], axis=2)
    return float(0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean()))


def _buffers(lines: np.ndarray, radius: float) -> np.ndarray:
    return shapely.buffer(shapely.linestrings(lines), radius, cap_style="flat", join_style="mitre")


def buffers_intersect(a: np.ndarray, b: np.ndarray, radius: float = 2.0) -> bool:
    """Whether the buffers (flat caps, mitre joins) of two polylines intersect (VAD's gate)."""
    ba, bb = _buffers(np.asarray(a, float)[None], radius)[0], _buffers(np.asarray(b, float)[None], radius)[0]
    return bool(shapely.intersects(ba, bb))


def _pair_chamfer(p: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact CD of pairs (k, N, 2) × (k, M, 2) and the squared distances (k, N, M)."""
    d2 = map_kernels.squared_distances(p, g)
    return 0.5 * (np.sqrt(d2.min(axis=2)).mean(axis=1) + np.sqrt(d2.min(axis=1)).mean(axis=1)), d2


def _bbox(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners (n, 2) of polylines (n, N, 2): x and y reduced apart (an (n, N, 2) array reduced
    over its middle axis is more than ten times slower; the values are the same)."""
    x, y = lines[..., 0], lines[..., 1]
    return np.stack([x.min(axis=1), y.min(axis=1)], axis=1), np.stack([x.max(axis=1), y.max(axis=1)], axis=1)


def _point_norms(v: np.ndarray) -> np.ndarray:
    """‖v‖ over the last axis of length 2: sqrt(x² + y²), the values of ``np.linalg.norm(v, axis=-1)``
    without its slow reduction over an axis of two."""
    x, y = v[..., 0], v[..., 1]
    return np.sqrt(x * x + y * y)


def _vertices_in_rects(v: np.ndarray, line: np.ndarray, nearest: np.ndarray, radius: float) -> np.ndarray:
    """(k,) whether some vertex v (k, V, 2) lies in the offset rectangle (half-width ``radius``) of one of the two
    segments of ``line`` (k, L, 2) at its nearest vertex ``nearest`` (k, V), with a margin at the sides and the
    flat caps."""
    k, n_v = nearest.shape
    if n_v == 0:
        return np.zeros(k, dtype=bool)
    hit = np.zeros((k, n_v), dtype=bool)
    rows = np.arange(k)[:, None]
    for offset in (-1, 0):
        s = np.clip(nearest + offset, 0, line.shape[1] - 2)
        a, b = line[rows, s], line[rows, s + 1]
        seg, rel = b - a, v - a
        length = np.hypot(seg[..., 0], seg[..., 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            along = (rel[..., 0] * seg[..., 0] + rel[..., 1] * seg[..., 1]) / length
            across = np.abs(seg[..., 0] * rel[..., 1] - seg[..., 1] * rel[..., 0]) / length
        # the flat caps at the two ends need the margin; at an interior vertex the next rectangle or the join
        # continues the buffer
        start = np.where(s == 0, _GATE_MARGIN_M, 0.0)
        end = np.where(s == line.shape[1] - 2, _GATE_MARGIN_M, 0.0)
        hit |= ((length > 0) & (along >= start) & (along <= length - end) & (across <= radius - _GATE_MARGIN_M))
    return hit.any(axis=1)


def _gate(p: np.ndarray, g: np.ndarray, near_g: np.ndarray, near_p: np.ndarray, usable: np.ndarray,
          radius: float) -> np.ndarray:
    """(k,) VAD's buffer gate of pairs (k, N, 2) × (k, M, 2): the sufficient test where ``usable`` (both polylines
    long enough), shapely's buffers where it does not decide."""
    ok = np.zeros(len(p), dtype=bool)
    for step in (8, 1):                      # a sparse pass over the vertices decides most pairs
        for v, line, near in ((g, p, near_p), (p, g, near_g)):
            u = np.flatnonzero(usable & ~ok)
            if len(u):
                ok[u] = _vertices_in_rects(v[u][:, 1:-1:step], line[u], near[u][:, 1:-1:step], radius)
    rest = np.flatnonzero(~ok)
    if len(rest):
        ok[rest] = shapely.intersects(_buffers(p[rest], radius), _buffers(g[rest], radius))
    return ok


def _close_pairs(pred: np.ndarray, gt: np.ndarray, a: np.ndarray, b: np.ndarray, cutoff: float,
                 radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Of the candidate pairs (a, b) of polylines pred (n, N, 2), gt (m, M, 2): those with CD ≤ cutoff whose
    buffers intersect, and their exact CD. The bounds only select the pairs whose exact CD is computed; the
    exact CD and the gate decide, so the result is that of computing every pair."""
    empty = (np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))
    if len(a) == 0:
        return empty
    lo_p, hi_p = _bbox(pred)
    lo_g, hi_g = _bbox(gt)
    gap = np.hypot(*np.maximum(np.maximum(lo_p[a] - hi_g[b], lo_g[b] - hi_p[a]), 0.0).T)
    keep = gap <= cutoff
    a, b = a[keep], b[keep]
    if len(a) == 0:
        return empty
    # from here on only the polylines of the pairs left (row-wise computations: the same values)
    used_p, a = np.unique(a, return_inverse=True)
    used_g, b = np.unique(b, return_inverse=True)
    pred, gt = pred[used_p], gt[used_g]
    long_p = _point_norms(np.diff(pred, axis=1)).sum(axis=1) >= _GATE_MIN_LENGTH_M
    long_g = _point_norms(np.diff(gt, axis=1)).sum(axis=1) >= _GATE_MIN_LENGTH_M
    out_a, out_b, out_cd = [], [], []
    for s in range(0, len(a), _PAIR_CHUNK):
        ca, cb = a[s:s + _PAIR_CHUNK], b[s:s + _PAIR_CHUNK]
        p, g = pred[ca], gt[cb]
        near_g, to_g, near_p, to_p = map_kernels.nearest(p, g)
        cd = 0.5 * (np.sqrt(to_g).mean(axis=1) + np.sqrt(to_p).mean(axis=1))
        close = np.flatnonzero(cd <= cutoff)
        if len(close) == 0:
            continue
        gated = _gate(p[close], g[close], near_g[close], near_p[close], long_p[ca[close]] & long_g[cb[close]],
                      radius)
        close = close[gated]
        out_a.append(ca[close])
        out_b.append(cb[close])
        out_cd.append(cd[close])
    if not out_a:
        return empty
    return used_p[np.concatenate(out_a)], used_g[np.concatenate(out_b)], np.concatenate(out_cd)


def chamfer_matrix(pred: Sequence[np.ndarray], gt: Sequence[np.ndarray], settings: MapSettings = VAD,
                   cutoff: float | None = None) -> np.ndarray:
    """(P, G) Chamfer distances of (already resampled) polylines with the buffer gate.

    ``cutoff=None``: VAD's matrix — the exact CD of every pair whose buffers intersect, ``no_overlap_cd``
    elsewhere. With a cutoff: the exact CD where it is ≤ cutoff and the buffers intersect, ``inf`` elsewhere (the
    fast path the evaluation uses, cutoff = the largest threshold).
    """
    n, m = len(pred), len(gt)
    radius = settings.buffer_radius_m
    if cutoff is None:
        out = np.full((n, m), settings.no_overlap_cd)
        if n == 0 or m == 0:
            return out
        pb = _buffers(np.stack(pred), radius) if len({len(x) for x in pred}) == 1 else \
            np.array([_buffers(np.asarray(x, float)[None], radius)[0] for x in pred])
        gb = _buffers(np.stack(gt), radius) if len({len(x) for x in gt}) == 1 else \
            np.array([_buffers(np.asarray(x, float)[None], radius)[0] for x in gt])
        ip, ig = shapely.STRtree(gb).query(pb, predicate="intersects")
        for i, j in zip(ip, ig):
            out[i, j] = chamfer_distance(pred[i], gt[j])
        return out
    out = np.full((n, m), np.inf)
    if n == 0 or m == 0:
        return out
    gt_lines = np.stack([np.asarray(x, dtype=np.float64) for x in gt])
    for count in sorted({len(x) for x in pred}):
        rows = np.flatnonzero([len(x) == count for x in pred])
        lines = np.stack([np.asarray(pred[r], dtype=np.float64) for r in rows])
        a, b = np.repeat(np.arange(len(rows)), m), np.tile(np.arange(m), len(rows))
        ia, ib, cd = _close_pairs(lines, gt_lines, a, b, cutoff, radius)
        out[rows[ia], ib] = cd
    return out


# ------------------------------------------------------------------------------------------------ resampling

def resample_groups(groups: Sequence[Sequence[np.ndarray]], n: int, select: np.ndarray | None = None) -> np.ndarray:
    """``resample_polylines(group, n)`` of every group, concatenated ((sum of the group sizes, n, 2)), with the
    very same values, bit for bit, but in one pass over all groups (a few dozen numpy calls instead of that
    many per group: a map AP batch resamples 2 × 128 groups). ``select`` (bool, one per polyline of the
    concatenation): only the rows of those polylines, (select.sum(), n, 2) — still those of resampling whole
    groups (every polyline shifts the arc-length axis of the ones after it in its group, so that part is done
    for all of them; the points, most of the work, only for the selected ones).

    ``resample_polylines`` lays a group's polylines on one arc-length axis, each shifted past the previous one,
    so a polyline's points depend (in the last bits) on the polylines before it in its group. Here every group
    keeps its own axis: the running sums are taken along the rows of per-group (or per-polyline) padded arrays,
    which add in the same order as the 1-D sums of ``resample_polylines`` (cumulative sums are sequential;
    its ``bincount`` of the segment lengths too), and the search on the axis is made per group. Tested against
    ``resample_polylines`` for equality (tests/genad_eval/test_map_ap.py).
    """
    lines = [_as_points(p) for group in groups for p in group]
    n_lines = len(lines)
    if n_lines == 0:
        return np.zeros((0, n, 2))
    counts = np.fromiter(map(len, lines), dtype=np.int64, count=n_lines)
    if counts.min() == 0:
        raise ValueError("resample_polyline: empty polyline")
    per_group = np.array([len(g) for g in groups], dtype=np.int64)
    n_groups = len(per_group)
    group_of_line = np.repeat(np.arange(n_groups), per_group)
    pts = np.concatenate(lines)
    total = len(pts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    group_points = np.bincount(group_of_line, weights=counts, minlength=n_groups).astype(np.int64)
    group_first = np.concatenate([[0], np.cumsum(group_points)[:-1]])
    # seg[k]: the segment from point k to k + 1, 0 at every polyline's end (as resample_polylines zeroes the
    # joins between the polylines of a group; the join between groups does not exist there: also 0 here)
    seg = np.zeros(total)
    seg[:-1] = _point_norms(np.diff(pts, axis=0))
    seg[starts[1:] - 1] = 0.0
    line_of_point = np.repeat(np.arange(n_lines), counts)
    group_of_point = group_of_line[line_of_point]
    local = np.arange(total) - group_first[group_of_point]          # the point's index within its group
    # cum: resample_polylines' concatenate([0], cumsum(seg of the group)), one row per group
    rows = np.zeros((n_groups, int(group_points.max()) + 1))
    rows[group_of_point, local + 1] = seg
    cum = np.cumsum(rows, axis=1)[group_of_point, local]
    # lengths: its bincount of the segments, i.e. their sequential sum per polyline (0.0 + s0 + s1 + ...)
    lengths = np.zeros(n_lines)
    for i in range(int(counts.max()) - 1):
        longer = np.flatnonzero(counts - 1 > i)
        lengths[longer] += seg[starts[longer] + i]
    # base: concatenate([0], cumsum(lengths + 1)[:-1]) per group
    index_in_group = np.arange(n_lines) - np.repeat(np.concatenate([[0], np.cumsum(per_group)[:-1]]), per_group)
    shifted = np.zeros((n_groups, int(per_group.max()) + 1))
    shifted[group_of_line, index_in_group + 1] = lengths + 1.0
    base = np.cumsum(shifted, axis=1)[group_of_line, index_in_group]
    axis = cum - cum[starts][line_of_point] + base[line_of_point]
    if select is not None:
        chosen = np.flatnonzero(select)
        base, lengths, starts, counts = base[chosen], lengths[chosen], starts[chosen], counts[chosen]
        per_group = np.bincount(group_of_line[chosen], minlength=n_groups)
        n_lines = len(chosen)
    targets = base[:, None] + np.linspace(0.0, 1.0, n)[None, :] * lengths[:, None]       # (L, n)
    idx = np.empty((n_lines, n), dtype=np.int64)
    first_line = 0
    for g in np.flatnonzero(per_group):
        a, b = group_first[g], group_first[g] + group_points[g]
        last_line = first_line + per_group[g]
        idx[first_line:last_line] = np.searchsorted(axis[a:b], targets[first_line:last_line], side="right") - 1 + a
        first_line = last_line
    return map_kernels.interpolate_at(pts, axis, targets, idx, starts, counts)


# ------------------------------------------------------------------------------------------------ scoring

def _same_sample_pairs(p_sample: np.ndarray, g_sample: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (prediction, GT) index pair of the same sample (both index arrays sorted by sample)."""
    if len(p_sample) == 0 or len(g_sample) == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    samples = np.union1d(p_sample, g_sample)
    p_start = np.searchsorted(p_sample, samples)
    p_count = np.searchsorted(p_sample, samples, side="right") - p_start
    g_start = np.searchsorted(g_sample, samples)
    g_count = np.searchsorted(g_sample, samples, side="right") - g_start
    n_pairs = p_count * g_count
    total = int(n_pairs.sum())
    group = np.repeat(np.arange(len(samples)), n_pairs)
    offset = np.arange(total) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    return p_start[group] + offset // g_count[group], g_start[group] + offset % g_count[group]


def _class_tp(pred: Sequence[np.ndarray | None], gt: Sequence[np.ndarray | None], a: np.ndarray, b: np.ndarray,
              settings: MapSettings) -> np.ndarray:
    """(thresholds, len(pred)) TP flags of one class over a batch (rule 3 of the module docstring), predictions
    in per-sample descending score order, sorted by sample. (a[i], b[i]): the candidate (prediction, GT) pairs,
    among them every pair of the same sample that can have CD ≤ the largest threshold; only their polylines
    are needed (the others may be None)."""
    n_pred = len(pred)
    thresholds = np.asarray(settings.thresholds, dtype=np.float64)
    tp = np.zeros((len(thresholds), n_pred), dtype=bool)
    if n_pred == 0 or len(a) == 0:
        return tp
    used_g = np.unique(b)
    gt_lines = np.stack([gt[j] for j in used_g])
    b_local = np.searchsorted(used_g, b)
    used_p = np.unique(a)
    count_of = np.array([len(pred[i]) for i in used_p])
    found_a, found_b, found_cd = [], [], []
    for count in np.unique(count_of):
        rows = used_p[count_of == count]
        lines = np.stack([pred[r] for r in rows])
        local = np.full(n_pred, -1)
        local[rows] = np.arange(len(rows))
        sel = local[a] >= 0
        ia, ib, cd = _close_pairs(lines, gt_lines, local[a[sel]], b_local[sel], float(thresholds.max()),
                                  settings.buffer_radius_m)
        found_a.append(rows[ia])
        found_b.append(used_g[ib])
        found_cd.append(cd)
    a, b, cd = np.concatenate(found_a), np.concatenate(found_b), np.concatenate(found_cd)
    if len(a) == 0:
        return tp
    # each prediction's best GT: smallest CD, then lowest GT index (argmin's tie rule)
    order = np.lexsort((b, cd, a))
    a, b, cd = a[order], b[order], cd[order]
    first = np.concatenate([[True], a[1:] != a[:-1]])
    a, b, cd = a[first], b[first], cd[first]
    # predictions are in per-sample descending score order, so "first qualifying prediction per GT" is the
    # one with the lowest index
    for t, thr in enumerate(thresholds):
        q = cd <= thr
        _, first_of_gt = np.unique(b[q], return_index=True)
        tp[t, a[q][first_of_gt]] = True
    return tp


def _kept_predictions(pred: MapPredictions | None, settings: MapSettings) -> list[tuple[int, float, np.ndarray]]:
    """(class, score, polyline as predicted) of the scored predictions of a sample, in descending score
    (rule 1; resampled by the caller)."""
    if pred is None or len(pred.score) == 0:
        return []
    score = np.asarray(pred.score, dtype=np.float64)
    order = np.argsort(-score, kind="stable")
    if settings.top_k is not None:
        order = order[:settings.top_k]
    lines = [(int(i), _as_points(pred.points[i])) for i in order]
    return [(int(pred.label[i]), float(score[i]), line) for i, line in lines if len(line) >= settings.min_points]


def _boxes(lines: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners (n, 2) of the vertices of each polyline (n ≥ 1, each with ≥ 1 vertex)."""
    pts = np.concatenate(lines)
    starts = np.concatenate([[0], np.cumsum([len(x) for x in lines])[:-1]])
    return np.minimum.reduceat(pts, starts, axis=0), np.maximum.reduceat(pts, starts, axis=0)


#: Slack (m) of the vertex bounding-box test: resampled points lie on the segments, inside the box of the
#: polyline's vertices but for rounding (≈ 1e-12 m at the largest coordinates).
_BOX_SLACK_M = 1e-6


def _voc_area_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC-2010 area AP: the precision envelope integrated over the recall steps (recall padded with 0 and 1)."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


def _curve(score: np.ndarray, tp: np.ndarray, num_gt: int) -> PRCurve:
    order = np.argsort(-score, kind="stable")
    tp_sorted = tp[order].astype(np.float64)
    ctp = np.cumsum(tp_sorted)
    cfp = np.cumsum(1.0 - tp_sorted)
    eps = np.finfo(np.float64).eps
    recall = ctp / max(num_gt, eps)
    precision = ctp / np.maximum(ctp + cfp, eps)
    ap = _voc_area_ap(recall, precision) if num_gt > 0 and len(score) else 0.0
    return PRCurve(score=score[order], recall=recall, precision=precision, num_gt=num_gt, ap=ap)


def _key(threshold: float) -> str:
    """Metric-name form of a threshold: 0.5 → "0.5", 1.0 → "1.0"."""
    text = f"{threshold:.1f}"
    return text if float(text) == threshold else f"{threshold:g}"


def _score_samples(pairs: Sequence[tuple[SampleGT, MapPredictions | None]], frame: str,
                   settings: MapSettings) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Per class: (scores (n,), TP flags (thresholds, n), number of GT) of a batch of samples.

    The same as resampling every polyline and comparing every (prediction, GT) pair of a sample and class, but
    only the polylines of the pairs whose vertex bounding boxes lie within the largest threshold (plus
    ``_BOX_SLACK_M``) are resampled: the CD of any other pair exceeds it (every resampled point lies in its
    polyline's box, so the boxes' gap is at most the distance of any two points), and a prediction without
    such a pair is a false positive at every threshold. The resampling is ``resample_groups`` of the sample's
    whole groups, so the points are those of resampling each sample's polylines together."""
    n_cls = len(MAP_CLASSES)
    cutoff = float(max(settings.thresholds))
    gt_groups, gt_cls, gt_smp = [], [], []
    pr_groups, pr_cls, pr_score, pr_smp = [], [], [], []
    for s, (gt, pred) in enumerate(pairs):
        clipped = gt_map(gt, frame)
        gt_groups.append([line for _, line in clipped])
        gt_cls += [c for c, _ in clipped]
        gt_smp += [s] * len(clipped)
        kept = _kept_predictions(pred, settings)
        pr_groups.append([line for _, _, line in kept])
        pr_cls += [c for c, _, _ in kept]
        pr_score += [x for _, x, _ in kept]
        pr_smp += [s] * len(kept)
    gt_lines = [line for g in gt_groups for line in g]
    pr_lines = [line for g in pr_groups for line in g]
    gt_cls, gt_smp = np.array(gt_cls, dtype=np.int64), np.array(gt_smp, dtype=np.int64)
    pr_cls, pr_smp = np.array(pr_cls, dtype=np.int64), np.array(pr_smp, dtype=np.int64)
    pr_score = np.array(pr_score, dtype=np.float64)
    # the candidate pairs of every class (indices into the class's predictions and GT, both in sample order)
    candidates = []
    need_gt, need_pr = np.zeros(len(gt_lines), bool), np.zeros(len(pr_lines), bool)
    if gt_lines and pr_lines:
        lo_g, hi_g = _boxes(gt_lines)
        lo_p, hi_p = _boxes(pr_lines)
    for c in range(n_cls):
        ip, ig = np.flatnonzero(pr_cls == c), np.flatnonzero(gt_cls == c)
        a, b = _same_sample_pairs(pr_smp[ip], gt_smp[ig])
        if len(a):
            pa, gb = ip[a], ig[b]
            gap = np.hypot(*np.maximum(np.maximum(lo_p[pa] - hi_g[gb], lo_g[gb] - hi_p[pa]), 0.0).T)
            keep = gap <= cutoff + _BOX_SLACK_M
            a, b = a[keep], b[keep]
            need_pr[ip[a]] = need_gt[ig[b]] = True
        candidates.append((ip, ig, a, b))
    gt_points: list[np.ndarray | None] = [None] * len(gt_lines)
    for j, line in zip(np.flatnonzero(need_gt), resample_groups(gt_groups, settings.num_points, need_gt)):
        gt_points[j] = line
    if settings.same_sample_num:
        pr_points: list[np.ndarray | None] = [None] * len(pr_lines)
        for j, line in zip(np.flatnonzero(need_pr), resample_groups(pr_groups, settings.num_points, need_pr)):
            pr_points[j] = line
    else:
        pr_points = pr_lines
    out = []
    for ip, ig, a, b in candidates:
        tp = _class_tp([pr_points[i] for i in ip], [gt_points[j] for j in ig], a, b, settings)
        out.append((pr_score[ip], tp, len(ig)))
    return out


#: (pairs, frame, settings) of the evaluation in progress, read by forked workers (copy-on-write, no pickling).
_FORKED: tuple | None = None


def _score_forked(span: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray, int]]:
    pairs, frame, settings = _FORKED
    return score_batch(pairs, frame, settings, span)


def evaluate_map_detailed(pairs: Sequence[tuple[SampleGT, MapPredictions | None]], frame: str,
                          settings: MapSettings = VAD, workers: int = 1) -> MapEvaluation:
    """The map metrics with the PR curves and counts (module docstring).

    ``workers > 1`` scores batches of samples in that many forked processes (where the platform forks; the
    result is identical to the serial one).
    """
    global _FORKED
    pairs = list(pairs)
    spans = batch_spans(len(pairs))
    if workers > 1 and len(spans) > 1 and "fork" in multiprocessing.get_all_start_methods():
        _FORKED = (pairs, frame, settings)
        try:
            with worker_pool(min(workers, len(spans))) as pool:
                results = pool.map(_score_forked, spans)
        finally:
            _FORKED = None
    else:
        results = [score_batch(pairs, frame, settings, span) for span in spans]
    return combine_batches(results, settings)


def batch_spans(n: int) -> list[tuple[int, int]]:
    """The batches of samples [start, end) that ``score_batch`` scores (of ``n`` samples)."""
    return [(s, min(s + _SAMPLE_BATCH, n)) for s in range(0, n, _SAMPLE_BATCH)]


def score_batch(pairs: Sequence[tuple[SampleGT, MapPredictions | None]], frame: str, settings: MapSettings,
                span: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """The part of one batch (``batch_spans``) of the samples: per class (scores, TP flags, number of GT).
    ``combine_batches`` of every batch's part, in order, is ``evaluate_map_detailed`` (a caller can compute the
    parts wherever it likes: genad_eval.score computes them beside the other sections)."""
    return _score_samples(pairs[span[0]:span[1]], frame, settings)


def combine_batches(results: Sequence[list[tuple[np.ndarray, np.ndarray, int]]], settings: MapSettings
                    ) -> MapEvaluation:
    """The MapEvaluation of the parts of every batch, in sample order (``score_batch``)."""
    n_cls = len(MAP_CLASSES)
    scores = [[r[c][0] for r in results] for c in range(n_cls)]
    tps = [[r[c][1] for r in results] for c in range(n_cls)]
    num_gt = [sum(r[c][2] for r in results) for c in range(n_cls)]

    n_thr = len(settings.thresholds)
    curves: dict[str, dict[float, PRCurve]] = {}
    metrics: dict[str, float] = {}
    for cls, name in enumerate(MAP_CLASSES):
        score = np.concatenate(scores[cls]) if scores[cls] else np.empty(0)
        tp = np.concatenate(tps[cls], axis=1) if tps[cls] else np.zeros((n_thr, 0), dtype=bool)
        curves[name] = {thr: _curve(score, tp[t], num_gt[cls]) for t, thr in enumerate(settings.thresholds)}
        for thr in settings.thresholds:
            metrics[f"ap.{name}.{_key(thr)}"] = curves[name][thr].ap
        metrics[f"ap.{name}.mean"] = float(np.mean([curves[name][thr].ap for thr in settings.thresholds]))
    for thr in settings.thresholds:
        metrics[f"map.{_key(thr)}"] = float(np.mean([metrics[f"ap.{name}.{_key(thr)}"] for name in MAP_CLASSES]))
    metrics["map.mean"] = float(np.mean([metrics[f"ap.{name}.mean"] for name in MAP_CLASSES]))
    return MapEvaluation(metrics=metrics, curves=curves,
                         num_gt=dict(zip(MAP_CLASSES, num_gt)),
                         num_pred={name: int(sum(len(s) for s in scores[c])) for c, name in enumerate(MAP_CLASSES)})


def evaluate_map(pairs: Sequence[tuple[SampleGT, MapPredictions | None]], frame: str,
                 settings: MapSettings = VAD, workers: int = 1) -> dict[str, float]:
    """``{"ap.<class>.<thr>", "ap.<class>.mean", "map.<thr>", "map.mean"}`` (module docstring)."""
    return evaluate_map_detailed(pairs, frame, settings, workers).metrics
