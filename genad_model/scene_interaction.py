"""Instance-centric scene representation (reference sections 7.1–7.5, clean 15.6).

Instance tokens (B, N, D), N = A·M + 1: row ``a·M + m`` = agent a + mode query m, row N − 1 = the ego token.
They attend to each other (ego–agent self-attention, optionally with the E→A interaction blocked), then each
token attends to the map elements near it (instance→map cross-attention). The output state (B, N, 2D) is the
concatenation of both results. Positions are in the ego frame, metres; positional encodings divide metres by the
perception-range extent, so the ego at (0, 0) m encodes to (0, 0).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from genad_model.config import GenADConfig
from genad_model.transformer import AttentionBlock, FeedForward


class LaneNet(nn.Module):
    """PointNet-like map-element encoder: (B, V, P, D) point tokens → (B, V, D).

    Each sub-layer is Linear → LayerNorm → ReLU to D/2, concatenated with its max over the element's points;
    after the last sub-layer the max over points is the element's feature.
    """

    def __init__(self, dim: int, sublayers: int = 3) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"LaneNet needs an even width, got {dim}")
        self.layers = nn.ModuleList(
            nn.Sequential(nn.Linear(dim, dim // 2), nn.LayerNorm(dim // 2), nn.ReLU(inplace=True))
            for _ in range(sublayers))
        for layer in self.layers:
            nn.init.xavier_uniform_(layer[0].weight)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        x = points
        for layer in self.layers:
            x = layer(x)
            x = torch.cat([x, x.max(dim=-2, keepdim=True).values.expand_as(x)], dim=-1)
        return x.max(dim=-2).values


class MapCrossAttentionLayer(nn.Module):
    """One instance→map cross-attention layer (post-norm attention + FFN) in the shared-key form of 7.4.

    The replicated-key form it equals: for token i, keys_j = f_j + pos(r_ij), values_j = f_j, query = x_i +
    pos(0), fed to ``self.attn`` with token i as its own batch element. Here the map features are projected
    once and the position enters the logits through a per-(token, element, head) 2-vector product.
    """

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.position = nn.Linear(2, dim)       # pos(r) = A r + b, r = relative position / range extent
        self.dropout = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)

    def forward(self, query: torch.Tensor, map_features: torch.Tensor, relative: torch.Tensor,
                blocked: torch.Tensor) -> torch.Tensor:
        """query (B, N, D); map_features (B, V, D); relative (B, N, V, 2) normalised positions of element j
        relative to token i; blocked (B, N, V) bool, True = not attended (no row may be fully blocked)."""
        b, n, d = query.shape
        h, dh = self.heads, d // self.heads
        w_q, w_k, w_v = self.attn.in_proj_weight.chunk(3)
        b_q, b_k, b_v = self.attn.in_proj_bias.chunk(3)
        pos_w, pos_b = self.position.weight, self.position.bias
        q = F.linear(query + pos_b, w_q, b_q).view(b, n, h, dh).transpose(1, 2)            # (B, H, N, dh)
        k_feature = F.linear(map_features, w_k).view(b, -1, h, dh).transpose(1, 2)        # (B, H, V, dh)
        k_const = (w_k @ pos_b + b_k).view(h, dh)                                           # (H, dh)
        k_position = (w_k @ pos_w).view(h, dh, 2)                                           # (H, dh, 2)
        v = F.linear(map_features, w_v, b_v).view(b, -1, h, dh).transpose(1, 2)           # (B, H, V, dh)
        logits = q @ k_feature.transpose(-1, -2)                                            # (B, H, N, V)
        logits = logits + (q * k_const[None, :, None]).sum(-1, keepdim=True)
        q_position = torch.einsum("bhnc,hcr->bhnr", q, k_position)                          # (B, H, N, 2)
        logits = logits + torch.einsum("bhnr,bnvr->bhnv", q_position, relative)
        logits = (logits / math.sqrt(dh)).masked_fill(blocked[:, None], float("-inf"))
        weights = F.dropout(logits.softmax(-1), p=self.attn.dropout, training=self.training)
        out = (weights @ v).transpose(1, 2).reshape(b, n, d)
        out = self.attn.out_proj(out)
        return self.ffn(self.norm(query + self.dropout(out)))


class SceneInteraction(nn.Module):
    """Instance tokens, ego–agent self-attention (E→A) and instance→map cross-attention → state (B, N, 2D)."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        d, ic = config.dim, config.interaction
        self.modes = config.trajectory.modes
        self.ego_agent_interaction = ic.ego_agent_interaction
        self.map_score_threshold = ic.map_score_threshold
        self.map_radius_m = ic.map_radius_m
        geo = config.geometry
        extent = (geo.x_range_m[1] - geo.x_range_m[0], geo.y_range_m[1] - geo.y_range_m[0])
        self.register_buffer("extent_m", torch.tensor(extent), persistent=False)
        self.mode_queries = nn.Parameter(torch.empty(self.modes, d))
        nn.init.orthogonal_(self.mode_queries)
        self.ego_token = nn.Parameter(torch.randn(1, d))
        self.position = nn.Linear(2, d)
        self.self_attention = nn.ModuleList(AttentionBlock(d, ic.heads, ic.dropout) for _ in range(ic.ego_agent_layers))
        self.self_ffn = nn.ModuleList(FeedForward(d, ic.ffn_dim, ic.dropout) for _ in range(ic.ego_agent_layers))
        self.lane_net = LaneNet(d)
        self.map_attention = nn.ModuleList(MapCrossAttentionLayer(d, ic.heads, ic.ffn_dim, ic.dropout)
                                           for _ in range(ic.map_layers))

    def forward(self, agent_tokens: torch.Tensor, agent_xy_m: torch.Tensor, map_tokens: torch.Tensor,
                map_points_m: torch.Tensor, map_logits: torch.Tensor) -> torch.Tensor:
        """agent_tokens (B, A, D); agent_xy_m (B, A, 2) predicted centres (ego frame, m, detached by the caller);
        map_tokens (B, V, P, D); map_points_m (B, V, P, 2); map_logits (B, V, C) → state (B, A·M + 1, 2D)."""
        b, a, d = _check(agent_tokens, "agent_tokens", 3)
        _expect(agent_xy_m, "agent_xy_m", (b, a, 2))
        _, v, p, _ = _check(map_tokens, "map_tokens", 4)
        _expect(map_tokens, "map_tokens", (b, v, p, d))
        _expect(map_points_m, "map_points_m", (b, v, p, 2))
        _check(map_logits, "map_logits", 3)
        _expect(map_logits, "map_logits", (b, v, map_logits.shape[-1]))

        m = self.modes
        instance_xy = torch.cat([agent_xy_m, agent_xy_m.new_zeros(b, 1, 2)], dim=1)          # (B, A + 1, 2)
        token_xy = torch.cat([agent_xy_m.repeat_interleave(m, dim=1), instance_xy[:, -1:]], dim=1)
        tokens = torch.cat([(agent_tokens[:, :, None] + self.mode_queries).flatten(1, 2),
                            self.ego_token.expand(b, 1, d)], dim=1)                          # (B, N, D)
        token_pos = self.position(token_xy / self.extent_m)
        mask = None if self.ego_agent_interaction else ego_agent_mask(a * m + 1, tokens.device)
        x = tokens
        for attention, ffn in zip(self.self_attention, self.self_ffn):
            x = ffn(attention(x, query_pos=token_pos, attn_mask=mask))

        element_features = self.lane_net(map_tokens)
        map_features = torch.cat([element_features.new_zeros(b, 1, d), element_features], dim=1)  # dummy key first
        relative_m, blocked = self._map_geometry(instance_xy, map_points_m, map_logits)
        relative = (relative_m / self.extent_m).repeat_interleave(_token_repeats(a, m, x.device), dim=1,
                                                                   output_size=a * m + 1)
        blocked = blocked.repeat_interleave(_token_repeats(a, m, x.device), dim=1, output_size=a * m + 1)
        y = x
        for layer in self.map_attention:
            y = layer(y, map_features, relative, blocked)
        return torch.cat([x, y], dim=-1)

    def _map_geometry(self, instance_xy: torch.Tensor, map_points_m: torch.Tensor,
                      map_logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per (instance, element): the element's nearest point relative to the instance (B, A + 1, V + 1, 2) m
        and the block mask (B, A + 1, V + 1); column 0 is the always-visible dummy key at relative (0, 0)."""
        points = map_points_m.detach()
        delta = points[:, None] - instance_xy.detach()[:, :, None, None]                     # (B, I, V, P, 2)
        distance = delta.norm(dim=-1)
        nearest_distance, nearest = distance.min(dim=-1)                                      # (B, I, V)
        relative = torch.gather(delta, 3, nearest[..., None, None].expand(*nearest.shape, 1, 2)).squeeze(3)
        low_score = map_logits.detach().sigmoid().max(dim=-1).values < self.map_score_threshold  # (B, V)
        blocked = low_score[:, None] | (nearest_distance > self.map_radius_m)
        relative = torch.cat([relative.new_zeros(*relative.shape[:2], 1, 2), relative], dim=2)
        blocked = torch.cat([blocked.new_zeros(*blocked.shape[:2], 1), blocked], dim=2)
        return relative, blocked


def ego_agent_mask(num_tokens: int, device: torch.device | None = None) -> torch.Tensor:
    """(N, N) bool attention mask, True = blocked: the ego (last row) sees only itself, agents never see the ego."""
    mask = torch.zeros(num_tokens, num_tokens, dtype=torch.bool, device=device)
    mask[-1, :-1] = True
    mask[:-1, -1] = True
    return mask


def _token_repeats(agents: int, modes: int, device: torch.device) -> torch.Tensor:
    """Repeat counts mapping the A + 1 instances onto the N = A·M + 1 tokens."""
    repeats = torch.full((agents + 1,), modes, dtype=torch.long, device=device)
    repeats[-1] = 1
    return repeats


def _check(tensor: torch.Tensor, name: str, dims: int) -> torch.Size:
    if tensor.dim() != dims:
        raise ValueError(f"{name} must have {dims} dimensions, got shape {tuple(tensor.shape)}")
    return tensor.shape


def _expect(tensor: torch.Tensor, name: str, shape: tuple[int, ...]) -> None:
    if tuple(tensor.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(tensor.shape)}")
