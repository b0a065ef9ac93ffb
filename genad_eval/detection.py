"""nuScenes detection metrics (mAP, TP errors, NDS) with the definitions of the devkit's ``DetectionEval``.

What is computed, in the devkit's terms (nuscenes-devkit 1.2.0, ``detection_cvpr_2019``):

* Boxes are compared in the **global** frame, as the devkit does: ground truth (stored in the keyframe's ego
  frame) goes back through ``ego2global``; predictions go from the evaluation frame to ego (``lidar2ego`` for
  ``frame='lidar'``) and on to global, the way the mmdet3d result formatter moves them (centre with the full
  transform; heading = the image of the box's x axis, yaw = its ``atan2`` as in the devkit's
  ``quaternion_yaw``; velocity (vx, vy, 0) rotated only, z dropped).
  The shards' ego-frame ground truth was made from yaw-only global boxes and z-free global velocities
  (``genad_data.convert.boxes``); both are recovered exactly by inverting the 2x2 xy block of that map.
* Filters (``filter_eval_boxes``): range on the offset box − ego position (global axes): radial
  ``‖Δxy‖ < class range`` (standard) or the rectangle ``|Δx| < 30, |Δy| < 15`` (VAD, quirk Q9); ground truth
  with 0 LiDAR + radar points removed (predictions never are); bicycles and motorcycles — ground truth and
  predictions — whose centre lies inside a ``static_object.bicycle_rack`` box of the sample (bounds
  inclusive, as ``points_in_box``) removed. VAD also drops predictions with score < 0.2 and those outside
  |x| ≤ 30, |y| ≤ 15 of the ego frame before evaluation (its result formatter).
* Matching (``accumulate``): per class and distance threshold, predictions in descending score (ties: the
  later prediction first, as the devkit's reversed sort of (score, index)) each take the nearest untaken
  ground truth of their sample (BEV centre distance, first in list order on ties) if it is closer than the
  threshold (strict ``<``). Precision and confidence interpolated on 101 recall points (``np.interp``,
  0 past the maximum recall); TP errors as running means over the matches, interpolated at those confidences.
* ``calc_ap``: mean over the recall bins above ``min_recall`` of max(precision − min_precision, 0) /
  (1 − min_precision). ``calc_tp`` (at ``dist_th_tp``): mean of the error curve from the first bin above
  ``min_recall`` to the maximum recall bin, 1.0 if the maximum recall is ≤ ``min_recall``. A class without
  ground truth or without any match has AP 0 and TP errors 1. NaN for traffic_cone (AOE, AVE, AAE) and
  barrier (AVE, AAE); orientation of barriers has period π.
* mAP = mean over classes of the mean over thresholds; mTP = nanmean over classes; NDS = (5·mAP +
  Σ max(0, 1 − mTP)) / 10 (a NaN mTP scores 0).

Sample order matters only for ties in score (the devkit's order is that of its results file): it is the order
of ``pairs``. Predictions without an attribute get the mmdet3d/VAD rule (``default_attribute``) with the speed
measured in the global frame.
"""
from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from genad_data.classes import DETECTION_CLASSES
from genad_eval.ground_truth import SampleGT
from genad_eval.predictions import FRAMES, AgentPredictions

BICYCLE_RACK = "static_object.bicycle_rack"
#: Our TP metric names → the devkit's.
TP_METRICS: dict[str, str] = {"ate": "trans_err", "ase": "scale_err", "aoe": "orient_err", "ave": "vel_err",
                              "aae": "attr_err"}
NUM_BINS = 101            # the devkit's DetectionMetricData.nelem
_CYCLES = ("bicycle", "motorcycle")
_NAN_TP = {"traffic_cone": ("aae", "ave", "aoe"), "barrier": ("aae", "ave")}
_CANDIDATE_CHUNK = 4_000_000   # (prediction, ground truth) pairs examined at once


# ---------------------------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class DetectionSettings:
    """Every choice of the detection evaluation.

    ``class_range``: (class, metres) pairs of the radial filter ``‖Δxy‖ < range``; ``None`` with
    ``rect_half_extent`` (hx, hy) selects the rectangle ``|Δx| < hx, |Δy| < hy`` instead (Δ = box − ego
    position on the *global* axes, for ground truth and predictions alike).
    ``min_score`` / ``pred_ego_window`` (hx, hy): predictions with score < min_score, or outside
    ``|x| ≤ hx, |y| ≤ hy`` of the ego frame (x forward), are dropped before the evaluation (VAD's formatter).
    ``max_boxes_per_sample``: more predictions in a sample (after those two) is an error, as in the devkit.
    """

    name: str
    class_range: tuple[tuple[str, float], ...] | None = (
        ("car", 50.0), ("truck", 50.0), ("construction_vehicle", 50.0), ("bus", 50.0), ("trailer", 50.0),
        ("barrier", 30.0), ("motorcycle", 40.0), ("bicycle", 40.0), ("pedestrian", 40.0), ("traffic_cone", 30.0))
    rect_half_extent: tuple[float, float] | None = None
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5.0
    remove_empty_gt: bool = True
    filter_bike_racks: bool = True
    min_score: float | None = None
    pred_ego_window: tuple[float, float] | None = None

    def __post_init__(self):
        if (self.class_range is None) == (self.rect_half_extent is None):
            raise ValueError("DetectionSettings: give exactly one of class_range and rect_half_extent")
        if self.class_range is not None and sorted(c for c, _ in self.class_range) != sorted(DETECTION_CLASSES):
            raise ValueError("DetectionSettings.class_range must name each detection class once")
        if self.dist_th_tp not in self.dist_ths:
            raise ValueError("DetectionSettings.dist_th_tp must be one of dist_ths")
        if not (0 <= self.min_precision < 1 and 0 <= self.min_recall <= 1):
            raise ValueError("DetectionSettings: min_precision must be in [0, 1), min_recall in [0, 1]")

    def range_of(self, cls: str) -> float:
        """The radial range of a class (metres)."""
        return dict(self.class_range)[cls]


#: The devkit's standard evaluation (detection_cvpr_2019).
NUSCENES = DetectionSettings(name="nuscenes")
#: VAD / GenAD: score ≥ 0.2, the ego-frame 30 m × 15 m prediction window, then the global-axis rectangle (Q9).
VAD = DetectionSettings(name="vad", class_range=None, rect_half_extent=(30.0, 15.0), min_score=0.2,
                        pred_ego_window=(30.0, 15.0))


# ---------------------------------------------------------------------------------------------- attributes

#: mmdet3d's ``NuScenesDataset.DefaultAttribute`` ('' = no attribute).
DEFAULT_ATTRIBUTE: dict[str, str] = {
    "car": "vehicle.parked", "pedestrian": "pedestrian.moving", "trailer": "vehicle.parked",
    "truck": "vehicle.parked", "bus": "vehicle.moving", "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked", "bicycle": "cycle.without_rider", "barrier": "", "traffic_cone": ""}
_MOVING_ATTRIBUTE = {"car": "vehicle.moving", "construction_vehicle": "vehicle.moving", "bus": "vehicle.moving",
                     "truck": "vehicle.moving", "trailer": "vehicle.moving", "bicycle": "cycle.with_rider",
                     "motorcycle": "cycle.with_rider"}
_STILL_ATTRIBUTE = {"pedestrian": "pedestrian.standing", "bus": "vehicle.stopped"}


def default_attribute(cls: str, speed: float) -> str:
    """The attribute the mmdet3d/VAD formatter gives a box of class ``cls`` moving at ``speed`` m/s (global
    frame): above 0.2 m/s vehicles are moving and cycles have a rider; otherwise pedestrians stand and buses
    are stopped; every other case takes ``DEFAULT_ATTRIBUTE`` ('' for barrier and traffic_cone)."""
    if speed > 0.2:
        return _MOVING_ATTRIBUTE.get(cls, DEFAULT_ATTRIBUTE[cls])
    return _STILL_ATTRIBUTE.get(cls, DEFAULT_ATTRIBUTE[cls])


# ---------------------------------------------------------------------------------------------- results

@dataclass(frozen=True)
class ClassCurves:
    """The devkit's ``DetectionMetricData`` of one class and threshold: 101 recall bins; the TP error curves
    (keys of ``TP_METRICS``) only at ``dist_th_tp`` (empty dict elsewhere)."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    errors: dict = field(default_factory=dict)

    @property
    def max_recall_ind(self) -> int:
        nz = np.nonzero(self.confidence)[0]
        return int(nz[-1]) if len(nz) else 0


@dataclass(frozen=True)
class DetectionResult:
    metrics: dict                                   # what ``evaluate_detection`` returns
    curves: dict[tuple[str, float], ClassCurves]    # (class, threshold) → curves


def evaluate_detection(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                       settings: DetectionSettings = NUSCENES) -> dict:
    """``{"map", "nds", "ap": {class: {"0.5": ..}}, "ap_per_class", "tp_errors": {"ate", "ase", "aoe", "ave",
    "aae"}, "tp_errors_per_class", "tp_scores", "counts": {"gt", "pred"}, "_pr_curves"}`` (see the module
    docstring). ``_pr_curves``: "class @ dist_th_tp" → (recall, precision) lists, for plots."""
    return compute_detection(pairs, frame, settings).metrics


def evaluate_detection_many(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                            settings_seq: Sequence[DetectionSettings]) -> list[dict]:
    """``evaluate_detection`` for each of ``settings_seq``; the boxes in the global frame (ground truth, bicycle
    racks, predictions before the settings' filters) are gathered once for all of them (the same values)."""
    shared = _global_boxes(pairs, frame)
    return [compute_detection(pairs, frame, settings, shared).metrics for settings in settings_seq]


def compute_detection(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                      settings: DetectionSettings = NUSCENES, shared: tuple | None = None) -> DetectionResult:
    """The metrics and every PR / TP curve (see ``evaluate_detection``). ``shared``: ``_global_boxes(pairs,
    frame)`` where the caller has it."""
    gt, pred = _evaluated_boxes(pairs, frame, settings, shared)

    # processing order: descending (score, index), the devkit's reversed sort ("index" increases: a stable sort
    # by score is the lexicographic sort by (score, index))
    order = np.argsort(pred["score"], kind="stable")[::-1]
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    ths = tuple(float(t) for t in settings.dist_ths)
    n_cls = len(DETECTION_CLASSES)
    match = _greedy_match(pred["sample"] * n_cls + pred["label"], rank, pred["center"],
                          gt["sample"] * n_cls + gt["label"], gt["center"], ths)

    t_tp = ths.index(float(settings.dist_th_tp))
    curves: dict[tuple[str, float], ClassCurves] = {}
    ap: dict[str, dict[str, float]] = {}
    tp_per_class: dict[str, dict[str, float]] = {}
    counts = {"gt": {}, "pred": {}}
    label_in_order = pred["label"][order]
    for c, cls in enumerate(DETECTION_CLASSES):
        npos = int(np.count_nonzero(gt["label"] == c))
        idx = order[label_in_order == c]
        counts["gt"][cls], counts["pred"][cls] = npos, len(idx)
        ap[cls] = {}
        for t, th in enumerate(ths):
            cv = _accumulate(idx, match[t], npos, pred, gt, cls, with_errors=(t == t_tp))
            curves[(cls, th)] = cv
            ap[cls][_th_key(th)] = _calc_ap(cv, settings.min_recall, settings.min_precision)
        cv = curves[(cls, ths[t_tp])]
        tp_per_class[cls] = {m: (math.nan if m in _NAN_TP.get(cls, ()) else _calc_tp(cv, settings.min_recall, m))
                             for m in TP_METRICS}

    ap_per_class = {cls: float(np.mean(list(d.values()))) for cls, d in ap.items()}
    mean_ap = float(np.mean(list(ap_per_class.values())))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)        # nanmean of all-NaN
        tp_errors = {m: float(np.nanmean([tp_per_class[cls][m] for cls in DETECTION_CLASSES])) for m in TP_METRICS}
    tp_scores = {m: max(0.0, 1.0 - e) for m, e in tp_errors.items()}   # as the devkit: a NaN error scores 0
    nds = (settings.mean_ap_weight * mean_ap + sum(tp_scores.values())) / (settings.mean_ap_weight + len(tp_scores))
    metrics = {
        "map": mean_ap, "nds": float(nds), "ap": ap, "ap_per_class": ap_per_class, "tp_errors": tp_errors,
        "tp_errors_per_class": tp_per_class, "tp_scores": tp_scores, "counts": counts,
        "_pr_curves": {f"{cls} @ {ths[t_tp]:g} m": (curves[(cls, ths[t_tp])].recall.tolist(),
                                                     curves[(cls, ths[t_tp])].precision.tolist())
                       for cls in DETECTION_CLASSES},
    }
    return DetectionResult(metrics=metrics, curves=curves)


def evaluated_masks(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                    settings: DetectionSettings = NUSCENES) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per sample, (ground-truth mask over ``SampleGT`` boxes, prediction mask over ``AgentPredictions``):
    the boxes that enter the matching after every filter of ``settings``."""
    gt, pred = _evaluated_boxes(pairs, frame, settings)
    out = []
    for s, (g, a) in enumerate(pairs):
        mg = np.zeros(len(np.asarray(g.box_label).reshape(-1)), bool)
        mg[gt["row"][gt["sample"] == s]] = True
        mp = np.zeros(0 if a is None else len(a.score), bool)
        mp[pred["row"][pred["sample"] == s]] = True
        out.append((mg, mp))
    return out


def _global_boxes(pairs, frame: str) -> tuple[dict, dict, dict]:
    """(ground truth, bicycle racks, predictions before any filter), in the global frame."""
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r} (expected one of {FRAMES})")
    tokens = [g.token for g, _ in pairs]
    if len(set(tokens)) != len(tokens):
        raise ValueError("evaluate_detection: a sample token appears twice")
    gt, racks = _ground_truth(pairs)
    return gt, racks, _all_predictions(pairs, frame)


def _evaluated_boxes(pairs, frame: str, settings: DetectionSettings, shared: tuple | None = None
                     ) -> tuple[dict, dict]:
    """Ground truth and predictions (global frame) after every filter."""
    gt, racks, everything = shared if shared is not None else _global_boxes(pairs, frame)
    pred = _filtered(everything, pairs, settings)
    ego_t = np.array([g.ego2global[:3, 3] for g, _ in pairs], dtype=np.float64).reshape(-1, 3)
    keep_gt = _in_range(gt, ego_t, settings)
    keep_pred = _in_range(pred, ego_t, settings)
    if settings.remove_empty_gt:
        keep_gt &= gt["num_pts"] != 0
    if settings.filter_bike_racks:
        keep_gt &= ~_in_bike_rack(gt, racks)
        keep_pred &= ~_in_bike_rack(pred, racks)
    return _subset(gt, keep_gt), _subset(pred, keep_pred)


def _th_key(th: float) -> str:
    return str(float(th))


# ---------------------------------------------------------------------------------------------- boxes

def _gather(values: list, shape_tail: tuple, dtype=np.float64) -> np.ndarray:
    if not values:
        return np.zeros((0, *shape_tail), dtype)
    return np.concatenate([np.asarray(v, dtype).reshape(-1, *shape_tail) for v in values])


def _rot_apply(R: np.ndarray, sid: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows v (N, 3) rotated by the per-sample matrices R (S, 3, 3) of their samples ``sid``."""
    out = np.empty_like(v)
    for k in range(3):
        out[:, k] = R[sid, k, 0] * v[:, 0] + R[sid, k, 1] * v[:, 1] + R[sid, k, 2] * v[:, 2]
    return out


def _xy_from_ego_xy(E: np.ndarray, sid: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Global xy vectors u (z = 0) whose ego-frame image has xy ``v`` (N, 2): solves (Rᵀ)[:2, :2] u = v with
    R = the ego→global rotation (the inverse of the converter's rotation of z-free global vectors)."""
    a, b, c, d = E[sid, 0, 0], E[sid, 1, 0], E[sid, 0, 1], E[sid, 1, 1]    # M = Rᵀ[:2,:2] = [[a, b], [c, d]]
    det = a * d - b * c
    return np.stack([(d * v[:, 0] - b * v[:, 1]) / det, (-c * v[:, 0] + a * v[:, 1]) / det], axis=1)


def _ground_truth(pairs) -> tuple[dict, dict]:
    """Evaluated ground truth (label ≥ 0) and bicycle racks, global frame, in sample then list order."""
    E = np.array([g.ego2global for g, _ in pairs], dtype=np.float64).reshape(-1, 4, 4)
    gts = [g for g, _ in pairs]
    keep = [np.asarray(g.box_label).reshape(-1) >= 0 for g in gts]
    rack = [np.array([c == BICYCLE_RACK for c in g.box_category], bool).reshape(-1) for g in gts]

    def take(masks, with_details: bool) -> dict:
        rows = [np.flatnonzero(m) for m in masks]
        sid = np.repeat(np.arange(len(gts)), [len(r) for r in rows]).astype(np.int64)
        center = _gather([np.asarray(g.box_center, np.float64).reshape(-1, 3)[r] for g, r in zip(gts, rows)], (3,))
        yaw = _gather([np.asarray(g.box_yaw, np.float64).reshape(-1)[r] for g, r in zip(gts, rows)], ())
        heading = _xy_from_ego_xy(E, sid, np.stack([np.cos(yaw), np.sin(yaw)], axis=1))
        out = {"sample": sid, "center": _rot_apply(E[:, :3, :3], sid, center) + E[sid, :3, 3],
               "yaw": np.arctan2(heading[:, 1], heading[:, 0]),
               "size": _gather([np.asarray(g.box_size_wlh, np.float64).reshape(-1, 3)[r] for g, r in zip(gts, rows)], (3,))}
        if with_details:
            vel = _gather([np.asarray(g.box_velocity, np.float64).reshape(-1, 2)[r] for g, r in zip(gts, rows)], (2,))
            pts = [np.asarray(g.box_num_lidar_pts).reshape(-1) + np.asarray(g.box_num_radar_pts).reshape(-1) for g in gts]
            out.update({
                "velocity": _xy_from_ego_xy(E, sid, vel),
                "label": _gather([np.asarray(g.box_label).reshape(-1)[r] for g, r in zip(gts, rows)], (), np.int64),
                "num_pts": _gather([n[r] for n, r in zip(pts, rows)], (), np.int64),
            })
            out["index"] = np.arange(len(sid))
            out["row"] = np.concatenate(rows).astype(np.int64) if rows else np.zeros(0, np.int64)
            out["attribute"] = _Lookup(list(itertools.chain.from_iterable([g.box_attribute[i] for i in r]
                                                                          for g, r in zip(gts, rows))))
        return out

    return take(keep, True), take(rack, False)


class _Lookup:
    """A list of per-box strings that subsetting leaves alone (boxes keep their original "index")."""

    def __init__(self, items: list):
        self.items = items

    def at(self, index: np.ndarray) -> list:
        return [self.items[i] for i in index.tolist()]


def _all_predictions(pairs, frame: str) -> dict:
    """Every prediction in the global frame, with ``ego_center`` (its centre in the ego frame, for the ego
    window)."""
    agents = [(s, a) for s, (_, a) in enumerate(pairs) if a is not None and len(a.score)]
    sid = np.concatenate([np.full(len(a.score), s, np.int64) for s, a in agents]) if agents else np.zeros(0, np.int64)
    center = _gather([a.center for _, a in agents], (3,))
    size = _gather([a.size_wlh for _, a in agents], (3,))
    yaw = _gather([a.yaw for _, a in agents], ())
    vel = _gather([a.velocity for _, a in agents], (2,))
    score = _gather([a.score for _, a in agents], ())
    label = _gather([a.label for _, a in agents], (), np.int64)
    attribute = _Lookup(list(itertools.chain.from_iterable(a.attribute for _, a in agents)))
    if len(label) and (label.min() < 0 or label.max() >= len(DETECTION_CLASSES)):
        raise ValueError("evaluate_detection: a predicted label is not a detection class id")
    index = np.arange(len(score))
    row = np.concatenate([np.arange(len(a.score)) for _, a in agents]) if agents else np.zeros(0, np.int64)

    E = np.array([g.ego2global for g, _ in pairs], dtype=np.float64).reshape(-1, 4, 4)
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    vel3 = np.c_[vel, np.zeros(len(vel))]
    if frame == "lidar":
        L = np.array([g.lidar2ego for g, _ in pairs], dtype=np.float64).reshape(-1, 4, 4)
        center = _rot_apply(L[:, :3, :3], sid, center) + L[sid, :3, 3]
        heading = _rot_apply(L[:, :3, :3], sid, heading)
        vel3 = _rot_apply(L[:, :3, :3], sid, vel3)
    center_g = _rot_apply(E[:, :3, :3], sid, center) + E[sid, :3, 3]
    heading_g = _rot_apply(E[:, :3, :3], sid, heading)
    vel_g = _rot_apply(E[:, :3, :3], sid, vel3)[:, :2]
    return {"sample": sid, "index": index, "center": center_g, "yaw": np.arctan2(heading_g[:, 1], heading_g[:, 0]),
            "size": size, "velocity": vel_g, "label": label, "score": score, "attribute": attribute, "row": row,
            "ego_center": center}


def _filtered(pred: dict, pairs, settings: DetectionSettings) -> dict:
    """The predictions after the settings' pre-filters (score, ego window; every value as computed for all)."""
    score, center = pred["score"], pred["ego_center"]
    keep = np.ones(len(score), bool)
    if settings.min_score is not None:
        keep &= score >= settings.min_score
    if settings.pred_ego_window is not None:
        hx, hy = settings.pred_ego_window
        keep &= (np.abs(center[:, 0]) <= hx) & (np.abs(center[:, 1]) <= hy)
    counts = np.bincount(pred["sample"][keep], minlength=len(pairs))
    if len(counts) and counts.max() > settings.max_boxes_per_sample:
        s = int(np.argmax(counts))
        raise ValueError(f"evaluate_detection: sample {pairs[s][0].token!r} has {counts[s]} predicted boxes "
                         f"(at most {settings.max_boxes_per_sample} allowed, as in the devkit)")
    return _subset({k: v for k, v in pred.items() if k != "ego_center"}, keep)


def _subset(boxes: dict, mask) -> dict:
    if mask is True:
        return boxes
    idx = np.flatnonzero(mask)
    return {k: (v if isinstance(v, _Lookup) else np.take(v, idx, axis=0)) for k, v in boxes.items()}


def _in_range(boxes: dict, ego_t: np.ndarray, settings: DetectionSettings) -> np.ndarray:
    """The devkit's distance filter (``ego_translation`` = box − ego position, global axes)."""
    off = boxes["center"] - ego_t[boxes["sample"]]
    if settings.class_range is not None:
        ranges = np.array([settings.range_of(c) for c in DETECTION_CLASSES])
        return np.sqrt(np.sum(off[:, :2] ** 2, axis=1)) < ranges[boxes["label"]]
    hx, hy = settings.rect_half_extent
    return (np.abs(off[:, 0]) < hx) & (np.abs(off[:, 1]) < hy)


class _KeyIndex:
    """All (i, j) with a[i] == b[j] for integer keys: b sorted once, a's rows in any range."""

    def __init__(self, ka: np.ndarray, kb: np.ndarray):
        self.ka = ka
        self.order = np.argsort(kb, kind="stable")
        kbs = kb[self.order]
        self.lo = np.searchsorted(kbs, ka, "left")
        self.count = np.searchsorted(kbs, ka, "right") - self.lo

    def pairs(self, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        lo, cnt = self.lo[start:stop], self.count[start:stop]
        first = np.cumsum(cnt) - cnt
        i = np.repeat(np.arange(len(cnt)), cnt)
        j = self.order[np.repeat(lo - first, cnt) + np.arange(int(cnt.sum()))]
        return i + start, j


def _in_bike_rack(boxes: dict, racks: dict) -> np.ndarray:
    """Bicycles and motorcycles whose centre is inside a bicycle rack of their sample (bounds inclusive)."""
    out = np.zeros(len(boxes["label"]), bool)
    cyc = np.flatnonzero(np.isin(boxes["label"], [DETECTION_CLASSES.index(c) for c in _CYCLES]))
    if not len(cyc) or not len(racks["sample"]):
        return out
    i, j = _KeyIndex(boxes["sample"][cyc], racks["sample"]).pairs()
    d = boxes["center"][cyc[i]] - racks["center"][j]
    c, s = np.cos(racks["yaw"][j]), np.sin(racks["yaw"][j])
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    w, l, h = racks["size"][j].T
    inside = (np.abs(lx) <= l / 2) & (np.abs(ly) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)
    out[cyc[i[inside]]] = True
    return out


# ---------------------------------------------------------------------------------------------- matching

def _greedy_match(p_key, p_rank, p_xy, g_key, g_xy, ths: tuple[float, ...]) -> np.ndarray:
    """(len(ths), P) index of the ground truth each prediction matches (−1: false positive).

    The devkit's greedy loop, vectorised: only pairs closer than the threshold can match, and a prediction
    takes the nearest untaken one (ties: smaller ground-truth index) of its (sample, class) group. Groups are
    independent, so round r processes the r-th prediction (in rank order) of every group at once.
    """
    T, P, G = len(ths), len(p_key), len(g_key)
    match = np.full((T, P), -1, np.int64)
    if P == 0 or G == 0:
        return match
    max_th = max(ths)
    # candidate pairs (same sample and class, closer than the largest threshold), in chunks of predictions
    index = _KeyIndex(p_key, g_key)
    acc = np.cumsum(index.count)
    n_chunks = -(-int(acc[-1]) // _CANDIDATE_CHUNK)
    edges = np.unique(np.r_[0, np.searchsorted(acc, np.arange(1, n_chunks) * _CANDIDATE_CHUNK), P])
    ci, cj, cd = [], [], []
    for a, b in itertools.pairwise(edges):
        i, j = index.pairs(int(a), int(b))
        dx = p_xy[i, 0] - g_xy[j, 0]
        dy = p_xy[i, 1] - g_xy[j, 1]
        d = np.sqrt(dx * dx + dy * dy)
        m = d < max_th
        ci.append(i[m])
        cj.append(j[m])
        cd.append(d[m])
    ci, cj, cd = np.concatenate(ci), np.concatenate(cj), np.concatenate(cd)
    o = np.lexsort((cj, cd, p_rank[ci]))          # by rank, then distance, then ground-truth index
    ci, cj, cd = ci[o], cj[o], cd[o]

    # items = (threshold, prediction with >= 1 candidate under it): a segment of the flat candidate array
    # (a prefix of the prediction's sorted candidates) and a round = its position in its (sample, class) group
    flat, it_t, it_p, it_start, it_len, it_round = [], [], [], [], [], []
    offset = 0
    for t, th in enumerate(ths):
        m = cd < th
        pi, gj = ci[m], cj[m]
        if not len(pi):
            continue
        starts = np.flatnonzero(np.r_[True, pi[1:] != pi[:-1]])
        preds = pi[starts]                          # in rank order
        grp = p_key[preds]
        og = np.argsort(grp, kind="stable")
        gs = grp[og]
        pos = np.arange(len(gs))
        rnd = np.empty(len(gs), np.int64)
        rnd[og] = pos - np.maximum.accumulate(np.where(np.r_[True, gs[1:] != gs[:-1]], pos, 0))
        flat.append(gj + t * G)
        it_t.append(np.full(len(preds), t, np.int64))
        it_p.append(preds)
        it_start.append(starts + offset)
        it_len.append(np.diff(np.r_[starts, len(pi)]))
        it_round.append(rnd)
        offset += len(pi)
    if not flat:
        return match
    flat = np.concatenate(flat)
    it_t, it_p, it_start, it_len, it_round = (np.concatenate(x) for x in (it_t, it_p, it_start, it_len, it_round))
    ro = np.argsort(it_round, kind="stable")
    rb = np.searchsorted(it_round[ro], np.arange(int(it_round.max()) + 2))
    taken = np.zeros(T * G, bool)
    big = np.iinfo(np.int64).max
    for r in range(len(rb) - 1):
        sel = ro[rb[r]:rb[r + 1]]
        st, ln = it_start[sel], it_len[sel]
        seg = np.cumsum(ln) - ln
        rep = np.repeat(np.arange(len(sel)), ln)
        pos = np.arange(int(ln.sum())) - seg[rep]
        cand = flat[st[rep] + pos]
        first = np.minimum.reduceat(np.where(taken[cand], big, pos), seg)
        has = first < big
        chosen = cand[seg[has] + first[has]]
        taken[chosen] = True
        match[it_t[sel[has]], it_p[sel[has]]] = chosen - it_t[sel[has]] * G
    return match


# ---------------------------------------------------------------------------------------------- accumulate

def _no_predictions() -> ClassCurves:
    ones = np.ones(NUM_BINS)
    return ClassCurves(recall=np.linspace(0, 1, NUM_BINS), precision=np.zeros(NUM_BINS),
                       confidence=np.zeros(NUM_BINS), errors={m: ones.copy() for m in TP_METRICS})


def _cummean(x: np.ndarray) -> np.ndarray:
    """The devkit's NaN-aware running mean (all NaN → ones)."""
    nan = np.isnan(x)
    if nan.all():
        return np.ones(len(x))
    s = np.nancumsum(x.astype(float))
    n = np.cumsum(~nan)
    return np.divide(s, n, out=np.zeros_like(s), where=n != 0)


def _accumulate(idx: np.ndarray, match: np.ndarray, npos: int, pred: dict, gt: dict, cls: str,
                with_errors: bool) -> ClassCurves:
    """The devkit's ``accumulate`` for one class and threshold; ``idx``: the class's predictions in order."""
    if npos == 0:
        return _no_predictions()
    m = match[idx]
    is_tp = m >= 0
    if not is_tp.any():
        return _no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    conf_all = pred["score"][idx]
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, NUM_BINS)
    prec = np.interp(rec_interp, rec, prec, right=0)
    conf = np.interp(rec_interp, rec, conf_all, right=0)
    errors = {}
    if with_errors:
        p, g = idx[is_tp], m[is_tp]
        mconf = conf_all[is_tp]
        for name, e in _match_errors(p, g, pred, gt, cls).items():
            errors[name] = np.interp(conf[::-1], mconf[::-1], _cummean(e)[::-1])[::-1]
    return ClassCurves(recall=rec_interp, precision=prec, confidence=conf, errors=errors)


def _match_errors(p: np.ndarray, g: np.ndarray, pred: dict, gt: dict, cls: str) -> dict[str, np.ndarray]:
    """Per-match errors (the devkit's center_distance, velocity_l2, 1 − scale_iou, yaw_diff, 1 − attr_acc)."""
    d = pred["center"][p, :2] - gt["center"][g, :2]
    ate = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    dv = pred["velocity"][p] - gt["velocity"][g]
    ave = np.sqrt(dv[:, 0] ** 2 + dv[:, 1] ** 2)
    sa, sr = gt["size"][g], pred["size"][p]
    if (sa <= 0).any() or (sr <= 0).any():
        raise ValueError(f"evaluate_detection: a matched {cls} box has a size that is not > 0")
    inter = np.prod(np.minimum(sa, sr), axis=1)
    ase = 1 - inter / (np.prod(sa, axis=1) + np.prod(sr, axis=1) - inter)
    period = np.pi if cls == "barrier" else 2 * np.pi
    diff = np.mod(gt["yaw"][g] - pred["yaw"][p] + period / 2, period) - period / 2
    diff = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    aoe = np.abs(diff)
    speed = np.sqrt(pred["velocity"][p, 0] ** 2 + pred["velocity"][p, 1] ** 2)
    attr_p = [a if a is not None else default_attribute(cls, v)
              for a, v in zip(pred["attribute"].at(pred["index"][p]), speed.tolist())]
    attr_g = gt["attribute"].at(gt["index"][g])
    aae = np.array([math.nan if ag == "" else 1.0 - float(ag == ap) for ag, ap in zip(attr_g, attr_p)], dtype=float)
    return {"ate": ate, "ase": ase, "aoe": aoe, "ave": ave, "aae": aae}


def _calc_ap(cv: ClassCurves, min_recall: float, min_precision: float) -> float:
    prec = np.copy(cv.precision)[round(100 * min_recall) + 1:]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def _calc_tp(cv: ClassCurves, min_recall: float, metric: str) -> float:
    first = round(100 * min_recall) + 1
    last = cv.max_recall_ind
    if last < first:
        return 1.0
    return float(np.mean(cv.errors[metric][first:last + 1]))
