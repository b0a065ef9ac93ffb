"""Ground-truth futures aligned with the instance tokens, the input of the posterior encoder (clean 15.5).

Instance token layout (N = A·M + 1): row ``a·M + m`` is agent query a, mode m; row N − 1 is the ego.
Each token's label has F = 3T + 1 features (ego frame, metres):

- ``[0, 2T)``: per-step offsets (dx_1, dy_1, …, dx_T, dy_T), zero where the step is not annotated;
- ``[2T, 3T)``: the step mask (1.0 = annotated);
- ``3T``: the "no GT" flag, 1.0 for agent queries without a matched ground-truth agent (all else zero).
"""
from __future__ import annotations

import torch

from genad_model.batch import Targets
from genad_model.config import GenADConfig


def future_label_dim(config: GenADConfig) -> int:
    """F, the per-token width of ``future_labels``: 3T + 1."""
    return 3 * config.trajectory.steps + 1


def per_step_offsets(positions: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Future positions relative to the current one → per-step offsets.

    positions (…, T, 2) m, the start (step 0) at the origin; mask (…, T) bool. Returns offsets (…, T, 2) with
    offset_t = p_t − p_{t−1} (p_0 = 0) and the offset mask (…, T) = mask_t ∧ mask_{t−1}; masked offsets are zero.
    """
    previous = torch.cat([torch.zeros_like(positions[..., :1, :]), positions[..., :-1, :]], dim=-2)
    previous_valid = torch.cat([torch.ones_like(mask[..., :1]), mask[..., :-1]], dim=-1)
    offset_mask = mask.bool() & previous_valid.bool()
    offsets = (positions - previous) * offset_mask[..., None]
    return offsets, offset_mask


def future_labels(assignments: list[tuple[torch.Tensor, torch.Tensor]], targets: Targets, num_agents: int,
                  config: GenADConfig) -> torch.Tensor:
    """(B, N, F) future labels, N = num_agents · M + 1, F = ``future_label_dim(config)``.

    ``assignments[b] = (query_indices, gt_indices)`` (long, equal length) is the Hungarian matching of the final
    detection layer for sample b. Matched query a gets the per-step offsets and mask of its GT agent in all its M
    mode rows; unmatched queries get zeros and the "no GT" flag; the ego row gets the ego GT future.
    """
    batch_size = targets.ego_future_xy.shape[0]
    if len(assignments) != batch_size:
        raise ValueError(f"assignments must hold one (query, gt) pair per sample ({batch_size}), got {len(assignments)}")
    steps, modes = config.trajectory.steps, config.trajectory.modes
    device, dtype = targets.ego_future_xy.device, targets.ego_future_xy.dtype
    agents = torch.zeros(batch_size, num_agents, future_label_dim(config), device=device, dtype=dtype)
    agents[..., 3 * steps] = 1.0
    for b, (query_idx, gt_idx) in enumerate(assignments):
        if len(query_idx) != len(gt_idx):
            raise ValueError(f"assignments[{b}]: {len(query_idx)} query indices but {len(gt_idx)} GT indices")
        if len(query_idx) == 0:
            continue
        offsets, mask = per_step_offsets(targets.agent_future_xy[b][gt_idx], targets.agent_future_mask[b][gt_idx])
        agents[b, query_idx] = _label(offsets, mask, no_gt=0.0)
    ego_offsets, ego_mask = per_step_offsets(targets.ego_future_xy, targets.ego_future_mask)
    ego = _label(ego_offsets, ego_mask, no_gt=0.0)
    return torch.cat([agents.repeat_interleave(modes, dim=1), ego[:, None]], dim=1)


def _label(offsets: torch.Tensor, mask: torch.Tensor, no_gt: float) -> torch.Tensor:
    """offsets (…, T, 2), mask (…, T) → (…, 3T + 1)."""
    flag = torch.full_like(mask[..., :1], no_gt, dtype=offsets.dtype)
    return torch.cat([offsets.flatten(-2), mask.to(offsets.dtype), flag], dim=-1)
