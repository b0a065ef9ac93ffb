"""Multi-scale deformable attention in plain PyTorch (``grid_sample``; no custom CUDA op).

Normalised sampling locations follow the CUDA kernel of Deformable DETR: ``loc = (x, y)`` in [0, 1] with
``x`` along the feature map's width (columns) and ``y`` along its height (rows), pixel centres at
``(i + 0.5) / size``; bilinear interpolation; corners outside the map contribute zero.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def deformable_sampling(value: torch.Tensor, spatial_shapes: list[tuple[int, int]], locations: torch.Tensor,
                        weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear sampling of a multi-level value map.

    Args:
        value: (B, Nv, H, Ch) — the levels flattened row-major and concatenated, Nv = Σ h_l·w_l;
            H heads of Ch channels each.
        spatial_shapes: [(h_l, w_l)] per level.
        locations: (B, Nq, H, L, P, 2) normalised (x, y) in [0, 1].
        weights: (B, Nq, H, L, P) attention weights (normalised by the caller).

    Returns:
        (B, Nq, H·Ch).
    """
    b, nv, heads, ch = value.shape
    _, nq, _, levels, points, _ = locations.shape
    if sum(h * w for h, w in spatial_shapes) != nv:
        raise ValueError(f"spatial_shapes {spatial_shapes} do not cover the {nv} values")
    grids = 2.0 * locations - 1.0
    sampled = []
    start = 0
    for level, (h, w) in enumerate(spatial_shapes):
        v = value[:, start:start + h * w].permute(0, 2, 3, 1).reshape(b * heads, ch, h, w)
        g = grids[:, :, :, level].permute(0, 2, 1, 3, 4).reshape(b * heads, nq, points, 2)
        sampled.append(F.grid_sample(v, g, mode="bilinear", padding_mode="zeros", align_corners=False))
        start += h * w
    stacked = torch.stack(sampled, dim=-2).flatten(-2)                      # (B·H, Ch, Nq, L·P)
    w = weights.permute(0, 2, 1, 3, 4).reshape(b * heads, 1, nq, levels * points)
    out = (stacked * w).sum(-1)                                               # (B·H, Ch, Nq)
    return out.view(b, heads * ch, nq).transpose(1, 2).contiguous()


def init_sampling_offsets(linear: nn.Linear, heads: int, levels: int, points: int) -> None:
    """Deformable-DETR initialisation: zero weights; bias points head h towards direction 2πh/heads,
    point k at (k+1) times the unit step (max-norm 1)."""
    nn.init.zeros_(linear.weight)
    angles = torch.arange(heads, dtype=torch.float32) * (2.0 * math.pi / heads)
    grid = torch.stack([angles.cos(), angles.sin()], -1)
    grid = grid / grid.abs().max(-1, keepdim=True).values
    grid = grid.view(heads, 1, 1, 2).repeat(1, levels, points, 1)
    grid = grid * torch.arange(1, points + 1, dtype=torch.float32).view(1, 1, points, 1)
    groups = linear.bias.numel() // grid.numel()
    with torch.no_grad():
        linear.bias.copy_(grid.flatten().repeat(groups))


class DeformableAttention(nn.Module):
    """Deformable attention of queries to a (multi-level) value map around per-query reference points.

    ``forward(query, value, reference, spatial_shapes)``: query (B, Nq, D) (position already added by the
    caller), value (B, Nv, D), reference (B, Nq, L, 2) normalised (x, y) per level → (B, Nq, D), the
    output projection applied (no residual, no dropout: the caller owns those).
    """

    def __init__(self, dim: int, heads: int, levels: int = 1, points: int = 4, output_proj: bool = True) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.dim, self.heads, self.levels, self.points = dim, heads, levels, points
        self.sampling_offsets = nn.Linear(dim, heads * levels * points * 2)
        self.attention_weights = nn.Linear(dim, heads * levels * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim) if output_proj else nn.Identity()
        self.reset_parameters()

    def reset_parameters(self) -> None:
        init_sampling_offsets(self.sampling_offsets, self.heads, self.levels, self.points)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        if isinstance(self.output_proj, nn.Linear):
            nn.init.xavier_uniform_(self.output_proj.weight)
            nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: torch.Tensor, value: torch.Tensor, reference: torch.Tensor,
                spatial_shapes: list[tuple[int, int]]) -> torch.Tensor:
        b, nq, _ = query.shape
        h, l, p = self.heads, self.levels, self.points
        v = self.value_proj(value).view(b, value.shape[1], h, self.dim // h)
        offsets = self.sampling_offsets(query).view(b, nq, h, l, p, 2)
        weights = self.attention_weights(query).view(b, nq, h, l * p).softmax(-1).view(b, nq, h, l, p)
        normaliser = torch.tensor([[w, hh] for hh, w in spatial_shapes], dtype=query.dtype, device=query.device)
        locations = reference[:, :, None, :, None, :] + offsets / normaliser[None, None, None, :, None, :]
        return self.output_proj(deformable_sampling(v, spatial_shapes, locations, weights))
