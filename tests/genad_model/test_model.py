"""The whole network: shapes through every stage, losses, gradients, overfitting one batch, ablations."""
import dataclasses

import pytest
import torch

from genad_model.config import (
    BackboneConfig,
    official,
    paper,
    tiny,
)
from genad_model.model import GenAD, count_parameters
from genad_model.synthetic_batch import synthetic_batch


def _small(config):
    """The same structure on small images (the BEV and every width unchanged)."""
    return dataclasses.replace(config, geometry=dataclasses.replace(config.geometry, image_hw=(64, 96)))


def _check_shapes(config, out, b):
    d, geo, det, mp, tr = config.dim, config.geometry, config.detection, config.map, config.trajectory
    a, m, t = det.queries, tr.modes, tr.steps
    assert out.bev.shape == (b, geo.bev_h * geo.bev_w, d)
    assert out.detection.cls_logits.shape == (det.layers, b, a, det.num_classes)
    assert out.detection.box_codes.shape == (det.layers, b, a, 10)
    assert out.detection.tokens.shape == (b, a, d)
    assert out.map.cls_logits.shape == (mp.layers, b, mp.instances, mp.num_classes)
    assert out.map.points.shape == (mp.layers, b, mp.instances, mp.points, 2)
    assert out.map.tokens.shape == (b, mp.instances, mp.points, d)
    assert out.instance_state.shape == (b, a * m + 1, 2 * d)
    assert out.trajectory.agent_offsets.shape == (b, a, m, t, 2)
    assert out.trajectory.agent_mode_logits.shape == (b, a, m)
    assert out.trajectory.ego_offsets.shape == (b, tr.ego_modes, t, 2)
    assert out.plan_xy.shape == (b, t, 2)
    for value in (out.bev, out.instance_state, out.trajectory.agent_offsets, out.plan_xy):
        assert value.dtype == torch.float32 and torch.isfinite(value).all()


def test_tiny_forward_shapes_and_losses_with_batch_2():
    torch.manual_seed(0)
    config = tiny()
    model = GenAD(config)
    batch = synthetic_batch(config, batch_size=2, seed=1)
    out = model(batch)
    _check_shapes(config, out, 2)
    expected = {"det.cls", "det.box", "map.cls", "map.pts", "map.dir", "motion.reg", "motion.cls",
                "plan.reg", "plan.boundary", "plan.collision", "plan.direction", "kl"}
    assert expected <= set(out.losses)
    assert all(v.dim() == 0 and torch.isfinite(v) for v in out.losses.values())
    if config.trajectory.per_instance_latent:
        assert out.prior.z.shape == (2, config.detection.queries * config.trajectory.modes + 1,
                                     config.trajectory.latent_dim)


def test_plan_is_the_cumulative_commanded_mode():
    torch.manual_seed(0)
    config = tiny()
    model = GenAD(config).eval()
    batch = synthetic_batch(config, batch_size=2, seed=2, with_targets=False)
    with torch.no_grad():
        out = model(batch)
    assert out.losses == {}
    for i in range(2):
        expected = out.trajectory.ego_offsets[i, batch.command[i]].cumsum(0)
        torch.testing.assert_close(out.plan_xy[i], expected)
    # agent trajectories: the decoded centre plus the running sum of the offsets, step by step
    centre = out.detection.box_codes[-1, 1, 3, :2]
    offsets = out.trajectory.agent_offsets[1, 3, 2]
    position = centre.clone()
    for t in range(offsets.shape[0]):
        position = position + offsets[t]
        torch.testing.assert_close(out.agent_trajectories_xy[1, 3, 2, t], position)


def test_official_structure_forward_shapes():
    torch.manual_seed(0)
    config = dataclasses.replace(_small(official()), history_frames=1)
    model = GenAD(config).eval()
    with torch.no_grad():
        out = model(synthetic_batch(config, batch_size=1, seed=0, with_targets=False))
    _check_shapes(config, out, 1)
    assert out.prior.z.shape == (1, 1, 32)          # one Gaussian per scene


def test_inference_is_deterministic_with_the_prior_mean():
    torch.manual_seed(0)
    config = tiny()
    model = GenAD(config).eval()
    batch = synthetic_batch(config, seed=3, with_targets=False)
    with torch.no_grad():
        a, b = model(batch), model(batch)
    torch.testing.assert_close(a.plan_xy, b.plan_xy, rtol=0, atol=0)
    torch.testing.assert_close(a.prior.z, a.prior.prior_mu)


def test_gradients_reach_every_learning_parameter_and_no_frozen_one():
    torch.manual_seed(0)
    config = tiny()
    # At initialisation every map / agent score is ≈ 0.01 (focal prior), below the 0.5 thresholds, so the
    # instance→map attention and the planning losses would see nothing: open the thresholds.
    config = dataclasses.replace(
        config, backbone=BackboneConfig(depth="tiny", frozen_stages=1, frozen_batchnorm=True),
        interaction=dataclasses.replace(config.interaction, map_score_threshold=0.0),
        loss=dataclasses.replace(config.loss, score_threshold=0.0))
    model = GenAD(config).train()
    batch = synthetic_batch(config, batch_size=2, seed=4)
    # The deformable offset/weight layers start at zero weight (Deformable DETR init), so the BEV positional
    # embeddings only receive gradient once those have moved: check after one optimiser step.
    optimiser = torch.optim.SGD(model.parameters(), lr=1e-2)
    model(batch).loss.backward()
    optimiser.step()
    optimiser.zero_grad(set_to_none=True)
    model(batch).loss.backward()
    frozen = [n for n, p in model.named_parameters() if not p.requires_grad]
    assert frozen and all(n.startswith("backbone.") for n in frozen)
    for name, p in model.named_parameters():
        if p.requires_grad:
            assert p.grad is not None and p.grad.abs().sum() > 0, f"no gradient reaches {name}"
        else:
            assert p.grad is None, f"frozen {name} received a gradient"


@pytest.mark.parametrize("switch", ["ego_agent_interaction", "trajectory_prior", "latent_generation"])
def test_ablation_switches_build_and_train(switch):
    torch.manual_seed(0)
    config = tiny()
    if switch == "ego_agent_interaction":
        config = dataclasses.replace(config, interaction=dataclasses.replace(config.interaction,
                                                                             ego_agent_interaction=False))
    else:
        config = dataclasses.replace(config, trajectory=dataclasses.replace(config.trajectory, **{switch: False}))
    model = GenAD(config)
    out = model(synthetic_batch(config, batch_size=2, seed=5))
    _check_shapes(config, out, 2)
    assert ("kl" in out.losses) == (switch != "trajectory_prior")
    out.loss.backward()


def test_tiny_has_one_to_two_million_parameters():
    assert 1.0e6 <= count_parameters(GenAD(tiny())) <= 2.0e6


def test_official_parameter_count_matches_the_reference_count():
    # ../shared/reference/genad_model.md §16.1 counts ≈ 47.2 M parameters for the official network from its
    # module shapes (ResNet-50 23.5 M + FPN 1.1 M + ≈ 22.6 M of transformer and heads).
    assert count_parameters(GenAD(official())) == pytest.approx(47.2e6, rel=0.02)


def test_tiny_overfits_one_batch():
    torch.manual_seed(0)
    config = dataclasses.replace(tiny(), history_frames=1)
    model = GenAD(config).train()
    batch = synthetic_batch(config, batch_size=1, seed=6)
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    first = None
    for step in range(120):
        out = model(batch)
        loss = out.loss
        first = loss.item() if first is None else first
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        optimiser.step()
    with torch.no_grad():
        final = model(batch).loss.item()     # still in training mode: the same terms as the first step
    assert final < 0.1 * first, (first, final)


@pytest.mark.slow
def test_paper_forward_and_backward_at_batch_1():
    torch.manual_seed(0)
    config = paper()
    model = GenAD(config).train()
    out = model(synthetic_batch(config, batch_size=1, seed=0))
    _check_shapes(config, out, 1)
    out.loss.backward()
    assert model.generator is not None


def _with_ego_status(config):
    return dataclasses.replace(config, bev=dataclasses.replace(config.bev, use_ego_status=True))


def test_every_frame_sees_its_own_ego_state():
    torch.manual_seed(0)
    config = _with_ego_status(tiny())
    model = GenAD(config).eval()
    batch = synthetic_batch(config, batch_size=2, seed=7, with_targets=False)
    g = torch.Generator().manual_seed(7)
    batch = dataclasses.replace(batch, ego_state=torch.randn(batch.ego_state.shape, generator=g))
    with torch.no_grad():
        got = model.encode_bev(batch)
        # the same recurrence written out: frame f's features, geometry, motion and its own state row
        prev = None
        for f in range(batch.num_frames):
            prev = model.bev_encoder(model.image_features(batch.images[:, f]), batch.ego2img[:, f], prev,
                                     batch.prev_valid[:, f], batch.ego_motion[:, f], batch.ego_state[:, f])
        oldest_zeroed = batch.ego_state.clone()
        oldest_zeroed[:, 0] = 0.0
        changed = model.encode_bev(dataclasses.replace(batch, ego_state=oldest_zeroed))
    torch.testing.assert_close(got, prev, rtol=0, atol=1e-5)
    assert not torch.allclose(got, changed, atol=1e-4)             # the oldest frame's state reaches the output


def test_the_history_pass_restores_each_submodule_training_flag():
    torch.manual_seed(0)
    config = dataclasses.replace(tiny(), history_frames=1)
    model = GenAD(config).train()
    model.backbone.eval()                       # e.g. a trainer freezing the backbone's BatchNorm statistics
    before = {name: m.training for name, m in model.named_modules()}
    assert not before["backbone"] and before["bev_encoder"] and before[""]
    seen = []
    hook = model.bev_encoder.register_forward_pre_hook(lambda m, args: seen.append(m.training))
    with torch.no_grad():
        model(synthetic_batch(config, batch_size=1, seed=8, with_targets=False))
    hook.remove()
    assert seen == [False, True]                # history frame in eval, the current frame in train
    assert {name: m.training for name, m in model.named_modules()} == before


def _frame(batch, f):
    """Frame f of a multi-frame batch as a single-frame batch (no targets)."""
    pick = slice(f, f + 1)
    return dataclasses.replace(batch, images=batch.images[:, pick], ego2img=batch.ego2img[:, pick],
                               ego_motion=batch.ego_motion[:, pick], prev_valid=batch.prev_valid[:, pick],
                               ego_state=batch.ego_state[:, pick], targets=None)


def test_walking_frames_with_the_cached_bev_equals_one_forward_over_all_frames():
    torch.manual_seed(0)
    config = _with_ego_status(tiny())
    model = GenAD(config).eval()
    batch = synthetic_batch(config, batch_size=2, seed=9, with_targets=False)
    g = torch.Generator().manual_seed(9)
    prev_valid = batch.prev_valid.clone()
    prev_valid[1, 1] = False                  # sample 1's scene starts at frame 1
    batch = dataclasses.replace(batch, prev_valid=prev_valid,
                                ego_state=torch.randn(batch.ego_state.shape, generator=g))
    assert batch.num_frames == 3 and not batch.prev_valid[:, 0].any()
    with torch.no_grad():
        whole = model(batch)
        first = model(_frame(batch, 0))        # frame 0: no previous BEV, as in the F = 3 pass
        # a cached BEV marked invalid is the same as none
        cells, dim = config.geometry.bev_h * config.geometry.bev_w, config.dim
        ignored = model(_frame(batch, 0), prev_bev=torch.randn(2, cells, dim, generator=g))
        out = first
        for f in (1, 2):
            out = model(_frame(batch, f), prev_bev=out.bev)
    torch.testing.assert_close(ignored.bev, first.bev, rtol=0, atol=1e-5)
    for got, expected in [(out.bev, whole.bev), (out.plan_xy, whole.plan_xy),
                          (out.detection.box_codes, whole.detection.box_codes),
                          (out.map.points, whole.map.points),
                          (out.trajectory.agent_offsets, whole.trajectory.agent_offsets)]:
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-5)


def test_a_cached_bev_needs_a_single_frame_batch():
    config = tiny()
    model = GenAD(config).eval()
    batch = synthetic_batch(config, batch_size=1, seed=0, with_targets=False)
    cells = config.geometry.bev_h * config.geometry.bev_w
    with pytest.raises(ValueError, match=r"single-frame batch \(F = 1\), got F = 3"):
        model(batch, prev_bev=torch.zeros(1, cells, config.dim))
    with pytest.raises(ValueError, match=r"prev_bev must have shape \(1, 576, 64\)"):
        model(_frame(batch, 2), prev_bev=torch.zeros(1, 10, config.dim))


def test_the_batch_sample_seeds_drive_the_latent_noise():
    torch.manual_seed(0)
    config = tiny()
    config = dataclasses.replace(config, trajectory=dataclasses.replace(config.trajectory, sample_at_inference=True))
    model = GenAD(config).eval()
    batch = dataclasses.replace(synthetic_batch(config, batch_size=2, seed=10, with_targets=False),
                                sample_seeds=torch.tensor([5, 6]))
    with torch.no_grad():
        out = model(batch, generator=torch.Generator().manual_seed(1))
    eps = (out.prior.z - out.prior.prior_mu) / out.prior.prior_log_sigma.exp()
    for b, seed in enumerate((5, 6)):
        expected = torch.randn(out.prior.z.shape[1:], generator=torch.Generator().manual_seed(seed))
        torch.testing.assert_close(eps[b], expected, rtol=0, atol=1e-4)


def test_ego_status_switched_on_by_override_trains_with_per_frame_states():
    from genad_model.config import apply_overrides

    torch.manual_seed(0)
    config = apply_overrides(tiny(), {"bev.use_ego_status": "true"})
    model = GenAD(config).train()
    batch = synthetic_batch(config, batch_size=2, seed=11)
    assert batch.ego_state.shape == (2, config.history_frames + 1, 5)
    out = model(batch)
    _check_shapes(config, out, 2)
    out.loss.backward()
    for name, p in model.bev_encoder.ego_mlp.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    with pytest.raises(ValueError, match="ego_state"):
        model(dataclasses.replace(batch, ego_state=None))
