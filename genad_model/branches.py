"""Small prediction heads shared by the decoders and the trajectory generator: plain MLPs and the
classification branch with its focal-loss prior."""
from __future__ import annotations

from torch import nn

PRIOR_LOGIT = -4.595   # logit of the prior probability 0.01 (focal-loss initialisation of classifiers)


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers ``sizes[0] → … → sizes[-1]`` with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def classification_branch(in_dim: int, num_classes: int, width: int | None = None) -> nn.Sequential:
    """[Linear, LayerNorm, ReLU] × 2 (``width``, default ``in_dim``) → Linear(width, num_classes), the final
    bias at the 0.01 prior."""
    w = in_dim if width is None else width
    branch = nn.Sequential(nn.Linear(in_dim, w), nn.LayerNorm(w), nn.ReLU(inplace=True),
                           nn.Linear(w, w), nn.LayerNorm(w), nn.ReLU(inplace=True), nn.Linear(w, num_classes))
    nn.init.constant_(branch[-1].bias, PRIOR_LOGIT)
    return branch


def regression_branch(dim: int, out_dim: int) -> nn.Sequential:
    """[Linear, ReLU] × 2 → Linear(dim, out_dim)."""
    return mlp([dim, dim, dim, out_dim])
