"""The presets, their validation and the round trip through a plain dict (what a checkpoint stores)."""
import dataclasses
import json

import pytest

from genad_model.config import (
    GenADConfig,
    TrajectoryConfig,
    apply_overrides,
    not_genad_settings,
    official,
    paper,
    preset,
    tiny,
)


def test_presets_differ_where_the_issue_says():
    p, o = paper(), official()
    assert (p.trajectory.latent_dim, p.trajectory.per_instance_latent, p.trajectory.gru_hidden) == (512, True, 512)
    assert (o.trajectory.latent_dim, o.trajectory.per_instance_latent) == (32, False)
    assert (o.trajectory.gru_layers, o.trajectory.gru_hidden) == (4, 128)
    assert (p.interaction.ego_agent_layers, o.interaction.ego_agent_layers) == (3, 1)
    assert p.backbone.depth == 50 and p.geometry.bev_h == p.geometry.bev_w == 100
    assert (p.map.instances, p.map.points, p.detection.queries) == (100, 20, 300)
    assert not p.bev.use_ego_status and o.bev.use_ego_status
    assert tiny().dim == 64


def test_bev_cells_are_0p6_by_0p3_m_at_paper_scale():
    g = paper().geometry
    assert (g.cell_x_m, g.cell_y_m) == (0.6, 0.3)


def test_gru_must_hold_the_instance_state():
    with pytest.raises(ValueError, match="gru_layers × gru_hidden"):
        GenADConfig(trajectory=TrajectoryConfig(gru_hidden=100, gru_layers=4))


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="official"):
        preset("huge")


@pytest.mark.parametrize("make", [paper, official, tiny])
def test_dict_round_trip_through_json(make):
    config = dataclasses.replace(make(), history_frames=1)
    restored = GenADConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert restored == config


def test_official_plan_l1_has_upstream_effective_weight():
    # Upstream (HEAD:1169-1176): Σ over the commanded mode of |pred − gt| (other modes masked to zero) divided by
    # all B · 3 modes · T · 2 elements, weight 1.0. genad's plan.reg divides by the commanded mode's elements only.
    import torch

    from genad_model.losses.planning import planning_loss
    from tests.genad_model.test_planning_loss import _no_scene, _targets, _trajectory

    assert official().loss.plan_reg == pytest.approx(1 / 3) and paper().loss.plan_reg == 1.0
    g = torch.Generator().manual_seed(0)
    b, t = 2, 6
    ego_future = torch.randn(b, t, 2, generator=g).cumsum(1)
    offsets = torch.randn(b, 3, t, 2, generator=g)
    command = torch.tensor([1, 2])
    gt = torch.diff(ego_future, dim=1, prepend=torch.zeros(b, 1, 2))
    cmd_mask = torch.nn.functional.one_hot(command, 3).float()[:, :, None, None]         # (B, 3, 1, 1)
    upstream = ((offsets - gt[:, None]).abs() * cmd_mask).sum() / (b * 3 * t * 2)
    losses = planning_loss(_trajectory(offsets), command, _targets(ego_future, torch.ones(b, t, dtype=torch.bool)),
                           config=official(), **_no_scene(b))
    assert losses["plan.reg"].item() == pytest.approx(upstream.item(), rel=1e-5)
    paper_losses = planning_loss(_trajectory(offsets), command,
                                 _targets(ego_future, torch.ones(b, t, dtype=torch.bool)), config=paper(), **_no_scene(b))
    assert paper_losses["plan.reg"].item() == pytest.approx(3 * upstream.item(), rel=1e-5)


def test_apply_overrides_converts_text_to_each_field_type():
    from genad_model.config import apply_overrides

    base = tiny()
    config = apply_overrides(base, {
        "bev.use_ego_status": "true", "interaction.ego_agent_interaction": "0", "bev.dropout": "0",
        "loss.plan_reg": "1/3", "geometry.x_range_m": "-29.06, 30.94", "backbone.depth": "18",
        "backbone.pretrained_path": "none", "history_frames": "1", "trajectory.latent_dim": 16,
        "loss.plan_collision_margin_m": [2.5, 1.0], "name": "tiny-ego"})
    assert config.bev.use_ego_status is True and config.interaction.ego_agent_interaction is False
    assert config.bev.dropout == 0.0 and isinstance(config.bev.dropout, float)
    assert config.loss.plan_reg == 1 / 3
    assert config.geometry.x_range_m == (-29.06, 30.94)
    assert config.backbone.depth == 18 and config.backbone.pretrained_path is None
    assert config.history_frames == 1 and config.trajectory.latent_dim == 16 and config.name == "tiny-ego"
    assert config.loss.plan_collision_margin_m == (2.5, 1.0)
    # untouched fields and the input config are unchanged
    assert config.map == base.map and config.bev.layers == base.bev.layers and not base.bev.use_ego_status
    assert apply_overrides(base, {"backbone.pretrained_path": "w.pth"}).backbone.pretrained_path == "w.pth"
    assert apply_overrides(base, {}) == base


@pytest.mark.parametrize("key, value, message", [
    ("bev.nope", "1", r"unknown model setting 'bev\.nope'; the keys of section 'bev' are bev\.layers, .*bev\.use_ego_status"),
    ("nope.layers", "1", r"no section 'nope'; sections are geometry, backbone, bev"),
    ("bev", "1", r"'bev' is a section"),
    ("bev.layers", "three", r"'bev\.layers': cannot use 'three'; expected int"),
    ("bev.layers", "none", r"'bev\.layers': cannot use 'none'"),
    ("bev.use_ego_status", "maybe", r"expected a bool"),
    ("geometry.x_range_m", "1,2,3", r"expected 2 comma-separated values"),
    ("backbone.depth", "101", r"expected one of 'tiny', 18, 34, 50"),
    ("dim", "100", r"gru_layers × gru_hidden"),                   # validation runs again
])
def test_apply_overrides_refuses_unknown_keys_and_bad_values(key, value, message):
    from genad_model.config import apply_overrides

    with pytest.raises(ValueError, match=message):
        apply_overrides(tiny(), {key: value})


def test_paper_with_ego_status_builds_the_ego_mlp():
    from genad_model.config import apply_overrides
    from genad_model.model import GenAD

    config = apply_overrides(paper(), {"bev.use_ego_status": "true"})
    assert config.bev.use_ego_status and config.name == "paper"
    assert GenAD(config).bev_encoder.ego_mlp is not None


def test_the_detection_aids_are_named_as_not_genad():
    assert [not_genad_settings(preset(n)) for n in ("paper", "official", "tiny")] == [(), (), ()]
    aided = apply_overrides(tiny(), {"loss.bev_heatmap": "3", "detection.query_init": "heatmap"})
    assert not_genad_settings(aided) == ("loss.bev_heatmap=3", "detection.query_init=heatmap")
