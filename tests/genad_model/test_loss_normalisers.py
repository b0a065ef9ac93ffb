"""Global loss normalisers: every term is a sum over samples divided by an ``average_factor`` count, so a batch's
loss is the count-weighted combination of its samples' losses, and two simulated DDP ranks (the all-reduced mean
count, then the mean of the ranks' losses as gradient averaging takes it) equal one process over both."""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import genad_model.losses.detection as detection_module
import genad_model.losses.kl as kl_module
import genad_model.losses.map as map_module
import genad_model.losses.motion as motion_module
import genad_model.losses.planning as planning_module
from genad_model.config import apply_overrides, tiny
from genad_model.losses.kl import kl_loss
from genad_model.losses.planning import planning_loss
from genad_model.model import GenAD
from genad_model.synthetic_batch import synthetic_batch
from genad_model.trajectory_prior import PriorOutput
from tests.genad_model.test_planning_loss import STEPS, _no_scene, _targets, _trajectory

CONFIG = tiny()


class SimulatedRanks:
    """Runs the same loss code once per 'rank'; ``average_factor`` returns the mean over ranks of each call's
    count (call i of every rank pairs with call i of the others, as an all_reduce does), clamped to ≥ 1."""

    def __init__(self, monkeypatch, *modules) -> None:
        self.monkeypatch, self.modules = monkeypatch, modules

    def _patch(self, fn) -> None:
        for module in self.modules:
            self.monkeypatch.setattr(module, "average_factor", fn)

    def run(self, per_rank):
        recorded: list[list[float]] = []

        def record(count, device):
            recorded[-1].append(float(torch.as_tensor(count)))
            return torch.as_tensor(float(torch.as_tensor(count)), device=device).clamp(min=1.0)

        self._patch(record)
        for fn in per_rank:
            recorded.append([])
            fn()
        means = [sum(calls) / len(calls) for calls in zip(*recorded)]
        assert all(len(calls) == len(means) for calls in recorded), "ranks made different numbers of calls"
        results = []
        for fn in per_rank:
            queue = iter(means)
            self._patch(lambda count, device, queue=queue: torch.tensor(max(next(queue), 1.0), device=device))
            results.append(fn())
        self.monkeypatch.undo()
        return results


def _plan_inputs():
    g = torch.Generator().manual_seed(0)
    ego_future = torch.randn(2, STEPS, 2, generator=g).cumsum(1)
    mask = torch.ones(2, STEPS, dtype=torch.bool)
    mask[1, 3:] = False                                   # sample 1: 3 annotated steps, sample 0: 6
    offsets = torch.randn(2, 3, STEPS, 2, generator=g)
    command = torch.tensor([2, 0])
    scene = _no_scene(2)
    scene["agent_logits"][:, 0, 0] = 9.0                  # a confident car 1 m left of the first waypoint's path
    scene["agent_xy_m"][:, 0] = torch.tensor([1.0, 1.0])
    return offsets, command, ego_future, mask, scene


def _plan(rows, offsets, command, ego_future, mask, scene):
    return planning_loss(_trajectory(offsets[rows]), command[rows], _targets(ego_future[rows], mask[rows]),
                         config=CONFIG, **{k: v[rows] for k, v in scene.items()})


def test_a_batch_plan_loss_is_the_count_weighted_combination_of_its_samples():
    inputs = _plan_inputs()
    both = _plan(slice(0, 2), *inputs)
    first, second = _plan(slice(0, 1), *inputs), _plan(slice(1, 2), *inputs)
    # reg counts annotated offset coordinates (2 × 6 and 2 × 3); collision 2 × annotated steps (12 and 6)
    for name, (c0, c1) in {"plan.reg": (12, 6), "plan.collision": (12, 6)}.items():
        expected = (c0 * first[name] + c1 * second[name]) / (c0 + c1)
        assert first[name] > 0 and second[name] > 0, name
        assert math.isclose(both[name].item(), expected.item(), rel_tol=1e-5), name
        # a per-sample mean would differ here (different counts)
        assert not math.isclose(both[name].item(), ((first[name] + second[name]) / 2).item(), rel_tol=1e-3)


def test_two_simulated_ranks_give_the_one_process_plan_loss(monkeypatch):
    inputs = _plan_inputs()
    one = _plan(slice(0, 2), *inputs)
    ranks = SimulatedRanks(monkeypatch, planning_module).run(
        [lambda: _plan(slice(0, 1), *inputs), lambda: _plan(slice(1, 2), *inputs)])
    for name in one:
        averaged = (ranks[0][name] + ranks[1][name]) / 2
        assert math.isclose(averaged.item(), one[name].item(), rel_tol=1e-5, abs_tol=1e-7), name


def _prior(batch: int, tokens: int, seed: int) -> PriorOutput:
    g = torch.Generator().manual_seed(seed)
    latent = 4
    mu_p, mu_q = torch.randn(batch, tokens, latent, generator=g), torch.randn(batch, tokens, latent, generator=g)
    ls_p, ls_q = 0.3 * torch.randn(batch, tokens, latent, generator=g), 0.3 * torch.randn(batch, tokens, latent, generator=g)
    return PriorOutput(z=mu_q, prior_mu=mu_p, prior_log_sigma=ls_p, posterior_mu=mu_q, posterior_log_sigma=ls_q)


def _rows(prior: PriorOutput, rows: slice) -> PriorOutput:
    return PriorOutput(**{k: getattr(prior, k)[rows] for k in ("z", "prior_mu", "prior_log_sigma", "posterior_mu",
                                                               "posterior_log_sigma")})


@pytest.mark.parametrize("tokens", [1, 5])              # scene-pooled and per-instance latents
def test_kl_is_the_sum_over_latents_over_the_global_count(monkeypatch, tokens):
    prior = _prior(3, tokens, seed=tokens)
    one = kl_loss(prior)
    per_sample = [kl_loss(_rows(prior, slice(i, i + 1))) for i in range(3)]
    assert math.isclose(one.item(), (sum(per_sample) / 3).item(), rel_tol=1e-5)     # equal counts per sample
    # rank 0 holds sample 0, rank 1 samples 1 and 2 (unequal per-rank batches): counts 1·N and 2·N, mean 1.5·N
    ranks = SimulatedRanks(monkeypatch, kl_module).run([lambda: kl_loss(_rows(prior, slice(0, 1))),
                                                        lambda: kl_loss(_rows(prior, slice(1, 3)))])
    assert math.isclose(((ranks[0] + ranks[1]) / 2).item(), one.item(), rel_tol=1e-5)
    per_rank_means = (per_sample[0] + (per_sample[1] + per_sample[2]) / 2) / 2        # what per-rank means gave
    assert not math.isclose(per_rank_means.item(), one.item(), rel_tol=1e-3)


def _rows_of(batch, rows: slice):
    """Samples ``rows`` of a batch (every per-sample tensor and target list sliced)."""
    t = batch.targets
    targets = dataclasses.replace(t, **{f.name: (getattr(t, f.name)[rows]) for f in dataclasses.fields(t)})
    return dataclasses.replace(batch, images=batch.images[rows], ego2img=batch.ego2img[rows],
                               ego_motion=batch.ego_motion[rows], prev_valid=batch.prev_valid[rows],
                               command=batch.command[rows], ego_state=batch.ego_state[rows],
                               sample_seeds=batch.sample_seeds[rows], targets=targets)


def test_two_simulated_ranks_train_the_whole_model_like_one_process(monkeypatch):
    # Everything per-process by nature is switched off (frozen BatchNorm, no dropout); the VAE noise is keyed by
    # sample_seeds. Then the ranks' averaged gradients equal the one-process gradient of the whole batch.
    config = apply_overrides(tiny(), {"backbone.frozen_batchnorm": "true", "bev.dropout": "0",
                                      "detection.dropout": "0", "map.dropout": "0", "interaction.dropout": "0",
                                      "loss.score_threshold": "0", "interaction.map_score_threshold": "0",
                                      "history_frames": "1"})
    torch.manual_seed(0)
    model = GenAD(config).train()
    batch = dataclasses.replace(synthetic_batch(config, batch_size=2, seed=12), sample_seeds=torch.tensor([7, 8]))

    def gradients(part):
        model.zero_grad(set_to_none=True)
        out = model(part)
        out.loss.backward()
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        return out.loss.detach(), grads

    one_loss, one = gradients(batch)
    modules = (detection_module, map_module, motion_module, planning_module, kl_module)
    ranks = SimulatedRanks(monkeypatch, *modules).run([lambda: gradients(_rows_of(batch, slice(0, 1))),
                                                       lambda: gradients(_rows_of(batch, slice(1, 2)))])
    assert math.isclose(((ranks[0][0] + ranks[1][0]) / 2).item(), one_loss.item(), rel_tol=1e-4)
    assert set(one) == set(ranks[0][1]) == set(ranks[1][1])
    for name, grad in one.items():
        averaged = (ranks[0][1][name] + ranks[1][1][name]) / 2
        scale = grad.abs().max().item()
        assert (averaged - grad).abs().max().item() <= 1e-4 * scale + 1e-8, name
