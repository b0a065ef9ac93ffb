"""Collection of the per-sample inputs, batched over samples: plans, GT paths, obstacles, road boundaries.

* **Obstacles**: ``vad_current_propagated`` — boxes annotated *now* (≥ ``min_points`` LiDAR points, centre
  strictly inside the LiDAR-frame window ``agent_window_lidar`` = x ∈ (−15, 15), y ∈ (−30, 30), the window
  applied to centres transformed into the LiDAR frame whatever the evaluation frame), moved along their own
  future poses (``box_future_poses`` at their heights ``box_future_z``, moved into the evaluation frame in
  3-D), present while their future mask is 1 (prefix-contiguous);
  ``future_annotations`` — the boxes annotated at each future keyframe (``SampleGT.future_boxes``). Both keep
  only ``obstacle_categories`` (nuScenes category names; VAD's: docs/evaluation.md, quirk Q1).
* **Road boundary** (BEV-Planner "plus", strict): the GT map polylines of class boundary of the map
  ``boundary_map`` names (BEV-Planner: vectorised on its own patch, ``map_bevplanner_*``; strict: the shards'
  large ego-frame map, ``map_*``), resampled to ``boundary_resample_pts`` points by arc length (BEV-Planner: 20; strict: the raw polylines),
  cut into segments.
* **Samples** (docs/evaluation.md, quirk Q6): ``valid_samples`` ``full_future`` keeps only samples with all 6
  future steps (VAD/GenAD/BEV-Planner ``fut_valid_flag``); ``all`` keeps every sample (UniAD). With
  ``future_annotations`` obstacles a step whose keyframe has no annotations (``future_boxes[k] is None``) is
  invalid like a step without ego future.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from genad_data.classes import CATEGORIES
from genad_data.polylines import resample_polylines
from genad_eval.planning.settings import NUM_STEPS, PlanningSettings

_CATEGORY_INDEX: Final[dict[str, int]] = {c: i for i, c in enumerate(CATEGORIES)}


@dataclass
class _Inputs:
    tokens: tuple
    pred: np.ndarray             # (S, 6, 2) eval frame
    gt: np.ndarray               # (S, 6, 2)
    step_valid: np.ndarray       # (S, 6)
    gt_yaw: np.ndarray           # (S, 6) ego yaw in the eval frame
    offset: np.ndarray           # (S,) box centre ahead of the reference point
    ob_sample: np.ndarray        # (M,)
    ob_step: np.ndarray          # (M,)
    ob_center: np.ndarray        # (M, 2) eval frame
    ob_yaw: np.ndarray           # (M,)
    ob_length: np.ndarray
    ob_width: np.ndarray
    seg_sample: np.ndarray       # (G,)
    seg: np.ndarray              # (G, 2, 2) eval frame


def _box_filter(settings, category_ids: np.ndarray, lidar, radar, vis) -> np.ndarray:
    """(n,) the boxes ``settings`` counts as obstacles: category (ids of ``_category_ids``), points, visibility."""
    allowed = np.zeros(len(CATEGORIES) + 1, bool)                 # the last entry: a name not in CATEGORIES
    allowed[[_CATEGORY_INDEX[c] for c in settings.obstacle_categories]] = True
    keep = allowed[category_ids]
    if settings.min_points > 0:
        n = lidar + (radar if settings.points_include_radar else 0)
        keep &= n >= settings.min_points
    if settings.skip_low_visibility:
        keep &= vis != 1
    return keep


def _cat(arrays, shape, dtype=float):
    return np.concatenate(arrays).astype(dtype, copy=False) if arrays else np.zeros((0,) + shape, dtype)


def _category_ids(categories: list) -> np.ndarray:
    """(n,) index of each category name in ``CATEGORIES``, -1 for a name that is not one."""
    try:
        return np.fromiter(map(_CATEGORY_INDEX.__getitem__, categories), np.int64, len(categories))
    except KeyError:
        return np.fromiter((_CATEGORY_INDEX.get(c, -1) for c in categories), np.int64, len(categories))


class Gathered:
    """The per-sample inputs of every pair (GT, plan), batched once for any number of settings (``_collect``
    takes the samples and boxes a settings keeps from here: row selections, the same values as gathering those
    samples alone). S samples, B boxes annotated now, F future-keyframe boxes (gathered on first use)."""

    def __init__(self, pairs):
        self.pairs = list(pairs)
        g = [gt for gt, _ in self.pairs]
        S = len(g)
        self.gts = g
        self.ego_mask = np.array([x.ego_future_mask for x in g], bool).reshape(S, NUM_STEPS)
        self.lidar2ego = np.array([x.lidar2ego for x in g], float).reshape(S, 4, 4)
        self.poses = np.array([x.ego_future_poses for x in g], float).reshape(S, NUM_STEPS, 3)
        self.future = np.array([x.future_ego2ego for x in g], float).reshape(S, NUM_STEPS, 4, 4)
        counts = np.array([len(x.box_category) for x in g], np.int64)
        self.box_sample = np.repeat(np.arange(S), counts)                                     # (B,)
        self.box_category = _category_ids([c for x in g for c in x.box_category])
        self.box_lidar = _cat([x.box_num_lidar_pts for x in g], (), np.int64)
        self.box_radar = _cat([x.box_num_radar_pts for x in g], (), np.int64)
        self.box_visibility = _cat([x.box_visibility for x in g], (), np.int64)
        self.box_center = _cat([x.box_center for x in g], (3,))
        self.box_future_poses = _cat([x.box_future_poses for x in g], (NUM_STEPS, 3))
        self.box_future_z = _cat([x.box_future_z for x in g], (NUM_STEPS,))
        self.box_future_mask = _cat([x.box_future_mask for x in g], (NUM_STEPS,), bool)
        self.box_size = _cat([x.box_size_wlh for x in g], (3,))
        self._future_boxes = None

    def has_future_boxes(self) -> np.ndarray:
        """(S, 6) whether the keyframe of each future step has annotations (``future_boxes[k] is not None``)."""
        return self.future_boxes()[0]

    def future_boxes(self) -> tuple:
        """(has (S, 6), then per future box with annotations (F,): sample, step, category id, LiDAR and radar
        points, visibility, centre (F, 3), yaw, size (F, 3)), in sample then step order."""
        if self._future_boxes is None:
            S = len(self.gts)
            has = np.array([[fb is not None for fb in x.future_boxes] for x in self.gts], bool).reshape(S, NUM_STEPS)
            refs = [(i, k, fb) for i, x in enumerate(self.gts) for k, fb in enumerate(x.future_boxes)
                    if fb is not None and len(fb.category)]
            counts = np.array([len(fb.category) for _, _, fb in refs], np.int64)
            self._future_boxes = (
                has, np.repeat(np.array([r[0] for r in refs], np.int64), counts),
                np.repeat(np.array([r[1] for r in refs], np.int64), counts),
                _category_ids([c for _, _, fb in refs for c in fb.category]),
                _cat([fb.num_lidar_pts for *_, fb in refs], (), np.int64),
                _cat([fb.num_radar_pts for *_, fb in refs], (), np.int64),
                _cat([fb.visibility for *_, fb in refs], (), np.int64), _cat([fb.center for *_, fb in refs], (3,)),
                _cat([fb.yaw for *_, fb in refs], ()), _cat([fb.size_wlh for *_, fb in refs], (3,)))
        return self._future_boxes


def _plans(pairs: list) -> np.ndarray:
    """(S, 6, 2) the plans of ``pairs`` (GT, plan); ValueError naming the first sample whose plan is missing or
    not a finite (6, 2) array. All at once where every plan is valid (the usual case), else plan by plan."""
    plans = [plan for _, plan in pairs]
    if not any(plan is None for plan in plans):
        try:
            stacked = np.array(plans, float)
        except (TypeError, ValueError):
            stacked = None
        if stacked is not None and stacked.shape == (len(plans), NUM_STEPS, 2) and np.isfinite(stacked).all():
            return stacked
    preds = []
    for gt, plan in pairs:
        if plan is None:
            raise ValueError(f"sample {gt.token}: no planned path")
        plan = np.asarray(plan, float)
        if plan.shape != (NUM_STEPS, 2) or not np.isfinite(plan).all():
            raise ValueError(f"sample {gt.token}: plan must be a finite (6, 2) array, got {plan.shape}")
        preds.append(plan)
    return np.array(preds, float).reshape(len(preds), NUM_STEPS, 2)


def _collect(pairs, frame: str, settings: PlanningSettings, gathered: Gathered | None = None) -> _Inputs:
    """The inputs of the samples ``settings`` scores (``gathered``: ``Gathered(pairs)``, shared by several
    settings)."""
    g = gathered if gathered is not None else Gathered(pairs)
    future_mode = settings.obstacles == "future_annotations"
    valid_all = g.ego_mask & g.has_future_boxes() if future_mode else g.ego_mask
    chosen = np.flatnonzero(valid_all.all(axis=1)) if settings.valid_samples == "full_future" else \
        np.arange(len(g.gts))
    S = len(chosen)
    pred = _plans([g.pairs[i] for i in chosen.tolist()])
    gts = [g.gts[i] for i in chosen.tolist()]
    tokens = tuple(x.token for x in gts)
    step_valid = valid_all[chosen]
    lidar2ego = g.lidar2ego[chosen]
    poses = g.poses[chosen]
    ego_from = np.linalg.inv(lidar2ego) if frame == "lidar" else None     # eval_from_ego per sample

    # GT path of the reference point in full 3-D (as genad_eval.frames.gt_plan_path, vectorised)
    future = g.future[chosen]
    ref = lidar2ego[:, :, 3] if frame == "lidar" else np.tile([0.0, 0.0, 0.0, 1.0], (S, 1))
    path_ego = np.einsum("skij,sj->ski", future, ref)[..., :3]
    if frame == "lidar":
        path = (np.einsum("sij,skj->ski", ego_from[:, :3, :3], path_ego) + ego_from[:, None, :3, 3])[..., :2]
        yaw_off = np.arctan2(ego_from[:, 1, 0], ego_from[:, 0, 0])
    else:
        path, yaw_off = path_ego[..., :2], np.zeros(S)
    gt_path = np.where(g.ego_mask[chosen][..., None], path, 0.0)
    gt_yaw = poses[..., 2] + yaw_off[:, None]
    offset = settings.box_offset_m + (lidar2ego[:, 0, 3] if frame == "ego" else np.zeros(S))
    new_index = np.full(len(g.gts) + 1, -1, np.int64)           # sample of ``g`` → its row here (-1: not scored)
    new_index[chosen] = np.arange(S)

    # obstacles
    if future_mode:
        _, f_sample, f_step, f_cat, f_lidar, f_radar, f_vis, f_center, f_yaw, f_size = g.future_boxes()
        row = new_index[f_sample]
        rows = np.flatnonzero(row >= 0)
        rows = rows[step_valid[row[rows], f_step[rows]]]
        keep = _box_filter(settings, f_cat[rows], f_lidar[rows], f_radar[rows], f_vis[rows])
        rows = rows[keep]
        c3, yaw, size = f_center[rows], f_yaw[rows], f_size[rows]
        ob_sample, ob_step = row[rows], f_step[rows]
    else:
        rows = np.flatnonzero(new_index[g.box_sample] >= 0)
        box_sample = new_index[g.box_sample[rows]]
        keep = _box_filter(settings, g.box_category[rows], g.box_lidar[rows], g.box_radar[rows],
                           g.box_visibility[rows])
        center = g.box_center[rows]
        if settings.agent_window_lidar is not None and len(center):
            x0, x1, y0, y1 = settings.agent_window_lidar
            inv = np.linalg.inv(lidar2ego)[box_sample]
            cl = np.einsum("mij,mj->mi", inv[:, :2, :3], center) + inv[:, :2, 3]
            keep &= (cl[:, 0] > x0) & (cl[:, 0] < x1) & (cl[:, 1] > y0) & (cl[:, 1] < y1)
        kept = rows[keep]
        fpose = g.box_future_poses[kept]
        fz = g.box_future_z[kept]
        fmask = g.box_future_mask[kept]
        fmask = np.cumprod(fmask, axis=1).astype(bool) & step_valid[box_sample[keep]]   # prefix-contiguous
        bi, ob_step = np.nonzero(fmask)
        size = g.box_size[kept][bi]
        c3 = np.concatenate([fpose[bi, ob_step, :2], fz[bi, ob_step, None]], axis=1)
        yaw = fpose[bi, ob_step, 2]
        ob_sample = box_sample[keep][bi]
    if frame == "lidar" and len(ob_sample):
        m = ego_from[ob_sample]
        ob_c = np.einsum("mij,mj->mi", m[:, :2, :3], c3) + m[:, :2, 3]
        yaw = yaw + yaw_off[ob_sample]
    else:
        ob_c = c3[:, :2]

    # road boundaries
    seg, seg_sample = np.zeros((0, 2, 2)), np.zeros(0, np.int64)
    if settings.boundary:
        lines, line_sample = [], []
        for i, x in enumerate(gts):
            classes, polylines = ((x.map_bevplanner_class, x.map_bevplanner_points)
                                  if settings.boundary_map == "bevplanner" else (x.map_class, x.map_points))
            for cls, pts in zip(classes, polylines):
                if int(cls) == 2 and len(pts) >= 2:
                    lines.append(np.asarray(pts, float)[:, :2])
                    line_sample.append(i)
        if lines:
            if settings.boundary_resample_pts:
                res = resample_polylines(lines, settings.boundary_resample_pts)
                seg = np.stack([res[:, :-1], res[:, 1:]], axis=2).reshape(-1, 2, 2)
                seg_sample = np.repeat(np.array(line_sample, np.int64), settings.boundary_resample_pts - 1)
            else:
                seg = np.concatenate([np.stack([p[:-1], p[1:]], axis=1) for p in lines])
                seg_sample = np.repeat(np.array(line_sample, np.int64), [len(p) - 1 for p in lines])
        if frame == "lidar" and len(seg_sample):
            m = ego_from[seg_sample]
            seg = np.einsum("mij,mkj->mki", m[:, :2, :2], seg) + m[:, None, :2, 3]
    return _Inputs(tokens, pred, gt_path, step_valid, gt_yaw, offset, ob_sample.astype(np.int64),
                   ob_step.astype(np.int64), ob_c, yaw, size[:, 1], size[:, 0], seg_sample, seg)
