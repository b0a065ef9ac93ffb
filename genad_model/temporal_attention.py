"""Temporal self-attention of the BEV encoder and the ego-motion alignment of the previous BEV.

BEV tensors are (B, bev_h·bev_w, D), row-major, rows along ego x (forward), columns along ego y (left).
Sampling locations on the BEV are (column, row) = (ŷ, x̂) in [0, 1] (``deformable_sampling`` order).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from genad_model.config import GeometryConfig
from genad_model.deformable_attention import deformable_sampling, init_sampling_offsets

QUEUES = 2   # [aligned previous BEV, initial BEV query of this frame]


def bev_cell_centres(geometry: GeometryConfig, device: torch.device | None = None,
                     dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(bev_h, bev_w, 2) metric ego (x, y) of every cell centre; row r ↔ x, column c ↔ y."""
    (x0, x1), (y0, y1) = geometry.x_range_m, geometry.y_range_m
    x = x0 + (torch.arange(geometry.bev_h, device=device, dtype=dtype) + 0.5) * (x1 - x0) / geometry.bev_h
    y = y0 + (torch.arange(geometry.bev_w, device=device, dtype=dtype) + 0.5) * (y1 - y0) / geometry.bev_w
    return torch.stack(torch.meshgrid(x, y, indexing="ij"), -1)


def bev_reference_points(geometry: GeometryConfig, device: torch.device | None = None,
                         dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(bev_h·bev_w, 2) normalised cell centres as (x̂, ŷ) in ego-axis order."""
    h, w = geometry.bev_h, geometry.bev_w
    xh = (torch.arange(h, device=device, dtype=dtype) + 0.5) / h
    yh = (torch.arange(w, device=device, dtype=dtype) + 0.5) / w
    return torch.stack(torch.meshgrid(xh, yh, indexing="ij"), -1).reshape(h * w, 2)


def align_previous_bev(prev_bev: torch.Tensor, ego_motion: torch.Tensor, geometry: GeometryConfig) -> torch.Tensor:
    """Resample the previous frame's BEV onto the current frame's grid (bilinear, zeros outside).

    Args:
        prev_bev: (B, bev_h·bev_w, D) in the previous ego frame.
        ego_motion: (B, 3) (x m, y m, yaw rad) of the current ego pose in the previous ego frame.
    Returns:
        (B, bev_h·bev_w, D): cell (r, c) holds the previous BEV at the current cell centre's position
        p_prev = R(yaw)·p_cur + (x, y), i.e. a rotation about the ego and a translation in metres.
    """
    h, w = geometry.bev_h, geometry.bev_w
    if prev_bev.dim() != 3 or prev_bev.shape[1] != h * w:
        raise ValueError(f"prev_bev must be (B, {h * w}, D), got {tuple(prev_bev.shape)}")
    b = prev_bev.shape[0]
    if tuple(ego_motion.shape) != (b, 3):
        raise ValueError(f"ego_motion must be ({b}, 3), got {tuple(ego_motion.shape)}")
    (x0, x1), (y0, y1) = geometry.x_range_m, geometry.y_range_m
    centres = bev_cell_centres(geometry, prev_bev.device, prev_bev.dtype)          # (h, w, 2)
    motion = ego_motion.to(prev_bev.dtype)
    cos, sin = motion[:, 2].cos()[:, None, None], motion[:, 2].sin()[:, None, None]
    x, y = centres[None, ..., 0], centres[None, ..., 1]
    x_prev = cos * x - sin * y + motion[:, 0, None, None]
    y_prev = sin * x + cos * y + motion[:, 1, None, None]
    # grid_sample's grid is (width coordinate, height coordinate) in [-1, 1] = (y, x) here.
    grid = torch.stack([2.0 * (y_prev - y0) / (y1 - y0) - 1.0, 2.0 * (x_prev - x0) / (x1 - x0) - 1.0], -1)
    image = prev_bev.transpose(1, 2).reshape(b, -1, h, w)
    aligned = F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return aligned.flatten(2).transpose(1, 2)


class TemporalSelfAttention(nn.Module):
    """BEVFormer temporal self-attention with two value queues, deformable sampling on the BEV.

    ``forward(query, query_pos, initial_query, prev_bev, has_prev, reference)``:
    query, query_pos, initial_query (B, N, D) with N = bev_h·bev_w; prev_bev (B, N, D) already aligned or None;
    has_prev (B,) bool; reference (N, 2) normalised (x̂, ŷ). Samples without a previous BEV use the running
    query for both queues. Returns query + Dropout(output_proj(mean over queues)), (B, N, D) (no norm).
    """

    def __init__(self, dim: int, heads: int, points: int, bev_hw: tuple[int, int], dropout: float) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.dim, self.heads, self.points, self.bev_hw = dim, heads, points, bev_hw
        self.sampling_offsets = nn.Linear(QUEUES * dim, QUEUES * heads * points * 2)
        self.attention_weights = nn.Linear(QUEUES * dim, QUEUES * heads * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        init_sampling_offsets(self.sampling_offsets, self.heads, 1, self.points)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for linear in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(linear.weight)
            nn.init.zeros_(linear.bias)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, initial_query: torch.Tensor,
                prev_bev: torch.Tensor | None, has_prev: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        b, n, d = query.shape
        hh, ww = self.bev_hw
        heads, points = self.heads, self.points
        if prev_bev is None:
            first, second = query, query
        else:
            use = has_prev.view(b, 1, 1)
            first = torch.where(use, prev_bev, query)
            second = torch.where(use, initial_query, query)
        offset_query = torch.cat([first, query + query_pos], -1)
        offsets = self.sampling_offsets(offset_query).view(b, n, QUEUES, heads, points, 2)
        weights = self.attention_weights(offset_query).view(b, n, QUEUES, heads, points).softmax(-1)
        normaliser = torch.tensor([ww, hh], dtype=query.dtype, device=query.device)
        location = reference.flip(-1).to(query.dtype)[None, :, None, None, None, :] + offsets / normaliser
        # Fold the queues into the batch: index q·B + i.
        location = location.permute(2, 0, 1, 3, 4, 5).reshape(QUEUES * b, n, heads, 1, points, 2)
        weights = weights.permute(2, 0, 1, 3, 4).reshape(QUEUES * b, n, heads, 1, points)
        value = self.value_proj(torch.cat([first, second], 0)).view(QUEUES * b, n, heads, d // heads)
        sampled = deformable_sampling(value, [self.bev_hw], location, weights)
        out = self.output_proj(sampled.view(QUEUES, b, n, d).mean(0))
        return query + self.dropout(out)
