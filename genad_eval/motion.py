"""Motion forecasting: EPA, minADE, minFDE and miss rate of the predicted agent trajectories.

The protocol is VAD's / GenAD's (from ViP3D; ``metrics.md`` §3), reduced over the dataset the same way:

1. **GT agents** of a sample: the keyframe's boxes with a detection class (``box_label`` ≥ 0), at least
   ``gt_min_lidar_pts`` LiDAR points, and a centre *strictly* inside the window ``gt_window_lidar_*`` of the
   **LiDAR frame** (x right ∈ (−15, 15), y forward ∈ (−30, 30)). The window is applied to the centres transformed
   into the LiDAR frame whatever the evaluation frame, so both frames score the same agents. The future of an
   agent is its annotated future centres (``box_future_poses`` at their heights ``box_future_z``, moved into the
   evaluation frame in 3-D as VAD's converter does: ``genad_eval.frames.gt_box_futures``) over the *valid prefix*
   of ``box_future_mask`` (steps up to the first unannotated one).
2. **Predictions** with ``score > score_threshold`` (strict) are kept.
3. **Matching**: Hungarian assignment (``scipy.optimize.linear_sum_assignment``) on the BEV centre distance; a pair
   is allowed only if both classes are in ``matchable_classes`` (and, with ``class_aware``, in the same bucket)
   and the distance is ≤ ``match_distance_m``; forbidden pairs cost 1e6 and are not accepted.
4. **Buckets**: ``buckets`` maps the reported classes (``car``, ``pedestrian``) to detection classes; agents of
   other classes are ignored. A GT agent counts (``num_gt``) only if all 6 future steps are annotated; an
   unmatched kept prediction is a false positive of its *predicted* class's bucket.
5. For a matched GT with ≥ 1 valid step: ADE = min over modes of the mean error over the valid prefix; if all 6
   steps are valid, FDE = min over modes of the error at the last step (mode chosen independently of ADE), and
   the GT is a **hit** if FDE ≤ ``miss_threshold_m``, else a **miss**. Predicted positions are absolute, so the
   detection error of the centre is part of the trajectory error.
6. **Dataset** (sums over all samples): EPA = (Σ hit − ``fp_weight`` · Σ fp) / Σ gt; minADE = Σ ADE / Σ n_ade;
   minFDE = Σ FDE / Σ n_fde; miss rate = Σ miss / Σ n_fde. NaN where a denominator is 0; EPA can be negative.

Presets: ``VAD`` and ``GENAD`` reproduce the two codebases (they differ only in the ``car`` bucket; metrics.md
§3.3, §7). ``STRICT`` is ours; see its comment for the rules it changes and why.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from genad_data.classes import DETECTION_CLASSES
from genad_data.shards.schema import NUM_FUTURE
from genad_eval.frames import eval_from_ego, gt_box_futures, points_to
from genad_eval.ground_truth import SampleGT
from genad_eval.predictions import AgentPredictions

NUM_STEPS = NUM_FUTURE
#: Cost of a forbidden pair in the assignment (never accepted).
_FORBIDDEN = 1e6


@dataclass(frozen=True)
class MotionSettings:
    """One motion-metric protocol (see the module docstring for the rules)."""

    name: str
    #: reported class → detection classes it collects (agents of other classes are ignored)
    buckets: tuple[tuple[str, tuple[str, ...]], ...]
    #: classes that may take part in a match (the "dynamic" set); other pairs cost 1e6
    matchable_classes: tuple[str, ...]
    #: match only a prediction and a GT of the same bucket (VAD: class-agnostic)
    class_aware: bool = False
    score_threshold: float = 0.6          # keep predictions with score > threshold
    match_distance_m: float = 2.0         # accept matches with centre distance ≤ this
    miss_threshold_m: float = 2.0         # hit iff minFDE ≤ this
    fp_weight: float = 0.5                # EPA = (hit − fp_weight · fp) / gt
    gt_min_lidar_pts: int = 1             # GT agents need at least this many LiDAR points
    gt_window_lidar_x_m: tuple[float, float] = (-15.0, 15.0)   # LiDAR frame, x right, open interval
    gt_window_lidar_y_m: tuple[float, float] = (-30.0, 30.0)   # LiDAR frame, y forward, open interval
    #: unmatched predictions whose centre is outside the GT window still count as false positives (VAD)
    fp_outside_window: bool = True

    def bucket_of(self) -> dict[int, str]:
        """Detection class id → reported bucket (ids without a bucket are absent)."""
        return {DETECTION_CLASSES.index(c): name for name, classes in self.buckets for c in classes}


_VAD_DYNAMIC = ("car", "truck", "bus", "trailer", "motorcycle", "bicycle", "pedestrian")

VAD = MotionSettings(
    name="vad",
    buckets=(("car", ("car", "truck", "bus", "trailer")), ("pedestrian", ("pedestrian",))),
    matchable_classes=_VAD_DYNAMIC,
)

GENAD = MotionSettings(
    name="genad",
    buckets=(("car", ("car", "truck", "construction_vehicle", "bus", "trailer", "motorcycle", "bicycle")),
             ("pedestrian", ("pedestrian",))),
    matchable_classes=_VAD_DYNAMIC,       # unchanged from VAD: GT construction vehicles can never be hit (Q10)
)

#: Ours. Same GT set, thresholds, weights, ADE/FDE rules and reduction as VAD, except:
#: * buckets: GenAD's (every vehicle class in ``car``: a motorcycle is a road user one must forecast);
#: * every bucketed class is matchable (GenAD's construction vehicles count as GT and can now be hit — Q10);
#: * class-aware matching: a prediction only takes a GT of its own bucket (a predicted pedestrian on a car is a
#:   false positive for ``pedestrian`` and the car stays unmatched), so the two buckets are scored independently;
#: * an unmatched prediction whose centre lies outside the GT window is not a false positive: GT outside the
#:   window is not evaluated, so neither are predictions there (VAD charges them, Q10). Predictions just outside
#:   the window may still match (and hit) a GT just inside it;
#: * kept from VAD on purpose: the LiDAR-point filter (agents nobody could see are not GT), and partially
#:   annotated GT (< 6 steps) still take part in matching without counting: a prediction on them is neither a
#:   hit nor a false positive (an "ignore" region).
STRICT = MotionSettings(
    name="strict",
    buckets=GENAD.buckets,
    matchable_classes=("car", "truck", "construction_vehicle", "bus", "trailer", "motorcycle", "bicycle",
                       "pedestrian"),
    class_aware=True,
    fp_outside_window=False,
)

PRESETS: dict[str, MotionSettings] = {s.name: s for s in (VAD, GENAD, STRICT)}


@dataclass
class MotionCounts:
    """The per-bucket sums the dataset metrics are made of."""

    num_gt: int = 0          # GT agents with all steps annotated
    num_hit: int = 0
    num_miss: int = 0
    num_fp: int = 0
    sum_ade: float = 0.0
    num_ade: int = 0
    sum_fde: float = 0.0
    num_fde: int = 0

    def add(self, other: "MotionCounts") -> None:
        """Add ``other``'s counts and sums, field by field (written out: ``dataclasses.fields`` per call was ≈ 5 %
        of motion's time; ``test_counts_add_every_field`` checks that none is missed)."""
        self.num_gt += other.num_gt
        self.num_hit += other.num_hit
        self.num_miss += other.num_miss
        self.num_fp += other.num_fp
        self.sum_ade += other.sum_ade
        self.num_ade += other.num_ade
        self.sum_fde += other.sum_fde
        self.num_fde += other.num_fde

    def metrics(self, fp_weight: float) -> dict[str, float]:
        def ratio(a: float, b: float) -> float:
            return float(a) / b if b > 0 else float("nan")
        return {"epa": ratio(self.num_hit - fp_weight * self.num_fp, self.num_gt),
                "min_ade": ratio(self.sum_ade, self.num_ade),
                "min_fde": ratio(self.sum_fde, self.num_fde),
                "miss_rate": ratio(self.num_miss, self.num_fde)}


@dataclass(frozen=True)
class MotionGT:
    """The GT agents of one sample in the evaluation frame (after the GT-set rule)."""

    label: np.ndarray         # (N,) detection class id
    center: np.ndarray        # (N, 2)
    future: np.ndarray        # (N, 6, 2) future centres (garbage after the valid prefix)
    num_valid: np.ndarray     # (N,) length of the valid prefix of the future mask


def _in_window(xy: np.ndarray, settings: MotionSettings) -> np.ndarray:
    (x0, x1), (y0, y1) = settings.gt_window_lidar_x_m, settings.gt_window_lidar_y_m
    return (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)


def motion_gt(gt: SampleGT, frame: str, settings: MotionSettings) -> MotionGT:
    """The sample's GT agents (rule 1 of the module docstring) in ``frame``."""
    label = np.asarray(gt.box_label, dtype=np.int64).reshape(-1)
    center_ego = np.asarray(gt.box_center, dtype=np.float64).reshape(-1, 3)
    keep = (label >= 0) & (np.asarray(gt.box_num_lidar_pts).reshape(-1) >= settings.gt_min_lidar_pts)
    keep &= _in_window(points_to(eval_from_ego(gt, "lidar"), center_ego)[:, :2], settings)
    to_eval = eval_from_ego(gt, frame)
    center_ego = center_ego[keep]
    mask = np.asarray(gt.box_future_mask, dtype=bool).reshape(-1, NUM_STEPS)[keep]
    return MotionGT(label=label[keep],
                    center=points_to(to_eval, center_ego)[:, :2],
                    future=gt_box_futures(gt, frame)[keep],
                    num_valid=np.cumprod(mask, axis=1).sum(axis=1))


@functools.lru_cache(maxsize=16)
def _bucket_of(settings: MotionSettings) -> dict[int, str]:
    """``settings.bucket_of()``, computed once per settings (read it, never change it)."""
    return settings.bucket_of()


@functools.lru_cache(maxsize=16)
def _class_tables(settings: MotionSettings) -> tuple[np.ndarray, np.ndarray]:
    """Per detection class id: whether it is matchable (bool (10,)) and its bucket's index in
    ``settings.buckets`` (int (10,), −1 without a bucket). Read-only; computed once per settings."""
    matchable = np.array([c in settings.matchable_classes for c in DETECTION_CLASSES])
    names = [name for name, _ in settings.buckets]
    bucket = settings.bucket_of()
    bucket_id = np.array([names.index(bucket[i]) if i in bucket else -1 for i in range(len(DETECTION_CLASSES))])
    matchable.flags.writeable = bucket_id.flags.writeable = False
    return matchable, bucket_id


def match_agents(pred_center: np.ndarray, pred_label: np.ndarray, gt_center: np.ndarray, gt_label: np.ndarray,
                 settings: MotionSettings) -> list[tuple[int, int]]:
    """Accepted (prediction, GT) index pairs of the Hungarian assignment on BEV centre distance (rule 3)."""
    if len(pred_center) == 0 or len(gt_center) == 0:
        return []
    return _match(_centre_distances(pred_center, gt_center), pred_label, gt_label, settings)


def _centre_distances(pred_center: np.ndarray, gt_center: np.ndarray) -> np.ndarray:
    """(P, G) BEV distances of the centres."""
    return np.linalg.norm(pred_center[:, None, :2] - gt_center[None, :, :2], axis=2)


def _match(dist: np.ndarray | None, pred_label: np.ndarray, gt_label: np.ndarray,
           settings: MotionSettings) -> list[tuple[int, int]]:
    """``match_agents`` from the centre distances (None: no prediction or no GT)."""
    if dist is None:
        return []
    matchable, bucket_id = _class_tables(settings)
    allowed = matchable[pred_label][:, None] & matchable[gt_label][None, :] & (dist <= settings.match_distance_m)
    if settings.class_aware:
        pb, gb = bucket_id[pred_label], bucket_id[gt_label]
        allowed &= (pb[:, None] == gb[None, :]) & (pb[:, None] >= 0)
    cost = np.where(allowed, dist, _FORBIDDEN)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c]]


def _trajectory_errors(modes: np.ndarray, future: np.ndarray, num_valid: int) -> tuple[float, float | None]:
    """(minADE over the valid prefix, minFDE or None unless all steps are valid) of one matched pair."""
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, NUM_STEPS, 2)
    if len(modes) == 0:
        raise ValueError("a matched prediction has no trajectory modes")
    err = np.linalg.norm(modes[:, :num_valid] - future[None, :num_valid], axis=2)     # (modes, n)
    ade = float(err.mean(axis=1).min())
    fde = float(err[:, NUM_STEPS - 1].min()) if num_valid == NUM_STEPS else None
    return ade, fde


def _pair_errors(trajectories, kept: np.ndarray, future: np.ndarray,
                 counted: list[tuple[int, int, str, int]]) -> list[tuple[float, float | None]]:
    """``_trajectory_errors`` of every (kept prediction p, GT g, bucket, valid steps n) in ``counted``, in that
    order. Pairs whose predictions have the same number of modes and the same n are stacked into one
    (pairs, modes, n) array: each error is reduced over the same contiguous axes as in ``_trajectory_errors``
    (norm over x, y; mean over the n steps; min over the modes), so the values are the same."""
    out: list[tuple[float, float | None] | None] = [None] * len(counted)
    groups: dict[tuple[int, int], list[int]] = {}
    modes = [np.asarray(trajectories[kept[p]], dtype=np.float64).reshape(-1, NUM_STEPS, 2) for p, _, _, _ in counted]
    for i, ((_, _, _, n), m) in enumerate(zip(counted, modes)):
        if len(m) == 0:
            raise ValueError("a matched prediction has no trajectory modes")
        groups.setdefault((len(m), n), []).append(i)
    for (_, n), idx in groups.items():
        stacked = np.stack([modes[i][:, :n] for i in idx])                         # (pairs, modes, n, 2)
        gt = np.stack([future[counted[i][1], :n] for i in idx])[:, None]             # (pairs, 1, n, 2)
        err = np.linalg.norm(stacked - gt, axis=3)                                   # (pairs, modes, n)
        ade = err.mean(axis=2).min(axis=1).tolist()
        fde = err[:, :, NUM_STEPS - 1].min(axis=1).tolist() if n == NUM_STEPS else [None] * len(idx)
        for i, a, f in zip(idx, ade, fde):
            out[i] = (a, f)
    return out


def sample_motion_counts(gt: SampleGT, pred: AgentPredictions | None, frame: str,
                         settings: MotionSettings) -> dict[str, MotionCounts]:
    """The per-bucket counts of one sample."""
    return _sample_counts_many(gt, pred, frame, (settings,))[0]


def _gt_key(settings: MotionSettings) -> tuple:
    """The settings that decide a sample's GT agents (``motion_gt``)."""
    return settings.gt_min_lidar_pts, settings.gt_window_lidar_x_m, settings.gt_window_lidar_y_m


def _sample_counts_many(gt: SampleGT, pred: AgentPredictions | None, frame: str,
                        settings_seq: Sequence[MotionSettings]) -> list[dict[str, MotionCounts]]:
    """``sample_motion_counts`` of one sample for each of ``settings_seq``; what several settings share (the GT
    agents, the kept predictions, the centre distances, each matched pair's errors) is computed once, with the
    same values (every step is elementwise or reduced per pair; ``_pair_errors``)."""
    out = []
    agents_of: dict[tuple, MotionGT] = {}
    kept_of: dict[float, tuple] = {}
    dist_of: dict[tuple, np.ndarray] = {}
    errors_of: dict[tuple, tuple[float, float | None]] = {}
    to_lidar = None
    for settings in settings_seq:
        counts = {name: MotionCounts() for name, _ in settings.buckets}
        out.append(counts)
        bucket = _bucket_of(settings)
        key = _gt_key(settings)
        agents = agents_of.get(key)
        if agents is None:
            agents = agents_of[key] = motion_gt(gt, frame, settings)
        for lab, n in zip(agents.label, agents.num_valid):
            if int(lab) in bucket and n == NUM_STEPS:
                counts[bucket[int(lab)]].num_gt += 1
        if pred is None or len(pred.score) == 0:
            continue
        found = kept_of.get(settings.score_threshold)
        if found is None:
            kept = np.flatnonzero(np.asarray(pred.score, dtype=np.float64) > settings.score_threshold)
            found = kept_of[settings.score_threshold] = (
                kept, np.asarray(pred.center, dtype=np.float64).reshape(-1, 3)[kept, :2],
                np.asarray(pred.label, dtype=np.int64).reshape(-1)[kept])
        kept, p_center, p_label = found
        dist = None
        if len(p_center) and len(agents.center):
            dist = dist_of.get((key, settings.score_threshold))
            if dist is None:
                dist = dist_of[(key, settings.score_threshold)] = _centre_distances(p_center, agents.center)
        pairs = _match(dist, p_label, agents.label, settings)

        # the matched pairs that count, in assignment order; their errors computed together per valid-prefix
        # length (once for all settings that share the GT agents and the kept predictions)
        counted = [(p, g, bucket[int(agents.label[g])], int(agents.num_valid[g])) for p, g in pairs
                   if int(agents.label[g]) in bucket and agents.num_valid[g] > 0]
        shared = (key, settings.score_threshold)
        todo = [c for c in counted if (shared, c[0], c[1]) not in errors_of]
        for c, e in zip(todo, _pair_errors(pred.trajectories, kept, agents.future, todo)):
            errors_of[(shared, c[0], c[1])] = e
        for p, g, name, _ in counted:
            ade, fde = errors_of[(shared, p, g)]
            c = counts[name]
            c.sum_ade += ade
            c.num_ade += 1
            if fde is not None:
                c.sum_fde += fde
                c.num_fde += 1
                if fde <= settings.miss_threshold_m:
                    c.num_hit += 1
                else:
                    c.num_miss += 1

        matched = np.zeros(len(kept), dtype=bool)
        matched[[p for p, _ in pairs]] = True
        unmatched = np.flatnonzero(~matched)
        if not settings.fp_outside_window and len(unmatched):
            if to_lidar is None:
                to_lidar = eval_from_ego(gt, "lidar") @ np.linalg.inv(eval_from_ego(gt, frame))
            centers = np.asarray(pred.center, dtype=np.float64).reshape(-1, 3)[kept[unmatched]]
            unmatched = unmatched[_in_window(points_to(to_lidar, centers)[:, :2], settings)]
        for p in unmatched:
            name = bucket.get(int(p_label[p]))
            if name is not None:
                counts[name].num_fp += 1
    return out


def accumulate_motion(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                      settings: MotionSettings = VAD) -> dict[str, MotionCounts]:
    """Per-bucket counts summed over all samples (``fut_valid_flag`` is not used, as VAD)."""
    return accumulate_motion_many(pairs, frame, (settings,))[0]


def accumulate_motion_many(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                           settings_seq: Sequence[MotionSettings]) -> list[dict[str, MotionCounts]]:
    """``accumulate_motion`` for each of ``settings_seq`` in one pass over the samples (the same sums, added in
    the same order; what the settings share is computed once per sample)."""
    totals = [{name: MotionCounts() for name, _ in settings.buckets} for settings in settings_seq]
    for gt, pred in pairs:
        for total, counts in zip(totals, _sample_counts_many(gt, pred, frame, settings_seq)):
            for name, c in counts.items():
                total[name].add(c)
    return totals


def evaluate_motion(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                    settings: MotionSettings = VAD) -> dict[str, dict[str, float]]:
    """``{bucket: {"epa", "min_ade", "min_fde", "miss_rate"}}`` over the samples (module docstring, rule 6)."""
    return evaluate_motion_many(pairs, frame, (settings,))[0]


def evaluate_motion_many(pairs: Sequence[tuple[SampleGT, AgentPredictions | None]], frame: str,
                         settings_seq: Sequence[MotionSettings]) -> list[dict[str, dict[str, float]]]:
    """``evaluate_motion`` for each of ``settings_seq``, in one pass over the samples (the same numbers)."""
    return [{name: c.metrics(settings.fp_weight) for name, c in total.items()}
            for settings, total in zip(settings_seq, accumulate_motion_many(pairs, frame, settings_seq))]
