"""KL divergence between the posterior and the prior of the trajectory VAE (reference 8.4), closed form."""
from __future__ import annotations

import torch

from genad_model.losses.reduction import average_factor
from genad_model.trajectory_prior import PriorOutput


def kl_loss(prior: PriorOutput) -> torch.Tensor:
    """KL(q(z | I, T) ‖ p(z | I)) of diagonal Gaussians: summed over latent dims and over the batch's latents
    (B × N tokens, or B scene latents), divided by their count through ``average_factor`` (averaged over processes,
    ≥ 1), i.e. the mean per latent in one process and the global mean under DDP's gradient averaging.

    Unweighted (the caller multiplies by ``config.loss.kl``). Per dim:
    log σ_p − log σ_q − ½ + (σ_q² + (μ_q − μ_p)²) / (2 σ_p²).
    """
    if prior.posterior_mu is None or prior.posterior_log_sigma is None:
        raise ValueError("kl_loss needs the posterior: run TrajectoryPrior with the future labels")
    mu_p, log_sigma_p = prior.prior_mu, prior.prior_log_sigma
    mu_q, log_sigma_q = prior.posterior_mu, prior.posterior_log_sigma
    per_dim = (log_sigma_p - log_sigma_q - 0.5
               + ((2 * log_sigma_q).exp() + (mu_q - mu_p).square()) / (2 * (2 * log_sigma_p).exp()))
    per_latent = per_dim.sum(dim=-1)                                     # (B, N)
    return per_latent.sum() / average_factor(per_latent.numel(), per_latent.device)
