"""Map decoder: instance × point queries decoded from the BEV into per-layer classes and polylines.

Query (v, p) = instance_table[v] + point_table[p], split into [positional | content]; every point query has a
2-D normalised reference (x̂, ŷ) refined per layer (detached for the next). An instance's class comes from the
mean of its point features; its points are ``sigmoid(Δ + logit(reference))`` mapped to metres (ego frame).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from genad_model.branches import classification_branch, regression_branch
from genad_model.config import GenADConfig
from genad_model.perception_decoder import (
    PerceptionDecoderLayer,
    check_bev,
    denormalise_xy,
)
from genad_model.transformer import inverse_sigmoid


@dataclass(frozen=True)
class MapOutput:
    """Per decoder layer L: ``cls_logits`` (L, B, V, C); ``points`` (L, B, V, P, 2) ego-frame (x, y) metres.
    ``tokens`` (B, V, P, D): the last layer's point-query features."""

    cls_logits: torch.Tensor
    points: torch.Tensor
    tokens: torch.Tensor


class MapDecoder(nn.Module):
    """``forward(bev)``: bev (B, bev_h·bev_w, D) → ``MapOutput`` with V = ``config.map.instances``,
    P = ``config.map.points``."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        cfg, dim = config.map, config.dim
        self.dim, self.geometry = dim, config.geometry
        self.instances, self.points = cfg.instances, cfg.points
        self.instance_table = nn.Embedding(cfg.instances, 2 * dim)
        self.point_table = nn.Embedding(cfg.points, 2 * dim)
        self.reference_proj = nn.Linear(dim, 2)
        self.layers = nn.ModuleList(PerceptionDecoderLayer(dim, cfg.heads, cfg.sample_points, cfg.ffn_dim,
                                                           cfg.dropout) for _ in range(cfg.layers))
        self.cls_branches = nn.ModuleList(classification_branch(dim, cfg.num_classes) for _ in range(cfg.layers))
        self.reg_branches = nn.ModuleList(regression_branch(dim, 2) for _ in range(cfg.layers))
        nn.init.xavier_uniform_(self.reference_proj.weight)
        nn.init.zeros_(self.reference_proj.bias)

    def forward(self, bev: torch.Tensor) -> MapOutput:
        check_bev(bev, self.dim, self.geometry)
        b, v, p = bev.shape[0], self.instances, self.points
        geo = self.geometry
        table = (self.instance_table.weight[:, None] + self.point_table.weight[None]).flatten(0, 1)   # (V·P, 2D)
        query_pos, query = table[None].expand(b, -1, -1).split(self.dim, dim=-1)
        reference = self.reference_proj(query_pos).sigmoid()                    # (B, V·P, 2) = (x̂, ŷ)
        all_cls, all_points = [], []
        for layer, cls_branch, reg_branch in zip(self.layers, self.cls_branches, self.reg_branches):
            query = layer(query, query_pos, bev, reference, (geo.bev_h, geo.bev_w))
            points_hat = (reg_branch(query) + inverse_sigmoid(reference)).sigmoid()
            all_points.append(denormalise_xy(points_hat, geo).view(b, v, p, 2))
            all_cls.append(cls_branch(query.view(b, v, p, self.dim).mean(2)))
            reference = points_hat.detach()
        return MapOutput(cls_logits=torch.stack(all_cls), points=torch.stack(all_points),
                         tokens=query.view(b, v, p, self.dim))
