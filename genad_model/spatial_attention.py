"""Spatial cross-attention of the BEV encoder: pillar anchors projected into the six cameras.

Anchors are in the current ego frame (metres); ``ego2img`` maps them to pixels of the network input:
``[u·d, v·d, d, 1]ᵀ = ego2img @ [x, y, z, 1]ᵀ``. Projections are normalised by the input size, (u/W, v/H),
which is the (column, row) order of ``deformable_sampling``.
"""
from __future__ import annotations

import torch
from torch import nn

from genad_model.config import GeometryConfig
from genad_model.deformable_attention import deformable_sampling, init_sampling_offsets
from genad_model.temporal_attention import bev_cell_centres

MIN_DEPTH = 1e-5


def pillar_anchors(geometry: GeometryConfig, device: torch.device | None = None,
                   dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(bev_h·bev_w, Z, 3) ego (x, y, z) anchors: every cell centre at Z = ``pillar_heights`` heights evenly
    spaced inside ``z_range_m`` (cell-centred: z0 + (k + 0.5)·(z1 − z0)/Z)."""
    z0, z1 = geometry.z_range_m
    count = geometry.pillar_heights
    z = z0 + (torch.arange(count, device=device, dtype=dtype) + 0.5) * (z1 - z0) / count
    xy = bev_cell_centres(geometry, device, dtype).reshape(-1, 1, 2).expand(-1, count, -1)
    return torch.cat([xy, z.view(1, count, 1).expand(xy.shape[0], -1, -1)], -1)


def project_to_cameras(points: torch.Tensor, ego2img: torch.Tensor,
                       image_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Project ego points into every camera.

    Args:
        points: (N, 3) ego (x, y, z) metres.
        ego2img: (B, C, 4, 4) ego → pixels of an ``image_hw`` = (H, W) input.
    Returns:
        uv: (B, C, N, 2) normalised (u/W, v/H), u = first pixel coordinate / max(d, 1e-5);
        visible: (B, C, N) bool, d > 1e-5 and 0 < u/W < 1 and 0 < v/H < 1 (strict).
    """
    if points.dim() != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {tuple(points.shape)}")
    if ego2img.dim() != 4 or ego2img.shape[-2:] != (4, 4):
        raise ValueError(f"ego2img must be (B, C, 4, 4), got {tuple(ego2img.shape)}")
    homogeneous = torch.cat([points, torch.ones_like(points[:, :1])], -1).to(ego2img.dtype)
    cam = torch.einsum("bcij,nj->bcni", ego2img, homogeneous)
    depth = cam[..., 2]
    h, w = image_hw
    size = torch.tensor([w, h], dtype=cam.dtype, device=cam.device)
    uv = cam[..., :2] / depth.clamp(min=MIN_DEPTH)[..., None] / size
    visible = (depth > MIN_DEPTH) & (uv > 0).all(-1) & (uv < 1).all(-1)
    return uv, visible


class SpatialCrossAttention(nn.Module):
    """Deformable attention of every BEV query to the cameras that see it, around its anchors' projections.

    ``forward(query, camera_tokens, feature_hw, anchor_uv, anchor_visible)``: query (B, N, D); camera_tokens
    (B, C, h·w, D); anchor_uv (B, C, N, Z, 2) normalised (u/W, v/H); anchor_visible (B, C, N, Z) bool.
    Per camera, ``points_per_anchor`` points sample around each of the Z projections (one softmax over all
    Z·points_per_anchor points per head); the outputs of the cameras where some anchor is visible are summed and
    divided by their number (at least 1). Only those (camera, query) pairs are computed. Returns
    query + Dropout(output_proj(·)).
    """

    def __init__(self, dim: int, heads: int, anchors: int, points_per_anchor: int, dropout: float) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.dim, self.heads, self.anchors, self.points_per_anchor = dim, heads, anchors, points_per_anchor
        points = anchors * points_per_anchor
        self.sampling_offsets = nn.Linear(dim, heads * points * 2)
        self.attention_weights = nn.Linear(dim, heads * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        init_sampling_offsets(self.sampling_offsets, self.heads, 1, self.anchors * self.points_per_anchor)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for linear in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(linear.weight)
            nn.init.zeros_(linear.bias)

    def forward(self, query: torch.Tensor, camera_tokens: torch.Tensor, feature_hw: tuple[int, int],
                anchor_uv: torch.Tensor, anchor_visible: torch.Tensor) -> torch.Tensor:
        b, n, d = query.shape
        cams, tokens = camera_tokens.shape[1], camera_tokens.shape[2]
        heads, z, per = self.heads, self.anchors, self.points_per_anchor
        fh, fw = feature_hw
        # Point k = p·Z + z: points_per_anchor groups, the Z anchors innermost (the official arrangement).
        offsets = self.sampling_offsets(query).view(b, n, heads, per, z, 2)
        weights = self.attention_weights(query).view(b, n, heads, per * z).softmax(-1)
        normaliser = torch.tensor([fw, fh], dtype=query.dtype, device=query.device)
        seen = anchor_visible.any(-1)                                                 # (B, C, N)
        # Only the (camera, query) pairs where the camera sees the query are sampled (as BEVFormer's rebatching):
        # per camera the visible queries, padded to the largest count; the others would be multiplied by 0.
        count = seen.sum(-1)                                                          # (B, C)
        width = max(int(count.max()), 1)
        order = torch.argsort((~seen).to(torch.int8), dim=-1, stable=True)[..., :width]   # visible first
        valid = torch.arange(width, device=query.device) < count[..., None]           # (B, C, M)
        bi = torch.arange(b, device=query.device).view(b, 1, 1).expand(b, cams, width)
        ci = torch.arange(cams, device=query.device).view(1, cams, 1).expand(b, cams, width)
        uv = anchor_uv.to(query.dtype)[bi, ci, order]                                 # (B, C, M, Z, 2)
        location = uv[:, :, :, None, None, :, :] + offsets[bi, order] / normaliser   # (B, C, M, heads, per, Z, 2)
        location = location.reshape(b * cams, width, heads, 1, per * z, 2)
        w = (weights[bi, order] * valid[..., None, None]).reshape(b * cams, width, heads, 1, per * z)
        value = self.value_proj(camera_tokens).view(b * cams, tokens, heads, d // heads)
        sampled = deformable_sampling(value, [feature_hw], location, w).view(b, cams * width, d)
        target = (order + (torch.arange(b, device=query.device) * n).view(b, 1, 1)).reshape(-1)
        summed = torch.zeros(b * n, d, dtype=sampled.dtype, device=sampled.device)
        summed = summed.index_add(0, target, sampled.reshape(-1, d)).view(b, n, d)
        averaged = summed / seen.sum(1).clamp(min=1).to(query.dtype)[..., None]
        return query + self.dropout(self.output_proj(averaged))
