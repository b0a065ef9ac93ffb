"""Planning losses (reference 11.4): L1 imitation of the commanded ego mode, and three constraint terms on its
waypoints against the predicted scene — map-boundary overstep, collision with predicted vehicles, lane direction.

Everything is in the ego frame (x forward, y left), metres, radians. Waypoints are the cumulative sums of the
commanded mode's per-step offsets, w_1 … w_T, starting from the ego origin w_0 = (0, 0).
"""
from __future__ import annotations

import math

import torch

from genad_model.batch import Targets
from genad_model.config import GenADConfig
from genad_model.future_labels import per_step_offsets
from genad_model.losses.reduction import average_factor
from genad_model.trajectory_generator import TrajectoryOutput

VEHICLE_CLASSES = (0, 1, 2, 3, 4)   # car, truck, construction_vehicle, bus, trailer
DIVIDER, BOUNDARY = 0, 2            # indices into MAP_CLASSES
STATIC_EGO_M = 1.0                  # no direction loss when the first and last waypoints are closer than this


def collision_terms(waypoints: torch.Tensor, agent_future: torch.Tensor, agent_valid: torch.Tensor,
                    radius_m: float, margin_m: tuple[float, float]) -> torch.Tensor:
    """Per-step collision penalty (B, T, 2) = [max(0, margin_x − min |Δx|), max(0, margin_y − min |Δy|)].

    waypoints (B, T, 2); agent_future (B, A, T, 2) predicted agent positions; agent_valid (B, A) bool. Per step only
    agents within ``radius_m`` (Euclidean) of the waypoint count; the minima over |Δx| (longitudinal) and |Δy|
    (lateral) are taken separately; no agent nearby → 0.
    """
    if agent_future.shape[1] == 0:
        return waypoints.new_zeros(waypoints.shape)
    delta = (agent_future - waypoints[:, None]).abs()                                     # (B, A, T, 2)
    near = agent_valid[:, :, None] & (delta.norm(dim=-1) <= radius_m)
    closest = delta.masked_fill(~near[..., None], math.inf).min(dim=1).values              # (B, T, 2)
    margin = torch.tensor(margin_m, dtype=waypoints.dtype, device=waypoints.device)
    return (margin - closest).clamp(min=0.0)


def boundary_terms(waypoints: torch.Tensor, boundaries: torch.Tensor, boundary_valid: torch.Tensor,
                   margin_m: float) -> torch.Tensor:
    """Per-step boundary overstep penalty (B, T) = max(0, margin − distance to the nearest boundary point), zero from
    the first step whose segment w_{t−1} → w_t crosses the nearest boundary element on.

    waypoints (B, T, 2); boundaries (B, V, P, 2) polylines; boundary_valid (B, V) bool.
    """
    b, t, _ = waypoints.shape
    if boundaries.shape[1] == 0:
        return waypoints.new_zeros(b, t)
    distance = (waypoints[:, :, None, None] - boundaries[:, None]).norm(dim=-1)            # (B, T, V, P)
    distance = distance.masked_fill(~boundary_valid[:, None, :, None], math.inf)
    nearest_distance, nearest = distance.min(dim=-1).values.min(dim=-1)                    # (B, T)
    with torch.no_grad():
        points = torch.gather(boundaries, 1, nearest[..., None, None].expand(-1, -1, *boundaries.shape[2:]))
        start = torch.cat([waypoints.new_zeros(b, 1, 2), waypoints[:, :-1]], dim=1)
        crossed = _segments_cross(start[:, :, None], waypoints[:, :, None], points[:, :, :-1], points[:, :, 1:]).any(-1)
        crossed = (crossed & torch.isfinite(nearest_distance)).cummax(dim=1).values
    penalty = (margin_m - nearest_distance).clamp(min=0.0)
    return penalty.masked_fill(crossed, 0.0)


def direction_terms(waypoints: torch.Tensor, dividers: torch.Tensor, divider_valid: torch.Tensor,
                    radius_m: float) -> torch.Tensor:
    """Per-step lane-direction penalty (B, T) = |ego yaw − lane yaw| wrapped into [0, π/2] (direction-agnostic).

    Lane yaw: the segment from the nearest divider point k to k + 1 (k − 1 at the last point); ego yaw: from w_t to
    w_{t+1} (the last step copies the previous one). Zero where the nearest divider point is farther than
    ``radius_m`` and for a static ego (first and last waypoints closer than 1 m). dividers (B, V, P, 2); divider_valid
    (B, V) bool.
    """
    b, t, _ = waypoints.shape
    v, p = dividers.shape[1:3]
    if v == 0 or t < 2:
        return waypoints.new_zeros(b, t)
    distance = (waypoints[:, :, None, None] - dividers[:, None]).norm(dim=-1)              # (B, T, V, P)
    distance = distance.masked_fill(~divider_valid[:, None, :, None], math.inf)
    nearest_distance, flat = distance.flatten(2).min(dim=-1)                               # (B, T)
    element, point = flat // p, flat % p
    lane = torch.gather(dividers, 1, element[..., None, None].expand(-1, -1, p, 2))        # (B, T, P, 2)
    other = torch.where(point < p - 1, point + 1, point - 1)
    here = torch.gather(lane, 2, point[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    there = torch.gather(lane, 2, other[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    lane_yaw = _yaw(there - here)
    steps = waypoints[:, 1:] - waypoints[:, :-1]
    ego_yaw = _yaw(torch.cat([steps, steps[:, -1:]], dim=1))
    difference = torch.remainder(ego_yaw - lane_yaw + math.pi / 2, math.pi) - math.pi / 2
    moving = (waypoints[:, -1] - waypoints[:, 0]).norm(dim=-1) >= STATIC_EGO_M
    active = (nearest_distance <= radius_m) & moving[:, None]
    return difference.abs() * active


def planning_loss(trajectory: TrajectoryOutput, command: torch.Tensor, targets: Targets, agent_logits: torch.Tensor,
                  agent_xy_m: torch.Tensor, map_logits: torch.Tensor, map_points_m: torch.Tensor,
                  config: GenADConfig) -> dict[str, torch.Tensor]:
    """``{"plan.reg", "plan.boundary", "plan.collision", "plan.direction"}``, each weighted by ``config.loss``.

    command (B,) long (0 right, 1 left, 2 straight) selects the ego mode; agent_logits (B, A, K) and agent_xy_m
    (B, A, 2) are the last detection layer's outputs; map_logits (B, V, C), map_points_m (B, V, P, 2) the last map
    layer's. Each term is a sum over the batch divided by a global count (``average_factor``: averaged over
    processes, ≥ 1): reg by the annotated offset coordinates (2 per annotated step pair), boundary and direction by
    the annotated steps, collision by 2 × the annotated steps. In one process that is the mean over the batch's
    annotated steps; under DDP, gradient averaging then gives the global sum over the global count.
    """
    loss_cfg = config.loss
    b = trajectory.ego_offsets.shape[0]
    if tuple(command.shape) != (b,):
        raise ValueError(f"command must have shape ({b},), got {tuple(command.shape)}")
    pred = trajectory.ego_offsets[torch.arange(b, device=command.device), command]         # (B, T, 2)
    gt_offsets, offset_mask = per_step_offsets(targets.ego_future_xy.to(pred.dtype), targets.ego_future_mask)
    step_mask = targets.ego_future_mask.to(pred.dtype)
    reg = ((pred - gt_offsets).abs() * offset_mask[..., None]).sum() / average_factor(2 * offset_mask.sum(),
                                                                                       pred.device)
    waypoints = pred.cumsum(dim=1)

    agent_scores, agent_labels = agent_logits.sigmoid().max(dim=-1)
    vehicles = torch.zeros_like(agent_labels, dtype=torch.bool)
    for cls in VEHICLE_CLASSES:
        vehicles |= agent_labels == cls
    agent_valid = vehicles & (agent_scores >= loss_cfg.score_threshold)
    best = trajectory.agent_mode_logits.argmax(dim=-1)                                      # (B, A)
    index = best[..., None, None, None].expand(-1, -1, 1, *trajectory.agent_offsets.shape[-2:])
    agent_future = torch.gather(trajectory.agent_offsets, 2, index).squeeze(2).cumsum(dim=2) + agent_xy_m[:, :, None]
    collision = collision_terms(waypoints, agent_future, agent_valid, loss_cfg.plan_collision_radius_m,
                                loss_cfg.plan_collision_margin_m)

    map_scores, map_labels = map_logits.sigmoid().max(dim=-1)
    confident = map_scores >= loss_cfg.score_threshold
    boundary = boundary_terms(waypoints, map_points_m, confident & (map_labels == BOUNDARY),
                              loss_cfg.plan_boundary_margin_m)
    direction = direction_terms(waypoints, map_points_m, confident & (map_labels == DIVIDER),
                                loss_cfg.plan_direction_radius_m)
    steps = average_factor(step_mask.sum(), pred.device)
    losses = {
        "plan.reg": loss_cfg.plan_reg * reg,
        "plan.boundary": loss_cfg.plan_boundary * (boundary * step_mask).sum() / steps,
        "plan.collision": loss_cfg.plan_collision * (collision * step_mask[..., None]).sum() / (2 * steps),
        "plan.direction": loss_cfg.plan_direction * (direction * step_mask).sum() / steps,
    }
    return {name: torch.nan_to_num(value) for name, value in losses.items()}


def _yaw(vector: torch.Tensor) -> torch.Tensor:
    """atan2 of (…, 2) vectors; zero-length vectors give 0 with a zero (not NaN) gradient."""
    length = vector.norm(dim=-1, keepdim=True)
    safe = torch.where(length > 1e-6, vector, torch.tensor([1.0, 0.0], dtype=vector.dtype, device=vector.device))
    return torch.atan2(safe[..., 1], safe[..., 0])


def _segments_cross(p: torch.Tensor, q: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Segments p→q and a→b (broadcast (…, 2)) intersect (touching counts, collinear overlap does not) → (…) bool."""
    def cross(o, u, w):
        return (u[..., 0] - o[..., 0]) * (w[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (w[..., 0] - o[..., 0])
    d1, d2 = cross(a, b, p), cross(a, b, q)
    d3, d4 = cross(p, q, a), cross(p, q, b)
    collinear = (d1 == 0) & (d2 == 0)
    return (d1 * d2 <= 0) & (d3 * d4 <= 0) & ~collinear
