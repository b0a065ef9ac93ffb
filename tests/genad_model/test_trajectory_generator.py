"""Latent GRU generator and waypoint decoders: shapes for every ablation, the clean per-token GRU, a hand GRU."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from genad_model.config import GenADConfig, official, tiny
from genad_model.trajectory_generator import TrajectoryGenerator

AGENTS = 3


def _with_trajectory(config: GenADConfig, **changes) -> GenADConfig:
    return config.replace(trajectory=dataclasses.replace(config.trajectory, **changes))


def _state(config: GenADConfig, batch: int = 2, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, AGENTS * config.trajectory.modes + 1, 2 * config.dim, generator=g)


def _latent(config: GenADConfig, state: torch.Tensor, seed: int = 1) -> torch.Tensor | None:
    t = config.trajectory
    if not t.trajectory_prior:
        return None
    tokens = state.shape[1] if t.per_instance_latent else 1
    return torch.randn(state.shape[0], tokens, t.latent_dim, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("make_config", [tiny, official])
@pytest.mark.parametrize("prior, generation", [(True, True), (False, True), (True, False), (False, False)])
def test_shapes_for_every_ablation(make_config, prior, generation):
    config = _with_trajectory(make_config(), trajectory_prior=prior, latent_generation=generation)
    torch.manual_seed(0)
    generator = TrajectoryGenerator(config).eval()
    state = _state(config)
    out = generator(state, _latent(config, state))
    t = config.trajectory
    assert out.agent_offsets.shape == (2, AGENTS, t.modes, t.steps, 2)
    assert out.agent_mode_logits.shape == (2, AGENTS, t.modes)
    assert out.ego_offsets.shape == (2, t.ego_modes, t.steps, 2)
    for tensor in (out.agent_offsets, out.agent_mode_logits, out.ego_offsets):
        assert tensor.dtype == torch.float32 and torch.isfinite(tensor).all()


def test_every_token_uses_only_its_own_state():
    """Clean 15.3: h0 is split per token, so changing one token's state changes no other token's outputs."""
    config = tiny()
    torch.manual_seed(0)
    generator = TrajectoryGenerator(config).eval()
    state = _state(config)
    z = _latent(config, state)
    changed = state.clone()
    changed[0, 1] += 1.0                                  # sample 0, agent 0, mode 1
    a, b = generator(state, z), generator(changed, z)
    assert torch.equal(a.ego_offsets, b.ego_offsets)
    assert torch.equal(a.agent_offsets[1], b.agent_offsets[1])
    others = [(0, m) for m in range(config.trajectory.modes) if m != 1] + [(k, m) for k in (1, 2) for m in range(6)]
    for agent, mode in others:
        assert torch.equal(a.agent_offsets[0, agent, mode], b.agent_offsets[0, agent, mode])
        assert torch.equal(a.agent_mode_logits[0, agent, mode], b.agent_mode_logits[0, agent, mode])
    assert not torch.allclose(a.agent_offsets[0, 0, 1], b.agent_offsets[0, 0, 1])


def test_scene_latent_is_broadcast_to_every_token():
    config = _with_trajectory(tiny(), per_instance_latent=False)
    torch.manual_seed(0)
    generator = TrajectoryGenerator(config).eval()
    state = _state(config)
    z = _latent(config, state)
    pooled, expanded = generator(state, z), generator(state, z.expand(-1, state.shape[1], -1))
    assert torch.equal(pooled.agent_offsets, expanded.agent_offsets)
    assert torch.equal(pooled.ego_offsets, expanded.ego_offsets)


def _hand_gru(gru: torch.nn.GRU, x: torch.Tensor, h0: torch.Tensor) -> torch.Tensor:
    """Top-layer outputs of a batch-first GRU from the gate equations: x (B, T, I), h0 (L, B, H) → (B, T, H)."""
    h = list(h0)
    outputs = []
    for t in range(x.shape[1]):
        inp = x[:, t]
        for layer in range(gru.num_layers):
            w_ih, w_hh = getattr(gru, f"weight_ih_l{layer}"), getattr(gru, f"weight_hh_l{layer}")
            b_ih, b_hh = getattr(gru, f"bias_ih_l{layer}"), getattr(gru, f"bias_hh_l{layer}")
            gi, gh = inp @ w_ih.T + b_ih, h[layer] @ w_hh.T + b_hh
            r = torch.sigmoid(gi.chunk(3, -1)[0] + gh.chunk(3, -1)[0])
            u = torch.sigmoid(gi.chunk(3, -1)[1] + gh.chunk(3, -1)[1])
            n = torch.tanh(gi.chunk(3, -1)[2] + r * gh.chunk(3, -1)[2])
            h[layer] = (1 - u) * n + u * h[layer]
            inp = h[layer]
        outputs.append(inp)
    return torch.stack(outputs, 1)


def test_decoders_follow_the_gru_equations():
    config = tiny()
    t = config.trajectory
    torch.manual_seed(0)
    generator = TrajectoryGenerator(config).eval()
    state = _state(config)
    z = _latent(config, state)
    out = generator(state, z)
    with torch.no_grad():
        ego_state, ego_z = state[:, -1], z[:, -1]          # the ego row, hidden split into gru_layers chunks
        h0 = ego_state.view(2, t.gru_layers, t.gru_hidden).transpose(0, 1)
        top = _hand_gru(generator.gru, ego_z[:, None].expand(-1, t.steps, -1), h0)
        future = generator.future_mlp(top)                                             # (B, T, 2D)
        per_step = torch.cat([ego_state[:, None].expand(-1, t.steps, -1), future], -1)
        expected = generator.ego_decoder(per_step).view(2, t.steps, t.ego_modes, 2).transpose(1, 2)
        assert torch.allclose(out.ego_offsets, expected, atol=1e-5)

        agent_row = 2 * t.modes + 4                         # agent 2, mode 4
        h0 = state[:, agent_row].view(2, t.gru_layers, t.gru_hidden).transpose(0, 1)
        top = _hand_gru(generator.gru, z[:, agent_row, None].expand(-1, t.steps, -1), h0)
        future = generator.future_mlp(top)
        logits = generator.mode_classifier(torch.cat([state[:, agent_row], future.flatten(1)], -1))
        assert torch.allclose(out.agent_mode_logits[:, 2, 4], logits[:, 0], atol=1e-5)


def test_latent_required_exactly_when_prior_is_on():
    config = tiny()
    state = _state(config)
    with pytest.raises(ValueError, match="z must be"):
        TrajectoryGenerator(config)(state, None)
    off = _with_trajectory(config, trajectory_prior=False)
    with pytest.raises(ValueError, match="z must be None"):
        TrajectoryGenerator(off)(state, torch.zeros(2, 1, config.trajectory.latent_dim))


def test_mode_logits_start_at_the_focal_prior():
    config = tiny()
    torch.manual_seed(0)
    generator = TrajectoryGenerator(config).eval()
    state = _state(config)
    logits = generator(state, _latent(config, state)).agent_mode_logits
    assert abs(logits.mean().item() + 4.595) < 1.0
