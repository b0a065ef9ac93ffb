"""Agent (detection) decoder: learned agent queries decoded from the BEV into per-layer classes and box codes.

Box codes follow ``genad_model.box_coding`` (centres in metres, ego frame). Each layer refines the queries'
normalised reference (x̂, ŷ, ẑ) with its own regression branch; the refined reference is detached before the
next layer, as in Deformable DETR's iterative box refinement.

Where the queries start: GenAD's learned table (``detection.query_init = "learned"``: the same reference points
for every image), or, not GenAD, the peaks of the BEV centre heatmap (``"heatmap"``, TransFusion's query
initialisation): query q starts at the centre of the q-th highest peak's cell, its content is the BEV feature of
that cell plus an embedding of the peak's class, its position an MLP of (x̂, ŷ).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from genad_model.bev_heatmap import heatmap_peaks
from genad_model.box_coding import CODE_DIM
from genad_model.branches import classification_branch, regression_branch
from genad_model.config import GenADConfig
from genad_model.perception_decoder import (
    PerceptionDecoderLayer,
    check_bev,
)
from genad_model.transformer import inverse_sigmoid


@dataclass(frozen=True)
class DetectionOutput:
    """Per decoder layer L: ``cls_logits`` (L, B, Q, K); ``box_codes`` (L, B, Q, 10) with cx, cy, cz in metres
    (ego frame). ``tokens`` (B, Q, D): the last layer's query features (the agent tokens). ``reference``
    (B, Q, 2): the last layer's refined normalised (x̂, ŷ), detached."""

    cls_logits: torch.Tensor
    box_codes: torch.Tensor
    tokens: torch.Tensor
    reference: torch.Tensor


class AgentDecoder(nn.Module):
    """``forward(bev, heatmap_logits)``: bev (B, bev_h·bev_w, D) → ``DetectionOutput`` with
    Q = ``config.detection.queries``; ``heatmap_logits`` (B, num_classes, bev_h, bev_w) is required with
    ``query_init = "heatmap"`` and ignored otherwise."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        det, dim = config.detection, config.dim
        self.dim, self.geometry = dim, config.geometry
        self.queries = det.queries
        self.from_heatmap = det.query_init == "heatmap"
        if not self.from_heatmap:
            self.query_table = nn.Embedding(det.queries, 2 * dim)   # [positional | content]
        self.reference_proj = nn.Linear(dim, 3)
        self.layers = nn.ModuleList(PerceptionDecoderLayer(dim, det.heads, det.points, det.ffn_dim, det.dropout)
                                    for _ in range(det.layers))
        self.cls_branches = nn.ModuleList(classification_branch(dim, det.num_classes) for _ in range(det.layers))
        self.reg_branches = nn.ModuleList(regression_branch(dim, CODE_DIM) for _ in range(det.layers))
        nn.init.xavier_uniform_(self.reference_proj.weight)
        nn.init.zeros_(self.reference_proj.bias)
        if self.from_heatmap:
            self.class_embedding = nn.Embedding(det.num_classes, dim)
            self.position_mlp = nn.Sequential(nn.Linear(2, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))

    def initial_queries(self, bev: torch.Tensor,
                        heatmap_logits: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(query_pos (B, Q, D), query (B, Q, D), reference (B, Q, 3) normalised (x̂, ŷ, ẑ)) before layer 0."""
        b = bev.shape[0]
        if not self.from_heatmap:
            query_pos, query = self.query_table.weight[None].expand(b, -1, -1).split(self.dim, dim=-1)
            return query_pos, query, self.reference_proj(query_pos).sigmoid()
        geo = self.geometry
        expected = (b, self.class_embedding.num_embeddings, geo.bev_h, geo.bev_w)
        if heatmap_logits is None or tuple(heatmap_logits.shape) != expected:
            got = None if heatmap_logits is None else tuple(heatmap_logits.shape)
            raise ValueError(f"detection.query_init = 'heatmap' needs heatmap_logits of shape {expected}, got {got}")
        _, classes, cells = heatmap_peaks(heatmap_logits, self.queries)
        rows = torch.div(cells, geo.bev_w, rounding_mode="floor")
        xy_hat = torch.stack([(rows + 0.5) / geo.bev_h, (cells % geo.bev_w + 0.5) / geo.bev_w], -1).to(bev.dtype)
        query_pos = self.position_mlp(xy_hat)
        query = bev.gather(1, cells[..., None].expand(-1, -1, self.dim)) + self.class_embedding(classes)
        z_hat = self.reference_proj(query_pos)[..., 2:].sigmoid()
        return query_pos, query, torch.cat([xy_hat, z_hat], -1)

    def forward(self, bev: torch.Tensor, heatmap_logits: torch.Tensor | None = None) -> DetectionOutput:
        check_bev(bev, self.dim, self.geometry)
        geo = self.geometry
        query_pos, query, reference = self.initial_queries(bev, heatmap_logits)
        lo = bev.new_tensor([geo.x_range_m[0], geo.y_range_m[0], geo.z_range_m[0]])
        span = bev.new_tensor([geo.x_range_m[1], geo.y_range_m[1], geo.z_range_m[1]]) - lo
        all_cls, all_codes = [], []
        for layer, cls_branch, reg_branch in zip(self.layers, self.cls_branches, self.reg_branches):
            query = layer(query, query_pos, bev, reference[..., :2], (geo.bev_h, geo.bev_w))
            delta = reg_branch(query)
            centre_hat = (delta[..., [0, 1, 4]] + inverse_sigmoid(reference)).sigmoid()
            centre = lo + centre_hat * span
            codes = torch.cat([centre[..., :2], delta[..., 2:4], centre[..., 2:], delta[..., 5:]], -1)
            all_cls.append(cls_branch(query))
            all_codes.append(codes)
            reference = centre_hat.detach()
        return DetectionOutput(cls_logits=torch.stack(all_cls), box_codes=torch.stack(all_codes), tokens=query,
                               reference=reference[..., :2])
