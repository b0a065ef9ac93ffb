"""Agent (detection) decoder: learned agent queries decoded from the BEV into per-layer classes and box codes.

Box codes follow ``genad_model.box_coding`` (centres in metres, ego frame). Each layer refines the queries'
normalised reference (x̂, ŷ, ẑ) with its own regression branch; the refined reference is detached before the
next layer, as in Deformable DETR's iterative box refinement.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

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
    """``forward(bev)``: bev (B, bev_h·bev_w, D) → ``DetectionOutput`` with Q = ``config.detection.queries``."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        det, dim = config.detection, config.dim
        self.dim, self.geometry = dim, config.geometry
        self.query_table = nn.Embedding(det.queries, 2 * dim)       # [positional | content]
        self.reference_proj = nn.Linear(dim, 3)
        self.layers = nn.ModuleList(PerceptionDecoderLayer(dim, det.heads, det.points, det.ffn_dim, det.dropout)
                                    for _ in range(det.layers))
        self.cls_branches = nn.ModuleList(classification_branch(dim, det.num_classes) for _ in range(det.layers))
        self.reg_branches = nn.ModuleList(regression_branch(dim, CODE_DIM) for _ in range(det.layers))
        nn.init.xavier_uniform_(self.reference_proj.weight)
        nn.init.zeros_(self.reference_proj.bias)

    def forward(self, bev: torch.Tensor) -> DetectionOutput:
        check_bev(bev, self.dim, self.geometry)
        b = bev.shape[0]
        geo = self.geometry
        table = self.query_table.weight[None].expand(b, -1, -1)
        query_pos, query = table.split(self.dim, dim=-1)
        reference = self.reference_proj(query_pos).sigmoid()       # (B, Q, 3) = (x̂, ŷ, ẑ)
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
