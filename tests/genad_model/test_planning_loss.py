"""Planning losses on hand-made scenes (ego frame: x forward, y left, metres)."""
from __future__ import annotations

import math

import torch

from genad_model.batch import Targets
from genad_model.config import tiny
from genad_model.losses.planning import (
    boundary_terms,
    collision_terms,
    direction_terms,
    planning_loss,
)
from genad_model.trajectory_generator import TrajectoryOutput

STEPS = 6
STRAIGHT = torch.stack([torch.arange(1.0, STEPS + 1), torch.zeros(STEPS)], -1)[None]   # (1, T, 2): 1 m per step


def _line(start: tuple[float, float], yaw_deg: float, half_length: float, points: int) -> torch.Tensor:
    s = torch.linspace(-half_length, half_length, points)
    yaw = math.radians(yaw_deg)
    return torch.stack([start[0] + s * math.cos(yaw), start[1] + s * math.sin(yaw)], -1)


def test_boundary_loss_is_zero_from_the_crossing_step_on():
    x = torch.tensor([1.0, 2.0, 2.8, 2.6, 2.7, 2.9])     # crosses x = 2.5 between steps 2 and 3, then hovers
    waypoints = torch.stack([x, torch.zeros(STEPS)], -1)[None]
    boundary = _line((2.5, 0.0), 90.0, 5.0, 11)[None, None]   # x = 2.5, points every metre including y = 0
    valid = torch.ones(1, 1, dtype=torch.bool)
    terms = boundary_terms(waypoints, boundary, valid, margin_m=1.0)
    assert torch.allclose(terms, torch.tensor([[0.0, 0.5, 0.0, 0.0, 0.0, 0.0]]), atol=1e-6)

    not_crossed = boundary_terms(waypoints, boundary + torch.tensor([1.0, 0.0]), valid, margin_m=1.0)  # x = 3.5
    assert torch.allclose(not_crossed, torch.tensor([[0.0, 0.0, 0.3, 0.1, 0.2, 0.4]]), atol=1e-6)
    assert torch.equal(boundary_terms(waypoints, boundary, ~valid, margin_m=1.0), torch.zeros(1, STEPS))


def test_collision_longitudinal_and_lateral_minima():
    side = STRAIGHT[:, None] + torch.tensor([0.0, 1.0])          # 1 m to the left at every step
    far_side = STRAIGHT[:, None] + torch.tensor([0.0, 4.0])      # beyond the 3 m radius
    ahead = STRAIGHT[:, None] + torch.tensor([2.0, 0.0])         # 2 m ahead
    one = torch.ones(1, 1, dtype=torch.bool)
    margins = (3.0, 1.5)
    terms = collision_terms(STRAIGHT, side, one, 3.0, margins)
    assert torch.allclose(terms, torch.tensor([3.0, 0.5]).expand(1, STEPS, 2))   # lateral term 1.5 − 1 = 0.5
    assert torch.equal(collision_terms(STRAIGHT, far_side, one, 3.0, margins), torch.zeros(1, STEPS, 2))
    assert torch.equal(collision_terms(STRAIGHT, side, ~one, 3.0, margins), torch.zeros(1, STEPS, 2))
    both = collision_terms(STRAIGHT, torch.cat([side, ahead], 1), torch.ones(1, 2, dtype=torch.bool), 3.0, margins)
    assert torch.allclose(both, torch.tensor([3.0, 1.5]).expand(1, STEPS, 2))    # |Δx| from one, |Δy| from the other


def test_direction_loss_is_the_wrapped_yaw_difference():
    valid = torch.ones(1, 1, dtype=torch.bool)
    for lane_yaw_deg, expected_deg in ((30.0, 30.0), (150.0, 30.0), (-170.0, 10.0), (0.0, 0.0)):
        lane = _line((3.5, 0.0), lane_yaw_deg, 7.5, 31)[None, None]      # through the path, points 0.5 m apart
        terms = direction_terms(STRAIGHT, lane, valid, radius_m=2.0)
        assert torch.allclose(terms, torch.full((1, STEPS), math.radians(expected_deg)), atol=1e-5)
    assert math.isclose(math.radians(30.0), 0.5236, abs_tol=1e-4)


def test_direction_loss_zero_for_static_ego_or_distant_lane():
    lane = _line((0.3, 0.0), 30.0, 7.5, 31)[None, None]
    valid = torch.ones(1, 1, dtype=torch.bool)
    static = 0.1 * STRAIGHT                                            # 0.5 m between first and last waypoint
    assert torch.equal(direction_terms(static, lane, valid, radius_m=2.0), torch.zeros(1, STEPS))
    distant = lane + torch.tensor([0.0, 20.0])
    assert torch.equal(direction_terms(STRAIGHT, distant, valid, radius_m=2.0), torch.zeros(1, STEPS))


def _targets(ego_future: torch.Tensor, mask: torch.Tensor) -> Targets:
    empty = torch.zeros(0)
    b = ego_future.shape[0]
    return Targets(boxes=[empty] * b, labels=[empty] * b, agent_future_xy=[empty] * b, agent_future_mask=[empty] * b,
                   map_points=[empty] * b, map_labels=[empty] * b, map_closed=[empty] * b,
                   ego_future_xy=ego_future, ego_future_mask=mask)


def _no_scene(batch: int) -> dict[str, torch.Tensor]:
    return {"agent_logits": torch.full((batch, 1, 10), -9.0), "agent_xy_m": torch.zeros(batch, 1, 2),
            "map_logits": torch.full((batch, 1, 3), -9.0), "map_points_m": torch.zeros(batch, 1, 4, 2)}


def _trajectory(ego_offsets: torch.Tensor, agents: int = 1) -> TrajectoryOutput:
    b = ego_offsets.shape[0]
    return TrajectoryOutput(agent_offsets=torch.zeros(b, agents, 6, STEPS, 2), agent_mode_logits=torch.zeros(b, agents, 6),
                            ego_offsets=ego_offsets)


def test_plan_l1_only_looks_at_the_commanded_mode():
    config = tiny()
    g = torch.Generator().manual_seed(0)
    ego_future = torch.randn(2, STEPS, 2, generator=g).cumsum(1)
    mask = torch.ones(2, STEPS, dtype=torch.bool)
    mask[1, -1] = False                                  # the last step of sample 1 is not annotated
    gt_offsets = torch.diff(ego_future, dim=1, prepend=torch.zeros(2, 1, 2))
    command = torch.tensor([0, 2])
    offsets = torch.randn(2, 3, STEPS, 2, generator=g) * 10
    offsets[0, 0], offsets[1, 2] = gt_offsets[0], gt_offsets[1]
    offsets[1, 2, -1] += 100.0                           # unannotated: not penalised
    losses = planning_loss(_trajectory(offsets), command, _targets(ego_future, mask), config=config, **_no_scene(2))
    assert losses["plan.reg"].item() == 0.0

    offsets[0, 0, :, 0] += 0.5                           # commanded mode of sample 0 off by 0.5 m in x every step
    losses = planning_loss(_trajectory(offsets), command, _targets(ego_future, mask), config=config, **_no_scene(2))
    annotated = 2 * (STEPS + STEPS - 1)                  # coordinates of annotated steps
    assert math.isclose(losses["plan.reg"].item(), config.loss.plan_reg * 0.5 * STEPS / annotated, rel_tol=1e-5)


def test_planning_loss_on_a_hand_made_scene():
    config = tiny()
    ego_offsets = torch.zeros(1, 3, STEPS, 2)
    ego_offsets[0, 2, :, 0] = 1.0                        # the commanded (straight) mode: 1 m per step forward
    ego_offsets[0, :2] = 5.0                             # other commands elsewhere
    agent_logits = torch.full((1, 3, 10), -9.0)
    agent_logits[0, 0, 0] = 9.0                          # a confident car …
    agent_logits[0, 1, 8] = 9.0                          # … a confident pedestrian (not a vehicle)
    agent_logits[0, 2, 0] = -1.0                         # … an unconfident car
    agent_xy = torch.tensor([[[3.0, 1.0], [3.0, 0.0], [3.0, 0.0]]])
    trajectory = _trajectory(ego_offsets, agents=3)
    trajectory.agent_offsets[:] = 20.0                   # every mode drives away …
    trajectory.agent_offsets[0, :, 1] = 0.0              # … except mode 1, standing still, which the classifier picks
    trajectory.agent_mode_logits[0, :, 1] = 5.0

    points = 31
    divider = _line((3.5, 0.0), 30.0, 7.5, points)       # 30° to the path
    low_boundary = _line((2.5, 0.0), 90.0, 7.5, points)  # would be crossed, but not confident
    side_boundary = torch.stack([torch.linspace(-5.0, 10.0, points), torch.full((points,), -0.6)], -1)
    map_points = torch.stack([divider, low_boundary, side_boundary])[None]
    map_logits = torch.full((1, 3, 3), -9.0)
    map_logits[0, 0, 0] = 9.0
    map_logits[0, 1, 2] = -2.0
    map_logits[0, 2, 2] = 9.0

    ego_future = STRAIGHT.clone()
    losses = planning_loss(trajectory, torch.tensor([2]), _targets(ego_future, torch.ones(1, STEPS, dtype=torch.bool)),
                           agent_logits, agent_xy, map_logits, map_points, config)
    assert losses["plan.reg"].item() == 0.0
    # The car at (3, 1) vs waypoints (t, 0): |Δx| = 2, 1, 0, 1, 2 within 3 m for t = 1…5 (t = 6 is 3.16 m away).
    longitudinal = sum(max(0.0, 3.0 - abs(3 - t)) for t in range(1, 6))
    lateral = 5 * (1.5 - 1.0)
    assert math.isclose(losses["plan.collision"].item(), (longitudinal + lateral) / (2 * STEPS), rel_tol=1e-5)
    assert math.isclose(losses["plan.boundary"].item(), 1.0 - 0.6, rel_tol=1e-5)
    assert math.isclose(losses["plan.direction"].item(), config.loss.plan_direction * math.radians(30.0), rel_tol=1e-4)


def test_gradients_are_finite_for_a_static_ego():
    config = tiny()
    ego_offsets = torch.zeros(1, 3, STEPS, 2, requires_grad=True)
    scene = _no_scene(1)
    scene["map_logits"] = torch.full((1, 1, 3), 9.0)
    scene["map_points_m"] = torch.zeros(1, 1, 4, 2, requires_grad=True)   # map points exactly on the static ego
    losses = planning_loss(_trajectory(ego_offsets), torch.tensor([1]),
                           _targets(STRAIGHT.clone(), torch.ones(1, STEPS, dtype=torch.bool)), config=config, **scene)
    sum(losses.values()).backward()
    assert torch.isfinite(ego_offsets.grad).all() and torch.isfinite(scene["map_points_m"].grad).all()
