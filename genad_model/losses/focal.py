"""Sigmoid focal loss (RetinaNet) and the matching cost derived from it."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0,
                       weights: torch.Tensor | None = None) -> torch.Tensor:
    """Element-wise focal loss, summed: logits (…, K), targets (…, K) in {0, 1} (background = all zeros),
    weights broadcastable to (…, K) or None → scalar sum (the caller divides by its average factor)."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1.0 - p) * (1.0 - targets)
    alpha_t = alpha * targets + (1.0 - alpha) * (1.0 - targets)
    loss = alpha_t * (1.0 - p_t).pow(gamma) * ce
    if weights is not None:
        loss = loss * weights
    return loss.sum()


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0,
               eps: float = 1e-12) -> torch.Tensor:
    """Classification cost of assigning each prediction to each ground truth: logits (Nq, K), labels (Ng,)
    long → (Nq, Ng) = positive focal term minus negative focal term of the GT class."""
    p = logits.sigmoid()
    neg = (1.0 - alpha) * p.pow(gamma) * (-(1.0 - p + eps).log())
    pos = alpha * (1.0 - p).pow(gamma) * (-(p + eps).log())
    return (pos - neg)[:, labels]


def one_hot_targets(labels: torch.Tensor, num_classes: int) -> torch.Tensor:
    """labels (N,) long with ``num_classes`` meaning background → (N, num_classes) float one-hot (bg = zeros)."""
    return F.one_hot(labels, num_classes + 1)[:, :num_classes].to(torch.float32)
