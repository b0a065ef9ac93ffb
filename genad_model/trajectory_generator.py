"""Latent future generation and the waypoint decoders (reference section 9, clean 15.2–15.4).

Instance state (B, N, S), S = 2D; rows ``a·M + m`` are agent a mode m, row N − 1 is the ego.

- ``latent_generation`` (LFTG) True: a GRU of ``gru_layers`` × ``gru_hidden`` (h0 = the state split into layers,
  per token) runs T steps on a constant input (the token's latent), its top-layer output goes through an MLP to
  the future state (B, N, T, S); per step, MLPs on concat(state, future state) decode one waypoint offset (agents)
  or E offsets (ego); the mode classifier sees concat(state, the token's own T future states).
- LFTG False: one MLP per head maps concat(state, latent) to all T offsets at once; the mode classifier sees
  concat(state, latent).
- ``trajectory_prior`` (TPM) False: no latent is given; the GRU input is a learned projection of the state, and
  without the GRU the MLPs see the state alone.

Outputs are per-step offsets (m, ego frame); absolute waypoints are their cumulative sums (+ the agent centre).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from genad_model.branches import classification_branch, mlp
from genad_model.config import GenADConfig


@dataclass(frozen=True)
class TrajectoryOutput:
    """agent_offsets (B, A, M, T, 2) m; agent_mode_logits (B, A, M); ego_offsets (B, E, T, 2) m, E in command order
    (right, left, straight)."""

    agent_offsets: torch.Tensor
    agent_mode_logits: torch.Tensor
    ego_offsets: torch.Tensor


class TrajectoryGenerator(nn.Module):
    """State (B, N, 2D) and latent → agent offsets, mode logits, ego offsets (``TrajectoryOutput``)."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        t = config.trajectory
        self.modes, self.steps, self.ego_modes = t.modes, t.steps, t.ego_modes
        self.state_dim = s = 2 * config.dim
        self.latent_dim = t.latent_dim
        self.uses_latent = t.trajectory_prior
        self.latent_generation = t.latent_generation
        hidden = t.decoder_hidden
        if self.latent_generation:
            self.gru_layers, self.gru_hidden = t.gru_layers, t.gru_hidden
            if not self.uses_latent:
                self.state_to_input = nn.Linear(s, t.latent_dim)
            self.gru = nn.GRU(t.latent_dim, t.gru_hidden, num_layers=t.gru_layers, batch_first=True)
            self.future_mlp = mlp([t.gru_hidden, config.dim, s, s])
            self.agent_decoder = mlp([2 * s, hidden, hidden, 2])
            self.ego_decoder = mlp([2 * s, hidden, hidden, self.ego_modes * 2])
            self.mode_classifier = classification_branch((self.steps + 1) * s, 1, width=s)
        else:
            in_dim = s + (t.latent_dim if self.uses_latent else 0)
            self.agent_decoder = mlp([in_dim, hidden, hidden, self.steps * 2])
            self.ego_decoder = mlp([in_dim, hidden, hidden, self.ego_modes * self.steps * 2])
            self.mode_classifier = classification_branch(in_dim, 1, width=s)

    def forward(self, state: torch.Tensor, z: torch.Tensor | None) -> TrajectoryOutput:
        """state (B, N, 2D), N = A·M + 1; z (B, N, latent), (B, 1, latent) or None (required iff the prior is on)."""
        if state.dim() != 3 or state.shape[-1] != self.state_dim or (state.shape[1] - 1) % self.modes:
            raise ValueError(f"state must be (B, A·{self.modes} + 1, {self.state_dim}), got {tuple(state.shape)}")
        b, n = state.shape[:2]
        if self.uses_latent:
            if z is None or z.dim() != 3 or z.shape[0] != b or z.shape[1] not in (1, n) or z.shape[2] != self.latent_dim:
                got = None if z is None else tuple(z.shape)
                raise ValueError(f"z must be ({b}, {n} or 1, {self.latent_dim}) with trajectory_prior on, got {got}")
            z = z.expand(b, n, self.latent_dim)
        elif z is not None:
            raise ValueError("z must be None when trajectory.trajectory_prior is off")
        a = (n - 1) // self.modes
        agent_state = state[:, :-1]
        if self.latent_generation:
            future = self._future_states(state, z)                                        # (B, N, T, S)
            per_step = torch.cat([state[:, :, None].expand(-1, -1, self.steps, -1), future], dim=-1)
            agent_offsets = self.agent_decoder(per_step[:, :-1])                           # (B, A·M, T, 2)
            ego_offsets = self.ego_decoder(per_step[:, -1]).view(b, self.steps, self.ego_modes, 2).transpose(1, 2)
            mode_input = torch.cat([agent_state, future[:, :-1].flatten(2)], dim=-1)
        else:
            x = state if z is None else torch.cat([state, z], dim=-1)
            agent_offsets = self.agent_decoder(x[:, :-1]).view(b, n - 1, self.steps, 2)
            ego_offsets = self.ego_decoder(x[:, -1]).view(b, self.ego_modes, self.steps, 2)
            mode_input = x[:, :-1]
        mode_logits = self.mode_classifier(mode_input).view(b, a, self.modes)
        return TrajectoryOutput(agent_offsets=agent_offsets.reshape(b, a, self.modes, self.steps, 2),
                                agent_mode_logits=mode_logits, ego_offsets=ego_offsets)

    def _future_states(self, state: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        b, n, s = state.shape
        step_input = self.state_to_input(state) if z is None else z                       # (B, N, latent)
        step_input = step_input.reshape(b * n, 1, -1).expand(-1, self.steps, -1).contiguous()
        h0 = state.reshape(b * n, self.gru_layers, self.gru_hidden).transpose(0, 1).contiguous()
        out, _ = self.gru(step_input, h0)                                                  # (B·N, T, hidden)
        return self.future_mlp(out).view(b, n, self.steps, s)
