"""Post-norm transformer building blocks shared by the decoders and the interaction blocks."""
from __future__ import annotations

import torch
from torch import nn


class FeedForward(nn.Module):
    """``x + Dropout(Linear(Dropout(ReLU(Linear(x)))))`` then LayerNorm: (…, D) → (…, D)."""

    def __init__(self, dim: int, hidden: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                 nn.Linear(hidden, dim), nn.Dropout(dropout))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.net(x))


class AttentionBlock(nn.Module):
    """Multi-head attention + dropout + residual + LayerNorm (post-norm), batch-first.

    Positions are added to queries and keys, never to values. ``attn_mask`` (Nq, Nk) or (B·heads, Nq, Nk)
    bool, True = blocked; ``key_padding_mask`` (B, Nk) bool, True = ignored.
    """

    def __init__(self, dim: int, heads: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(dim)

    def forward(self, query: torch.Tensor, key: torch.Tensor | None = None, value: torch.Tensor | None = None,
                query_pos: torch.Tensor | None = None, key_pos: torch.Tensor | None = None,
                attn_mask: torch.Tensor | None = None, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        if key is None:
            key, key_pos = query, query_pos if key_pos is None else key_pos
        if value is None:
            value = key
        q = query if query_pos is None else query + query_pos
        k = key if key_pos is None else key + key_pos
        out, _ = self.attn(q, k, value, attn_mask=attn_mask, key_padding_mask=key_padding_mask, need_weights=False)
        return self.norm(query + self.dropout(out))


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """logit(x) with x clamped to [eps, 1 − eps]."""
    x = x.clamp(eps, 1.0 - eps)
    return torch.log(x / (1.0 - x))
