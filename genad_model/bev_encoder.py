"""BEVFormer-style BEV encoder: learned BEV queries refined by temporal self-attention (previous BEV),
spatial cross-attention (six camera feature maps) and a feed-forward block, post-norm, ``bev.layers`` times.

Output and the previous BEV are (B, bev_h·bev_w, D) in the ego frame of their own keyframe, rows along x
(forward), columns along y (left).
"""
from __future__ import annotations

import torch
from torch import nn

from genad_model.batch import NUM_CAMERAS
from genad_model.config import GenADConfig
from genad_model.spatial_attention import (
    SpatialCrossAttention,
    pillar_anchors,
    project_to_cameras,
)
from genad_model.temporal_attention import (
    TemporalSelfAttention,
    align_previous_bev,
    bev_reference_points,
)
from genad_model.transformer import FeedForward

__all__ = ["BEVEncoder", "BEVEncoderLayer", "align_previous_bev"]


class BEVEncoderLayer(nn.Module):
    """TSA → LayerNorm → SCA → LayerNorm → FFN (+ LayerNorm); every block with its own residual."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        d, bev, geo = config.dim, config.bev, config.geometry
        self.temporal = TemporalSelfAttention(d, bev.heads, bev.tsa_points, (geo.bev_h, geo.bev_w), bev.dropout)
        self.norm1 = nn.LayerNorm(d)
        self.spatial = SpatialCrossAttention(d, bev.heads, geo.pillar_heights, bev.sca_points_per_anchor, bev.dropout)
        self.norm2 = nn.LayerNorm(d)
        self.ffn = FeedForward(d, bev.ffn_dim, bev.dropout)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, initial_query: torch.Tensor,
                prev_bev: torch.Tensor | None, has_prev: torch.Tensor, reference: torch.Tensor,
                camera_tokens: torch.Tensor, feature_hw: tuple[int, int], anchor_uv: torch.Tensor,
                anchor_visible: torch.Tensor) -> torch.Tensor:
        query = self.norm1(self.temporal(query, query_pos, initial_query, prev_bev, has_prev, reference))
        query = self.norm2(self.spatial(query, camera_tokens, feature_hw, anchor_uv, anchor_visible))
        return self.ffn(query)


class BEVEncoder(nn.Module):
    """Camera features of one keyframe (+ the previous keyframe's BEV) → BEV features (B, bev_h·bev_w, D).

    ``forward(features, ego2img, prev_bev, prev_valid, ego_motion, ego_state=None)``:
    features (B, 6, D, h, w) from the backbone; ego2img (B, 6, 4, 4) ego → pixels of the ``geometry.image_hw``
    input; prev_bev (B, N, D) or None; prev_valid (B,) bool (False: that sample runs without a previous BEV);
    ego_motion (B, 3) (x m, y m, yaw rad) of this ego pose in the previous ego frame; ego_state (B, 5) this frame's
    (vx, vy, ax, ay, yaw rate) in its own ego frame, used (and required) only when ``bev.use_ego_status``.
    """

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        d, geo = config.dim, config.geometry
        if d % 2:
            raise ValueError(f"dim must be even for the row/column positional tables, got {d}")
        self.config = config
        cells = geo.bev_h * geo.bev_w
        self.bev_queries = nn.Embedding(cells, d)
        self.row_embed = nn.Embedding(geo.bev_h, d // 2)      # rows: along x
        self.col_embed = nn.Embedding(geo.bev_w, d // 2)      # columns: along y
        self.camera_embed = nn.Parameter(torch.empty(NUM_CAMERAS, d))
        self.level_embed = nn.Parameter(torch.empty(1, d))
        self.ego_mlp = None
        if config.bev.use_ego_status:
            e = config.bev.ego_state_dim
            self.ego_mlp = nn.Sequential(nn.Linear(e, d // 2), nn.ReLU(inplace=True), nn.Linear(d // 2, d),
                                         nn.ReLU(inplace=True), nn.LayerNorm(d))
        self.layers = nn.ModuleList(BEVEncoderLayer(config) for _ in range(config.bev.layers))
        nn.init.normal_(self.bev_queries.weight)
        nn.init.uniform_(self.row_embed.weight)
        nn.init.uniform_(self.col_embed.weight)
        nn.init.normal_(self.camera_embed)
        nn.init.normal_(self.level_embed)
        self.register_buffer("reference", bev_reference_points(geo), persistent=False)
        self.register_buffer("anchors", pillar_anchors(geo), persistent=False)

    def positional_embedding(self) -> torch.Tensor:
        """(bev_h·bev_w, D): [row_embed(r) ‖ col_embed(c)] for cell (r, c), row-major."""
        h, w = self.config.geometry.bev_h, self.config.geometry.bev_w
        rows = self.row_embed.weight[:, None, :].expand(h, w, -1)
        cols = self.col_embed.weight[None, :, :].expand(h, w, -1)
        return torch.cat([rows, cols], -1).reshape(h * w, -1)

    def _check_inputs(self, features, ego2img, prev_bev, prev_valid, ego_motion, ego_state) -> None:
        d, geo = self.config.dim, self.config.geometry
        if features.dim() != 5 or features.shape[1] != NUM_CAMERAS or features.shape[2] != d:
            raise ValueError(f"features must be (B, {NUM_CAMERAS}, {d}, h, w), got {tuple(features.shape)}")
        b = features.shape[0]
        expected = {"ego2img": (ego2img, (b, NUM_CAMERAS, 4, 4)), "prev_valid": (prev_valid, (b,)),
                    "ego_motion": (ego_motion, (b, 3))}
        if prev_bev is not None:
            expected["prev_bev"] = (prev_bev, (b, geo.bev_h * geo.bev_w, d))
        if self.ego_mlp is not None:
            if ego_state is None:
                raise ValueError("ego_state (B, 5) is required when config.bev.use_ego_status is True")
            expected["ego_state"] = (ego_state, (b, self.config.bev.ego_state_dim))
        for name, (tensor, shape) in expected.items():
            if tuple(tensor.shape) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {tuple(tensor.shape)}")

    def forward(self, features: torch.Tensor, ego2img: torch.Tensor, prev_bev: torch.Tensor | None,
                prev_valid: torch.Tensor, ego_motion: torch.Tensor,
                ego_state: torch.Tensor | None = None) -> torch.Tensor:
        self._check_inputs(features, ego2img, prev_bev, prev_valid, ego_motion, ego_state)
        b, cams, _, fh, fw = features.shape
        geo = self.config.geometry
        query = self.bev_queries.weight[None].expand(b, -1, -1)
        if self.ego_mlp is not None:
            query = query + self.ego_mlp(ego_state.to(query.dtype))[:, None, :]
        query_pos = self.positional_embedding()[None].expand(b, -1, -1)
        camera_tokens = features.flatten(3).transpose(2, 3) + self.camera_embed[None, :, None, :] + self.level_embed
        anchors = self.anchors.to(features.dtype)
        cells, z = anchors.shape[:2]
        uv, visible = project_to_cameras(anchors.reshape(-1, 3), ego2img, geo.image_hw)
        uv, visible = uv.view(b, cams, cells, z, 2), visible.view(b, cams, cells, z)
        aligned = None if prev_bev is None else align_previous_bev(prev_bev, ego_motion, geo)
        has_prev = prev_valid.to(torch.bool)
        initial_query, reference = query, self.reference.to(features.dtype)
        for layer in self.layers:
            query = layer(query, query_pos, initial_query, aligned, has_prev, reference, camera_tokens, (fh, fw),
                          uv, visible)
        return query
