"""The one loss normaliser shared by every task: the number of matched targets, averaged over processes."""
from __future__ import annotations

import torch
import torch.distributed as dist


def average_factor(count: torch.Tensor | float, device: torch.device | str) -> torch.Tensor:
    """The loss normaliser: ``count`` averaged over processes under torch.distributed (identity otherwise),
    clamped to ≥ 1; a 0-d float tensor."""
    factor = torch.as_tensor(count, dtype=torch.float32, device=device).clone()
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(factor)
        factor = factor / dist.get_world_size()
    return factor.clamp(min=1.0)
