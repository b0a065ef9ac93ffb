"""An optional auxiliary head: per-class object-centre heatmaps on the BEV (CenterNet / CenterPoint style).

Not part of GenAD: it exists for short CPU runs (``loss.bev_heatmap > 0``), where the agent queries, whose
reference points do not depend on the image, find objects only slowly. The heatmap loss asks every BEV cell
whether an object's centre lies in it, so the BEV learns where the objects are. With the default weight 0
(every preset) the head is not built, and the network and its state dict are GenAD's.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from genad_model.config import GenADConfig

#: Initial foreground probability of every cell (CenterNet's bias prior).
PRIOR_PROBABILITY = 0.1


class BEVHeatmapHead(nn.Module):
    """``forward(bev)``: bev (B, bev_h·bev_w, D) → logits (B, num_classes, bev_h, bev_w); rows index x (forward),
    columns y (left), as the BEV grid."""

    def __init__(self, config: GenADConfig):
        super().__init__()
        self.geometry, dim = config.geometry, config.dim
        self.net = nn.Sequential(nn.Conv2d(dim, dim, 3, padding=1), nn.ReLU(inplace=True),
                                 nn.Conv2d(dim, config.detection.num_classes, 1))
        nn.init.constant_(self.net[-1].bias, -math.log((1 - PRIOR_PROBABILITY) / PRIOR_PROBABILITY))

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        b, _, d = bev.shape
        grid = bev.transpose(1, 2).reshape(b, d, self.geometry.bev_h, self.geometry.bev_w)
        return self.net(grid)


def heatmap_peaks(logits: torch.Tensor, count: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``count`` highest local maxima of heatmap logits (B, K, H, W), highest first, without gradients.

    A cell is a local maximum when its probability is the largest of its 3×3 neighbourhood in its class; the others
    are suppressed (CenterNet's max-pool NMS). Returns (scores (B, count) sigmoid probabilities, classes (B, count),
    cells (B, count) row-major indices row·W + column into the BEV grid, rows along x)."""
    b, k, h, w = logits.shape
    with torch.no_grad():
        heat = logits.sigmoid()
        peak = heat == torch.nn.functional.max_pool2d(heat, 3, stride=1, padding=1)
        scores, flat = (heat * peak).flatten(1).topk(count, dim=1)
    return scores, torch.div(flat, h * w, rounding_mode="floor"), flat % (h * w)
