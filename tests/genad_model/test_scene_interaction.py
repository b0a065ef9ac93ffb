"""Instance-centric scene representation: shapes, the E→A mask, the shared-key map attention, map selection."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from genad_model.config import GenADConfig, official, tiny
from genad_model.scene_interaction import (
    LaneNet,
    MapCrossAttentionLayer,
    SceneInteraction,
    ego_agent_mask,
)

AGENTS = 5


def _inputs(config: GenADConfig, batch: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    v, p, d = config.map.instances, config.map.points, config.dim
    return {"agent_tokens": torch.randn(batch, AGENTS, d, generator=g),
            "agent_xy_m": torch.randn(batch, AGENTS, 2, generator=g) * 8.0,
            "map_tokens": torch.randn(batch, v, p, d, generator=g),
            "map_points_m": torch.randn(batch, v, p, 2, generator=g) * 8.0,
            "map_logits": torch.randn(batch, v, config.map.num_classes, generator=g) * 3.0}


def _with_interaction(config: GenADConfig, **changes) -> GenADConfig:
    return config.replace(interaction=dataclasses.replace(config.interaction, **changes))


@pytest.mark.parametrize("make_config", [tiny, official])
def test_state_shape_and_dtype(make_config):
    config = make_config()
    torch.manual_seed(0)
    module = SceneInteraction(config).eval()
    state = module(**_inputs(config))
    n = AGENTS * config.trajectory.modes + 1
    assert state.shape == (2, n, 2 * config.dim)
    assert state.dtype == torch.float32
    assert torch.isfinite(state).all()


def test_ego_agent_mask_blocks_only_ego_agent_pairs():
    expected = torch.tensor([[0, 0, 0, 1],
                             [0, 0, 0, 1],
                             [0, 0, 0, 1],
                             [1, 1, 1, 0]], dtype=torch.bool)
    assert torch.equal(ego_agent_mask(4), expected)


@pytest.mark.parametrize("interaction, ego_changes", [(False, False), (True, True)])
def test_ego_row_depends_on_agents_only_with_interaction(interaction, ego_changes):
    config = _with_interaction(tiny(), ego_agent_interaction=interaction)
    torch.manual_seed(0)
    module = SceneInteraction(config).eval()
    inputs = _inputs(config)
    perturbed = dict(inputs, agent_tokens=inputs["agent_tokens"] + torch.randn_like(inputs["agent_tokens"]))
    with torch.no_grad():
        before, after = module(**inputs), module(**perturbed)
    assert not torch.allclose(before[:, :-1], after[:, :-1])         # agents always see each other
    assert torch.allclose(before[:, -1], after[:, -1], atol=1e-6) != ego_changes


def test_shared_key_attention_equals_replicated_keys():
    torch.manual_seed(0)
    b, n, v, d, heads = 2, 7, 5, 16, 4
    layer = MapCrossAttentionLayer(d, heads, ffn_dim=32, dropout=0.0).eval()
    query, features = torch.randn(b, n, d), torch.randn(b, v, d)
    relative = torch.randn(b, n, v, 2)
    blocked = torch.rand(b, n, v) < 0.5
    blocked[..., 0] = False                                        # the dummy key
    with torch.no_grad():
        shared = layer(query, features, relative, blocked)
        # Reference: every token its own batch element with keys f_j + pos(r_ij), query x_i + pos(0).
        keys = features[:, None] + layer.position(relative)                           # (B, N, V, D)
        values = features[:, None].expand(b, n, v, d)
        q = (query + layer.position(torch.zeros(2)))[:, :, None]                      # (B, N, 1, D)
        out, _ = layer.attn(q.reshape(b * n, 1, d), keys.reshape(b * n, v, d), values.reshape(b * n, v, d),
                            key_padding_mask=blocked.reshape(b * n, v))
        replicated = layer.ffn(layer.norm(query + out.reshape(b, n, d)))
    assert torch.allclose(shared, replicated, atol=1e-5)


def test_map_elements_outside_radius_or_below_threshold_are_ignored():
    config = _with_interaction(tiny(), map_radius_m=5.0)
    torch.manual_seed(0)
    module = SceneInteraction(config).eval()
    inputs = _inputs(config)
    points = torch.zeros_like(inputs["map_points_m"])
    points[..., 0] = torch.linspace(-1.0, 1.0, config.map.points)   # every element a short line through the ego
    points[:, 1, :, 1] += 100.0                                     # element 1: far from every instance
    logits = torch.full_like(inputs["map_logits"], 5.0)
    logits[:, 2] = -5.0                                             # element 2: not confident
    inputs.update(map_points_m=points, map_logits=logits,
                  agent_xy_m=torch.zeros_like(inputs["agent_xy_m"]))
    with torch.no_grad():
        reference = module(**inputs)
        for element, matters in ((1, False), (2, False), (3, True)):
            tokens = inputs["map_tokens"].clone()
            tokens[:, element] += torch.randn_like(tokens[:, element])
            changed = module(**dict(inputs, map_tokens=tokens))
            assert torch.allclose(changed[..., :config.dim], reference[..., :config.dim])   # self-attention half
            assert (not torch.allclose(changed, reference, atol=1e-6)) == matters


def test_all_map_elements_blocked_still_finite():
    config = tiny()
    torch.manual_seed(0)
    module = SceneInteraction(config).eval()
    inputs = _inputs(config)
    inputs["map_logits"] = torch.full_like(inputs["map_logits"], -10.0)
    with torch.no_grad():
        state = module(**inputs)
    assert torch.isfinite(state).all()


def test_lanenet_is_invariant_to_point_order():
    torch.manual_seed(0)
    net = LaneNet(16)
    points = torch.randn(2, 3, 7, 16)
    shuffled = points[:, :, torch.randperm(7)]
    assert net(points).shape == (2, 3, 16)
    assert torch.allclose(net(points), net(shuffled), atol=1e-6)


def test_wrong_shape_names_the_tensor():
    config = tiny()
    module = SceneInteraction(config)
    inputs = _inputs(config)
    inputs["agent_xy_m"] = inputs["agent_xy_m"][..., :1]
    with pytest.raises(ValueError, match="agent_xy_m"):
        module(**inputs)
