"""The vectorised per-sample, per-step engine: :func:`score_planning` → :class:`PlanningScores`,
:func:`evaluate_planning` → the metric dict.

Everything is evaluated in the predictions' frame (``"lidar"``: the LiDAR origin's path in the LIDAR_TOP frame,
as VAD/GenAD/UniAD plan; ``"ego"``: the ego (rear-axle) origin's path in the ego frame; docs/evaluation.md,
"Frames"). **Masks and denominators** (docs/evaluation.md, quirks Q6 and Q7): with ``mask_gt_collisions`` the
prediction's indicator is forced to 0 at steps where the GT path's footprint already hits (the step stays in
the denominator); under ``valid_samples='all'`` L2 is masked (0 at missing steps) and missing steps count as
GT-collided (UniAD's 255-filled grid), i.e. 0, both still in the denominators.

6019 synthetic samples with 40 boxes now and per future keyframe: ≈ 5–6 s for the five presets together on
one core.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from genad_data.frames import wrap_angle
from genad_eval.ground_truth import SampleGT
from genad_eval.planning.aggregate import aggregate, l2_errors, masked_indicators
from genad_eval.planning.footprints import _Footprints
from genad_eval.planning.geometry import (_to_native, box_corners_2d, displacement_headings, native_frame,
                                          path_yaw_headings)
from genad_eval.planning.hits import _exact_hits, _grid_hits
from genad_eval.planning.inputs import Gathered, _collect
from genad_eval.planning.rasterisers import _fill, _line, _vertex_pixels
from genad_eval.planning.settings import NUM_STEPS, PlanningSettings


@dataclass(frozen=True)
class PlanningScores:
    """Per-sample breakdown of one protocol (scored samples only, in input order)."""

    settings: PlanningSettings
    frame: str
    tokens: tuple[str, ...]            # (S,) tokens of the scored samples
    step_valid: np.ndarray             # (S, 6) bool
    l2: np.ndarray                     # (S, 6) per-step L2 (0 at invalid steps)
    pred_collision_raw: np.ndarray     # (S, 6) bool: the prediction's footprint hits an obstacle
    gt_collision: np.ndarray           # (S, 6) bool: the GT footprint hits (True at invalid steps)
    collision: np.ndarray              # (S, 6) float: the masked per-step indicator that is scored
    pred_boundary_raw: np.ndarray | None = None
    gt_boundary: np.ndarray | None = None
    boundary: np.ndarray | None = None

    def metrics(self) -> dict[str, float]:
        """The aggregated metric dict (:func:`genad_eval.planning.aggregate.aggregate`)."""
        return aggregate(self.l2, self.collision, self.boundary)


def score_planning(pairs: Sequence[tuple[SampleGT, np.ndarray]], frame: str,
                   settings: PlanningSettings, gathered: Gathered | None = None) -> PlanningScores:
    """Per-sample, per-step L2 / collision / boundary arrays of ``pairs`` (GT, predicted plan (6, 2) in
    ``frame``) under ``settings``; ``gathered``: ``Gathered(pairs)``, to share between settings."""
    if frame not in ("ego", "lidar"):
        raise ValueError(f"unknown frame {frame!r}")
    inp = _collect(pairs, frame, settings, gathered)
    S = len(inp.tokens)
    masked_l2 = settings.valid_samples == "all"
    l2 = l2_errors(inp.pred, inp.gt, inp.step_valid if masked_l2 else None)
    tokens = inp.tokens
    if S == 0:
        z = np.zeros((0, NUM_STEPS))
        return PlanningScores(settings, frame, tokens, z.astype(bool), z, z.astype(bool), z.astype(bool), z,
                              *((z.astype(bool), z.astype(bool), z) if settings.boundary else (None, None, None)))

    nf = native_frame(frame, settings.raster)
    pred_n = _to_native(nf, inp.pred)
    gt_n = _to_native(nf, inp.gt)
    if settings.box_heading == "fixed":
        psi_pred = psi_gt = np.zeros((S, NUM_STEPS))
    elif settings.box_heading == "displacement":
        psi_pred = displacement_headings(pred_n, nf.forward, settings.heading_min_step_m)
        psi_gt = displacement_headings(gt_n, nf.forward, settings.heading_min_step_m)
    else:
        psi_pred = path_yaw_headings(pred_n, nf.forward, settings.heading_min_step_m)
        fwd_angle = 0.0 if frame == "ego" else math.pi / 2
        psi_gt = wrap_angle(inp.gt_yaw - fwd_angle)

    # footprints: pred then GT, valid steps only
    s_idx, k_idx = np.nonzero(inp.step_valid)
    nv = len(s_idx)
    points = np.concatenate([pred_n[s_idx, k_idx], gt_n[s_idx, k_idx]])
    psi = np.concatenate([psi_pred[s_idx, k_idx], psi_gt[s_idx, k_idx]])
    offset = np.concatenate([inp.offset[s_idx], inp.offset[s_idx]])
    fp_sample = np.concatenate([s_idx, s_idx])
    fp_key = fp_sample * NUM_STEPS + np.concatenate([k_idx, k_idx])
    fps = _Footprints(settings, nf, points, psi, offset)

    ob_key = inp.ob_sample * NUM_STEPS + inp.ob_step
    ob_c = _to_native(nf, inp.ob_center)
    corners = box_corners_2d(ob_c, inp.ob_yaw + nf.yaw_offset, inp.ob_length, inp.ob_width)
    seg = _to_native(nf, inp.seg)
    if settings.raster == "exact":
        hits = _exact_hits(fps, fp_key, corners, ob_key)
        bhits = _exact_hits(fps, fp_sample, seg, inp.seg_sample) if settings.boundary else None
    else:
        hits = _grid_hits(fps, fp_key, _vertex_pixels(settings, corners), ob_key, _fill)
        if settings.boundary:
            seg_px = np.clip(_vertex_pixels(settings, seg), 0, settings.grid_cells - 1)
            bhits = _grid_hits(fps, fp_sample, seg_px, inp.seg_sample, _line)
        else:
            bhits = None

    def unpack(h):
        pred_hit = np.zeros((S, NUM_STEPS), bool)
        gt_hit = ~inp.step_valid.copy()                  # invalid steps: GT-collided (UniAD's 255 grid)
        pred_hit[s_idx, k_idx] = h[:nv]
        gt_hit[s_idx, k_idx] = h[nv:]
        ind = masked_indicators(pred_hit, gt_hit, inp.step_valid, settings.mask_gt_collisions)
        return pred_hit, gt_hit, ind

    pc, gc, col = unpack(hits)
    if bhits is not None:
        pb, gb, bnd = unpack(bhits)
    else:
        pb = gb = bnd = None
    return PlanningScores(settings, frame, tokens, inp.step_valid, l2, pc, gc, col, pb, gb, bnd)


def evaluate_planning(pairs: Sequence[tuple[SampleGT, np.ndarray]], frame: str,
                      settings: PlanningSettings) -> dict[str, float]:
    """L2 / collision (/ boundary) metrics of the predicted plans (6, 2) in ``frame`` ('ego' | 'lidar') under
    ``settings``: ``l2_at_Ts``, ``l2_upto_Ts``, ``collision_{at,upto,any}_Ts`` (and ``boundary_*``) for
    T = 1, 2, 3 and ``avg``, plus ``samples``. Use :func:`score_planning` for the per-sample breakdown."""
    return score_planning(pairs, frame, settings).metrics()


def evaluate_planning_many(pairs: Sequence[tuple[SampleGT, np.ndarray]], frame: str,
                           settings: Sequence[PlanningSettings]) -> list[dict[str, float]]:
    """``evaluate_planning`` of each settings (the same values), with the per-sample inputs gathered once
    (``Gathered``: about half of the work of one settings on a val-sized set)."""
    gathered = Gathered(pairs)
    return [score_planning(pairs, frame, st, gathered).metrics() for st in settings]
