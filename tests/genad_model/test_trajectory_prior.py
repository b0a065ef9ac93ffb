"""Trajectory prior (VAE), its KL loss and the future labels that feed the posterior."""
from __future__ import annotations

import dataclasses

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from genad_model.batch import Targets
from genad_model.config import GenADConfig, official, tiny
from genad_model.future_labels import future_label_dim, future_labels, per_step_offsets
from genad_model.losses.kl import kl_loss
from genad_model.trajectory_prior import PriorOutput, TrajectoryPrior

AGENTS = 4


def _with_trajectory(config: GenADConfig, **changes) -> GenADConfig:
    return config.replace(trajectory=dataclasses.replace(config.trajectory, **changes))


def _state_and_future(config: GenADConfig, batch: int = 2, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    n = AGENTS * config.trajectory.modes + 1
    return (torch.randn(batch, n, 2 * config.dim, generator=g),
            torch.randn(batch, n, future_label_dim(config), generator=g))


@pytest.mark.parametrize("make_config, tokens", [(tiny, AGENTS * 6 + 1), (official, 1)])
def test_shapes_per_instance_and_scene_pooled(make_config, tokens):
    config = make_config()
    torch.manual_seed(0)
    prior = TrajectoryPrior(config)
    state, future = _state_and_future(config)
    latent = config.trajectory.latent_dim
    training = prior(state, future)
    for tensor in (training.z, training.prior_mu, training.prior_log_sigma, training.posterior_mu,
                   training.posterior_log_sigma):
        assert tensor.shape == (2, tokens, latent) and tensor.dtype == torch.float32
    inference = prior(state)
    assert inference.posterior_mu is None and inference.posterior_log_sigma is None
    assert inference.z.shape == (2, tokens, latent)


def test_training_sample_is_reparameterised_posterior():
    config = tiny()
    torch.manual_seed(0)
    prior = TrajectoryPrior(config)
    state, future = _state_and_future(config)
    out = prior(state, future, generator=torch.Generator().manual_seed(7))
    eps = torch.randn(out.z.shape, generator=torch.Generator().manual_seed(7))
    assert torch.allclose(out.z, out.posterior_mu + out.posterior_log_sigma.exp() * eps)


@pytest.mark.parametrize("make_config", [tiny, official])
def test_sample_seeds_make_each_sample_noise_independent_of_its_batch(make_config):
    config = _with_trajectory(make_config(), sample_at_inference=True)
    torch.manual_seed(0)
    prior = TrajectoryPrior(config)
    state, future = _state_and_future(config, batch=2, seed=3)
    seeds = torch.tensor([11, 2**40 + 5], dtype=torch.int64)
    for fut in (future, None):                    # the training posterior and sampling at inference
        pair = prior(state, fut, generator=torch.Generator().manual_seed(99), sample_seeds=seeds)
        alone = prior(state[1:], None if fut is None else fut[1:], sample_seeds=seeds[1:])
        mu, log_sigma = ((pair.posterior_mu, pair.posterior_log_sigma) if fut is not None
                         else (pair.prior_mu, pair.prior_log_sigma))
        eps_pair = (pair.z - mu) / log_sigma.exp()
        eps_alone = (alone.z - mu[1:]) / log_sigma[1:].exp()
        torch.testing.assert_close(eps_pair[1:], eps_alone, rtol=0, atol=1e-5)
        # each row is the first draw of a generator seeded with that sample's seed (the batch's generator unused)
        for b, seed in enumerate(seeds.tolist()):
            expected = torch.randn(mu.shape[1:], generator=torch.Generator().manual_seed(seed))
            torch.testing.assert_close(eps_pair[b], expected, rtol=0, atol=1e-4)


def test_sample_seeds_must_hold_one_seed_per_sample():
    config = tiny()
    prior = TrajectoryPrior(config)
    state, future = _state_and_future(config, batch=2)
    with pytest.raises(ValueError, match=r"sample_seeds must be \(2,\)"):
        prior(state, future, sample_seeds=torch.tensor([1, 2, 3]))


def test_inference_uses_prior_mean_unless_sampling():
    config = tiny()
    torch.manual_seed(0)
    state, _ = _state_and_future(config)
    mean_prior = TrajectoryPrior(config)
    out = mean_prior(state, generator=torch.Generator().manual_seed(1))
    assert torch.equal(out.z, out.prior_mu)

    sampling = TrajectoryPrior(_with_trajectory(config, sample_at_inference=True))
    sampling.load_state_dict(mean_prior.state_dict())
    first = sampling(state, generator=torch.Generator().manual_seed(3)).z
    again = sampling(state, generator=torch.Generator().manual_seed(3)).z
    other = sampling(state, generator=torch.Generator().manual_seed(4)).z
    eps = torch.randn(first.shape, generator=torch.Generator().manual_seed(3))
    assert torch.equal(first, again)
    assert not torch.allclose(first, other)
    assert torch.allclose(first, out.prior_mu + out.prior_log_sigma.exp() * eps)


def test_per_instance_posterior_sees_only_its_own_future():
    config = tiny()
    torch.manual_seed(0)
    prior = TrajectoryPrior(config)
    state, future = _state_and_future(config)
    changed = future.clone()
    changed[0, 3] += 1.0
    a, b = prior(state, future), prior(state, changed)
    rows = torch.ones(state.shape[1], dtype=torch.bool)
    rows[3] = False
    assert torch.equal(a.posterior_mu[0, rows], b.posterior_mu[0, rows])
    assert not torch.allclose(a.posterior_mu[0, 3], b.posterior_mu[0, 3])
    assert torch.equal(a.posterior_mu[1], b.posterior_mu[1])


def test_log_sigma_is_clamped():
    config = tiny()
    prior = TrajectoryPrior(config)
    latent = config.trajectory.latent_dim
    with torch.no_grad():
        prior.prior.head.bias[latent:] = 100.0
    state, _ = _state_and_future(config)
    assert torch.all(prior(state).prior_log_sigma == config.trajectory.log_sigma_clamp)


def test_kl_equals_torch_distributions():
    g = torch.Generator().manual_seed(0)
    shape = (2, 5, 8)
    mu_p, mu_q = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
    ls_p, ls_q = 0.5 * torch.randn(shape, generator=g), 0.5 * torch.randn(shape, generator=g)
    out = PriorOutput(z=mu_q, prior_mu=mu_p, prior_log_sigma=ls_p, posterior_mu=mu_q, posterior_log_sigma=ls_q)
    expected = kl_divergence(Normal(mu_q, ls_q.exp()), Normal(mu_p, ls_p.exp())).sum(-1).mean()
    assert torch.allclose(kl_loss(out), expected, atol=1e-5)


def test_kl_is_zero_when_encoders_agree():
    g = torch.Generator().manual_seed(1)
    mu, log_sigma = torch.randn(2, 1, 32, generator=g), torch.randn(2, 1, 32, generator=g)
    out = PriorOutput(z=mu, prior_mu=mu, prior_log_sigma=log_sigma, posterior_mu=mu.clone(),
                      posterior_log_sigma=log_sigma.clone())
    assert abs(kl_loss(out).item()) < 1e-6


def test_kl_needs_the_posterior():
    out = PriorOutput(z=torch.zeros(1, 1, 2), prior_mu=torch.zeros(1, 1, 2), prior_log_sigma=torch.zeros(1, 1, 2))
    with pytest.raises(ValueError, match="posterior"):
        kl_loss(out)


def test_per_step_offsets_by_hand():
    positions = torch.tensor([[1.0, 0.0], [3.0, 1.0], [4.0, 1.0], [9.0, 9.0]])
    mask = torch.tensor([True, True, False, True])
    offsets, offset_mask = per_step_offsets(positions, mask)
    assert torch.equal(offset_mask, torch.tensor([True, True, False, False]))
    assert torch.equal(offsets, torch.tensor([[1.0, 0.0], [2.0, 1.0], [0.0, 0.0], [0.0, 0.0]]))


def _targets(steps: int) -> Targets:
    t = torch.arange(1, steps + 1, dtype=torch.float32)
    gt0 = torch.stack([t, 0 * t], -1)                 # 1 m per step forward
    gt1 = torch.stack([0 * t, -2 * t], -1)            # 2 m per step to the right
    mask1 = torch.ones(steps, dtype=torch.bool)
    mask1[-1] = False
    empty = torch.zeros(0)
    return Targets(boxes=[torch.zeros(2, 9), torch.zeros(1, 9)], labels=[torch.zeros(2, dtype=torch.long)] * 2,
                   agent_future_xy=[torch.stack([gt0, gt1]), gt1[None]],
                   agent_future_mask=[torch.stack([torch.ones(steps, dtype=torch.bool), mask1]), mask1[None]],
                   map_points=[empty, empty], map_labels=[empty, empty], map_closed=[empty, empty],
                   ego_future_xy=torch.stack([torch.stack([3 * t, t], -1)] * 2),
                   ego_future_mask=torch.ones(2, steps, dtype=torch.bool))


def test_future_labels_follow_the_assignment():
    config = tiny()
    steps, modes = config.trajectory.steps, config.trajectory.modes
    targets = _targets(steps)
    assignments = [(torch.tensor([3, 0]), torch.tensor([0, 1])), (torch.tensor([], dtype=torch.long),) * 2]
    labels = future_labels(assignments, targets, AGENTS, config)
    assert labels.shape == (2, AGENTS * modes + 1, 3 * steps + 1)

    forward = torch.tensor([1.0, 0.0] * steps + [1.0] * steps + [0.0])
    right = torch.tensor([0.0, -2.0] * (steps - 1) + [0.0, 0.0] + [1.0] * (steps - 1) + [0.0] + [0.0])
    no_gt = torch.zeros(3 * steps + 1)
    no_gt[-1] = 1.0
    ego = torch.tensor([3.0, 1.0] * steps + [1.0] * steps + [0.0])
    for m in range(modes):
        assert torch.equal(labels[0, 3 * modes + m], forward)     # query 3 ← GT 0
        assert torch.equal(labels[0, 0 * modes + m], right)       # query 0 ← GT 1 (last step unannotated)
        for query in (1, 2):
            assert torch.equal(labels[0, query * modes + m], no_gt)
        for query in range(AGENTS):
            assert torch.equal(labels[1, query * modes + m], no_gt)
    assert torch.equal(labels[:, -1], torch.stack([ego, ego]))
