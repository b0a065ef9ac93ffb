"""The decoder layer shared by the agent (detection) and map decoders, and the
mapping between metres and normalised BEV coordinates.

Normalised BEV coordinates (ego frame): x̂ = (x − x0)/(x1 − x0), ŷ = (y − y0)/(y1 − y0) over
``GeometryConfig.x_range_m`` × ``y_range_m``. Reference points are stored as (x̂, ŷ); on the BEV image
(rows along x, columns along y) the sampling location is (column, row) = (ŷ, x̂).
"""
from __future__ import annotations

import torch
from torch import nn

from genad_model.config import GeometryConfig
from genad_model.deformable_attention import DeformableAttention
from genad_model.transformer import AttentionBlock, FeedForward


def normalise_xy(xy_m: torch.Tensor, geometry: GeometryConfig) -> torch.Tensor:
    """(..., 2) ego-frame (x, y) metres → (..., 2) normalised (x̂, ŷ)."""
    lo = xy_m.new_tensor([geometry.x_range_m[0], geometry.y_range_m[0]])
    hi = xy_m.new_tensor([geometry.x_range_m[1], geometry.y_range_m[1]])
    return (xy_m - lo) / (hi - lo)


def denormalise_xy(xy_hat: torch.Tensor, geometry: GeometryConfig) -> torch.Tensor:
    """(..., 2) normalised (x̂, ŷ) → (..., 2) ego-frame (x, y) metres."""
    lo = xy_hat.new_tensor([geometry.x_range_m[0], geometry.y_range_m[0]])
    hi = xy_hat.new_tensor([geometry.x_range_m[1], geometry.y_range_m[1]])
    return lo + xy_hat * (hi - lo)


class PerceptionDecoderLayer(nn.Module):
    """Post-norm decoder layer: self-attention → deformable cross-attention on the BEV (one level) → FFN.

    ``forward(query, query_pos, bev, reference, bev_hw)``: query and query_pos (B, Q, D); bev (B, bev_h·bev_w, D)
    row-major with rows along x; reference (B, Q, 2) normalised (x̂, ŷ); bev_hw = (bev_h, bev_w) → (B, Q, D).
    """

    def __init__(self, dim: int, heads: int, points: int, ffn_dim: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.self_attention = AttentionBlock(dim, heads, dropout)
        self.cross_attention = DeformableAttention(dim, heads, levels=1, points=points)
        self.cross_dropout = nn.Dropout(dropout)
        self.cross_norm = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, bev: torch.Tensor, reference: torch.Tensor,
                bev_hw: tuple[int, int]) -> torch.Tensor:
        query = self.self_attention(query, query_pos=query_pos)
        attended = self.cross_attend(query, query_pos, bev, reference, bev_hw)
        query = self.cross_norm(query + self.cross_dropout(attended))
        return self.ffn(query)

    def cross_attend(self, query: torch.Tensor, query_pos: torch.Tensor, bev: torch.Tensor, reference: torch.Tensor,
                     bev_hw: tuple[int, int]) -> torch.Tensor:
        """The deformable cross-attention alone (no residual): samples the BEV around each reference (B, Q, D)."""
        location = reference.flip(-1)[:, :, None, :]            # (B, Q, 1 level, 2) as (column ŷ, row x̂)
        return self.cross_attention(query + query_pos, bev, location, [bev_hw])


def check_bev(bev: torch.Tensor, dim: int, geometry: GeometryConfig) -> None:
    """ValueError unless ``bev`` is (B, bev_h·bev_w, dim)."""
    cells = geometry.bev_h * geometry.bev_w
    if bev.dim() != 3 or bev.shape[1] != cells or bev.shape[2] != dim:
        raise ValueError(f"bev must be (B, bev_h·bev_w = {cells}, dim = {dim}), got {tuple(bev.shape)}")
