"""Trajectory prior (reference section 8): a diagonal Gaussian latent from the instance state (prior p(z | I))
and from the state with the ground-truth future (posterior q(z | I, T)).

``trajectory.per_instance_latent`` True (paper): one Gaussian per instance token, (B, N, latent).
False (official): the per-token features are mean-pooled over all tokens first, one Gaussian per scene,
(B, 1, latent).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from genad_model.branches import mlp
from genad_model.config import GenADConfig
from genad_model.future_labels import future_label_dim


@dataclass(frozen=True)
class PriorOutput:
    """Latent sample and the two Gaussians, each (B, N, latent) per instance or (B, 1, latent) per scene.

    ``posterior_*`` are None at inference (no future given). σ = exp(log σ), log σ clamped to ±log_sigma_clamp.
    """

    z: torch.Tensor
    prior_mu: torch.Tensor
    prior_log_sigma: torch.Tensor
    posterior_mu: torch.Tensor | None = None
    posterior_log_sigma: torch.Tensor | None = None


class GaussianEncoder(nn.Module):
    """Per-token MLP C → 2C → 2C → C/2 (ReLU between), optional mean-pool over tokens, Linear C/2 → 2·latent.

    (B, N, C) → μ, log σ each (B, N, latent), or (B, 1, latent) when ``pooled``.
    """

    def __init__(self, channels: int, latent: int, pooled: bool, log_sigma_clamp: float) -> None:
        super().__init__()
        self.features = mlp([channels, 2 * channels, 2 * channels, channels // 2])
        self.head = nn.Linear(channels // 2, 2 * latent)
        self.pooled = pooled
        self.log_sigma_clamp = log_sigma_clamp

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.features(x)
        if self.pooled:
            h = h.mean(dim=1, keepdim=True)
        mu, log_sigma = self.head(h).chunk(2, dim=-1)
        return mu, log_sigma.clamp(-self.log_sigma_clamp, self.log_sigma_clamp)


class TrajectoryPrior(nn.Module):
    """The VAE of the trajectory prior: prior encoder e_i on the state, posterior encoder e_f on (state, future)."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        t = config.trajectory
        self.state_dim = 2 * config.dim
        self.future_dim = future_label_dim(config)
        self.sample_at_inference = t.sample_at_inference
        pooled = not t.per_instance_latent
        self.prior = GaussianEncoder(self.state_dim, t.latent_dim, pooled, t.log_sigma_clamp)
        self.posterior = GaussianEncoder(self.state_dim + self.future_dim, t.latent_dim, pooled, t.log_sigma_clamp)

    def forward(self, state: torch.Tensor, future: torch.Tensor | None = None,
                generator: torch.Generator | None = None, sample_seeds: torch.Tensor | None = None) -> PriorOutput:
        """state (B, N, 2D); future (B, N, F) from ``future_labels`` or None; sample_seeds (B,) int64 or None.

        With a future: z = μ_q + σ_q·ε (reparameterised). Without: z = μ_p, or μ_p + σ_p·ε when
        ``trajectory.sample_at_inference``. ε is standard normal with the shape of μ: with ``sample_seeds``,
        sample b's ε[b] is drawn (float32, on the CPU) from ``torch.Generator().manual_seed(sample_seeds[b])``
        alone, whatever else is in the batch; otherwise all of ε is drawn with ``generator``.
        """
        if state.dim() != 3 or state.shape[-1] != self.state_dim:
            raise ValueError(f"state must be (B, N, {self.state_dim}), got {tuple(state.shape)}")
        if sample_seeds is not None and tuple(sample_seeds.shape) != (state.shape[0],):
            raise ValueError(f"sample_seeds must be ({state.shape[0]},), got {tuple(sample_seeds.shape)}")
        prior_mu, prior_log_sigma = self.prior(state)
        if future is None:
            z = prior_mu
            if self.sample_at_inference:
                z = _sample(prior_mu, prior_log_sigma, generator, sample_seeds)
            return PriorOutput(z=z, prior_mu=prior_mu, prior_log_sigma=prior_log_sigma)
        if tuple(future.shape) != (*state.shape[:2], self.future_dim):
            raise ValueError(f"future must be {(*state.shape[:2], self.future_dim)} (B, N, F), got {tuple(future.shape)}")
        posterior_mu, posterior_log_sigma = self.posterior(torch.cat([state, future.to(state.dtype)], dim=-1))
        return PriorOutput(z=_sample(posterior_mu, posterior_log_sigma, generator, sample_seeds), prior_mu=prior_mu,
                           prior_log_sigma=prior_log_sigma, posterior_mu=posterior_mu,
                           posterior_log_sigma=posterior_log_sigma)


def sample_noise(shape: tuple[int, ...], sample_seeds: torch.Tensor) -> torch.Tensor:
    """(B, *shape) float32 standard normal on the CPU: row b from its own ``manual_seed(sample_seeds[b])``."""
    return torch.stack([torch.randn(shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float32)
                        for seed in sample_seeds.tolist()])


def _sample(mu: torch.Tensor, log_sigma: torch.Tensor, generator: torch.Generator | None,
            sample_seeds: torch.Tensor | None = None) -> torch.Tensor:
    if sample_seeds is not None:
        eps = sample_noise(tuple(mu.shape[1:]), sample_seeds).to(device=mu.device, dtype=mu.dtype)
    else:
        device = mu.device if generator is None else generator.device     # a CPU generator can drive a GPU model
        eps = torch.randn(mu.shape, generator=generator, device=device, dtype=mu.dtype).to(mu.device)
    return mu + log_sigma.exp() * eps
