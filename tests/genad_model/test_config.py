"""The presets, their validation and the round trip through a plain dict (what a checkpoint stores)."""
import dataclasses
import json

import pytest

from genad_model.config import (
    GenADConfig,
    TrajectoryConfig,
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
