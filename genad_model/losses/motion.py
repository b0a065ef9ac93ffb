"""Motion prediction loss (reference 11.2): best-mode L1 on per-step offsets and focal mode classification."""
from __future__ import annotations

import torch

from genad_model.batch import Targets
from genad_model.config import GenADConfig
from genad_model.future_labels import per_step_offsets
from genad_model.losses.focal import sigmoid_focal_loss
from genad_model.losses.reduction import average_factor
from genad_model.trajectory_generator import TrajectoryOutput


def best_modes(pred_offsets: torch.Tensor, gt_offsets: torch.Tensor, final_valid: torch.Tensor) -> torch.Tensor:
    """Index of the mode whose cumulative final position is closest to the GT's.

    pred_offsets (n, M, T, 2), gt_offsets (n, T, 2) m, final_valid (n,) bool → (n,) long. Agents whose final step
    is not annotated get mode 0 (all displacements are multiplied by zero, as upstream).
    """
    final_error = (pred_offsets.sum(dim=-2) - gt_offsets.sum(dim=-2)[:, None]).norm(dim=-1)   # (n, M)
    return (final_error * final_valid[:, None]).argmin(dim=-1)


def motion_loss(trajectory: TrajectoryOutput, assignments: list[tuple[torch.Tensor, torch.Tensor]], targets: Targets,
                config: GenADConfig) -> dict[str, torch.Tensor]:
    """``{"motion.reg", "motion.cls"}``, weighted by ``config.loss.motion_reg`` / ``motion_cls``.

    ``assignments[b] = (query_indices, gt_indices)`` from the detection matching. reg: L1 of the best mode's per-step
    offsets vs the GT offsets (annotated steps only); cls: focal loss on the (B, A, M) mode logits, target = the best
    mode for matched queries, background for the rest. Both are divided by the number of matched queries (≥ 1, averaged over processes).
    """
    offsets, logits = trajectory.agent_offsets, trajectory.agent_mode_logits
    if len(assignments) != offsets.shape[0]:
        raise ValueError(f"assignments must hold one (query, gt) pair per sample ({offsets.shape[0]}), "
                         f"got {len(assignments)}")
    cls_target = torch.zeros_like(logits)
    reg = offsets.new_zeros(())
    matched = 0
    for b, (query_idx, gt_idx) in enumerate(assignments):
        if len(query_idx) == 0:
            continue
        gt_offsets, gt_mask = per_step_offsets(targets.agent_future_xy[b][gt_idx].to(offsets.dtype),
                                               targets.agent_future_mask[b][gt_idx])
        pred = offsets[b, query_idx]                                                         # (n, M, T, 2)
        best = best_modes(pred.detach(), gt_offsets, targets.agent_future_mask[b][gt_idx][:, -1])
        chosen = pred[torch.arange(len(best), device=pred.device), best]                     # (n, T, 2)
        reg = reg + ((chosen - gt_offsets).abs() * gt_mask[..., None]).sum()
        cls_target[b, query_idx, best] = 1.0
        matched += len(query_idx)
    normaliser = average_factor(matched, offsets.device)
    cls = sigmoid_focal_loss(logits, cls_target, config.loss.focal_alpha, config.loss.focal_gamma)
    return {"motion.reg": config.loss.motion_reg * reg / normaliser,
            "motion.cls": config.loss.motion_cls * cls / normaliser}
