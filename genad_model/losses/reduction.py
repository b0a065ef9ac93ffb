"""The one loss normaliser shared by every task: a count (matched targets, annotated steps, latents) averaged over
processes.

Every loss term is ``Σ over the process's samples / average_factor(count)``. Under DDP with world size W each rank
divides its own sum S_r by the mean count N/W, and gradient averaging takes the mean over ranks, so the applied
gradient is ∇(Σ_r S_r) / N: the global sum over the global count, the same as one process with the whole batch.
"""
from __future__ import annotations

import torch
import torch.distributed as dist


def average_factor(count: torch.Tensor | float, device: torch.device | str) -> torch.Tensor:
    """The loss normaliser: ``count`` averaged over processes under torch.distributed (identity otherwise),
    clamped to ≥ 1; a 0-d float tensor. Every rank must make the same calls in the same order (all_reduce)."""
    factor = torch.as_tensor(count, dtype=torch.float32, device=device).clone()
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(factor)
        factor = factor / dist.get_world_size()
    return factor.clamp(min=1.0)
