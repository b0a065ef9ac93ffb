"""One-to-one assignment of predictions to ground truth (Hungarian, per sample) for detection and map.

Detection cost = ``det_match_cls`` · focal cost + ``det_match_box`` · L1 over the first 8 code channels
(x, y, log w, log l, z, log h, sin, cos) between predicted codes and ``encode_boxes(GT)``; the centres are in
metres on both sides (velocity does not enter the cost). Map cost = ``map_match_cls`` · focal cost
+ ``map_match_pts`` · min over the GT's equivalent orderings of the L1 distance between the flattened
normalised (x̂, ŷ) points; the ordering achieving the minimum is the target ordering.
"""
from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment

from genad_model.box_coding import encode_boxes
from genad_model.config import LossConfig
from genad_model.losses.focal import focal_cost

MATCH_CODE_CHANNELS = 8
ORDERING_SENTINEL = -10000.0   # coordinate of padded (invalid) orderings


def hungarian(cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Minimum-cost one-to-one assignment: cost (Nq, Ng) → (pred_idx, gt_idx), each (min(Nq, Ng),) long on
    ``cost.device``, sorted by pred_idx."""
    if cost.dim() != 2:
        raise ValueError(f"cost must be (Nq, Ng), got {tuple(cost.shape)}")
    if cost.numel() == 0:
        empty = torch.zeros(0, dtype=torch.long, device=cost.device)
        return empty, empty.clone()
    values = cost.detach().cpu().double()
    if not torch.isfinite(values).all():
        raise ValueError("cost contains non-finite entries")
    rows, cols = linear_sum_assignment(values.numpy())
    return (torch.as_tensor(rows, dtype=torch.long, device=cost.device),
            torch.as_tensor(cols, dtype=torch.long, device=cost.device))


def detection_cost(cls_logits: torch.Tensor, box_codes: torch.Tensor, gt_boxes: torch.Tensor,
                   gt_labels: torch.Tensor, loss: LossConfig) -> torch.Tensor:
    """cls_logits (Q, K), box_codes (Q, 10), gt_boxes (N, 9), gt_labels (N,) → cost (Q, N)."""
    cls = focal_cost(cls_logits, gt_labels, loss.focal_alpha, loss.focal_gamma)
    gt_codes = encode_boxes(gt_boxes)
    box = torch.cdist(box_codes[:, :MATCH_CODE_CHANNELS], gt_codes[:, :MATCH_CODE_CHANNELS], p=1)
    return loss.det_match_cls * cls + loss.det_match_box * box


def match_detections(cls_logits: torch.Tensor, box_codes: torch.Tensor, gt_boxes: torch.Tensor,
                     gt_labels: torch.Tensor, loss: LossConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """One sample's assignment (query indices, GT indices); see ``detection_cost`` for the shapes."""
    with torch.no_grad():
        return hungarian(detection_cost(cls_logits.float(), box_codes.float(), gt_boxes.float(), gt_labels, loss))


#: Normalised L1 by which each later equivalent ordering must beat an earlier one to be chosen (see map_cost).
ORDERING_TIE_BREAK = 1e-5


def ordering_indices(points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Index tables (2P, P) of the equivalent orderings: for an open polyline rows 0 (forward) and 1
    (reversed); for a closed ring rows k < P = forward start at point k, rows P + k = reversed start at k."""
    j = torch.arange(points)
    k = torch.arange(points)[:, None]
    ring = torch.cat([(k + j) % points, (k - j) % points])
    line = torch.zeros_like(ring)
    line[0], line[1] = j, j.flip(0)
    return line, ring


def map_orderings(points: torch.Tensor, closed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The permutation-equivalent targets of V polylines: points (V, P, 2), closed (V,) bool (a ring's first point
    is not repeated at the end) → orderings (V, 2P, P, 2) and valid (V, 2P) bool. Open lines have 2 valid
    orderings, rings 2P (every cyclic shift, both directions); invalid slots hold ``ORDERING_SENTINEL``."""
    if points.dim() != 3 or points.shape[-1] != 2:
        raise ValueError(f"points must be (V, P, 2), got {tuple(points.shape)}")
    if closed.shape != points.shape[:1]:
        raise ValueError(f"closed must be ({points.shape[0]},), got {tuple(closed.shape)}")
    v, p, _ = points.shape
    line, ring = (t.to(points.device) for t in ordering_indices(p))
    closed = closed.to(device=points.device, dtype=torch.bool)
    index = torch.where(closed[:, None, None], ring, line)                         # (V, 2P, P)
    gathered = torch.gather(points[:, None].expand(v, 2 * p, p, 2), 2, index[..., None].expand(-1, -1, -1, 2))
    valid = closed[:, None] | (torch.arange(2 * p, device=points.device) < 2)[None]
    orderings = torch.where(valid[:, :, None, None], gathered, gathered.new_tensor(ORDERING_SENTINEL))
    return orderings, valid


def map_cost(cls_logits: torch.Tensor, points_hat: torch.Tensor, gt_orderings_hat: torch.Tensor,
             gt_valid: torch.Tensor, gt_labels: torch.Tensor, loss: LossConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """cls_logits (V, C), points_hat (V, P, 2) normalised, gt_orderings_hat (N, S, P, 2) normalised,
    gt_valid (N, S), gt_labels (N,) → cost (V, N) and the best ordering (V, N) long."""
    v, n, s = points_hat.shape[0], gt_orderings_hat.shape[0], gt_orderings_hat.shape[1]
    cls = focal_cost(cls_logits, gt_labels, loss.focal_alpha, loss.focal_gamma)
    distance = torch.cdist(points_hat.flatten(1), gt_orderings_hat.flatten(2).flatten(0, 1), p=1).view(v, n, s)
    distance = distance.masked_fill(~gt_valid[None], float("inf"))
    # Equivalent orderings often tie exactly (e.g. a collapsed prediction is as far from a line as from its
    # reverse); rounding would then decide, and differ between batch sizes or processes. A bias of
    # ORDERING_TIE_BREAK per ordering index makes the lowest index win a near-tie; the chosen cost is unbiased.
    bias = torch.arange(s, device=distance.device, dtype=distance.dtype) * ORDERING_TIE_BREAK
    ordering = (distance + bias).argmin(-1)
    pts = torch.gather(distance, -1, ordering[..., None]).squeeze(-1)
    return loss.map_match_cls * cls + loss.map_match_pts * pts, ordering


def match_map(cls_logits: torch.Tensor, points_hat: torch.Tensor, gt_orderings_hat: torch.Tensor,
              gt_valid: torch.Tensor, gt_labels: torch.Tensor,
              loss: LossConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One sample's assignment (query indices, GT indices, chosen ordering of each pair); see ``map_cost``."""
    with torch.no_grad():
        cost, ordering = map_cost(cls_logits.float(), points_hat.float(), gt_orderings_hat.float(), gt_valid,
                                  gt_labels, loss)
        pred_idx, gt_idx = hungarian(cost)
        return pred_idx, gt_idx, ordering[pred_idx, gt_idx]
