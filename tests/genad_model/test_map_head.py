"""Map decoder: shapes for the tiny config, points inside the range, class from the mean point feature,
gradients."""
import pytest
import torch

from genad_model.config import tiny
from genad_model.map_head import MapDecoder, MapOutput


@pytest.fixture(scope="module")
def decoded():
    config = tiny()
    torch.manual_seed(0)
    decoder = MapDecoder(config)
    bev = torch.randn(2, config.geometry.bev_h * config.geometry.bev_w, config.dim)
    return config, decoder, bev, decoder(bev)


def test_output_shapes_tiny_batch_two(decoded):
    config, _, _, out = decoded
    m = config.map
    assert isinstance(out, MapOutput)
    assert out.cls_logits.shape == (m.layers, 2, m.instances, m.num_classes)
    assert out.points.shape == (m.layers, 2, m.instances, m.points, 2)
    assert out.tokens.shape == (2, m.instances, m.points, config.dim)


def test_points_stay_inside_the_range(decoded):
    config, _, _, out = decoded
    geo = config.geometry
    x, y = out.points[..., 0], out.points[..., 1]
    assert ((x > geo.x_range_m[0]) & (x < geo.x_range_m[1])).all()
    assert ((y > geo.y_range_m[0]) & (y < geo.y_range_m[1])).all()


def test_class_comes_from_the_mean_point_feature(decoded):
    _, decoder, _, out = decoded
    expected = decoder.cls_branches[-1](out.tokens.mean(2))
    torch.testing.assert_close(out.cls_logits[-1], expected)


def test_samples_are_decoded_independently(decoded):
    _, decoder, bev, _ = decoded
    decoder.eval()
    with torch.no_grad():
        both = decoder(bev)
        second = decoder(bev[1:])
    decoder.train()
    torch.testing.assert_close(both.points[:, 1:], second.points, atol=1e-4, rtol=1e-5)


def test_gradients_reach_query_tables_and_every_branch():
    config = tiny()
    torch.manual_seed(1)
    decoder = MapDecoder(config)
    bev = torch.randn(1, config.geometry.bev_h * config.geometry.bev_w, config.dim)
    out = decoder(bev)
    (out.cls_logits.pow(2).sum() + out.points.pow(2).sum() + out.tokens.sum()).backward()
    dim = config.dim
    for table in (decoder.instance_table, decoder.point_table):
        assert table.weight.grad[:, :dim].abs().sum() > 0 and table.weight.grad[:, dim:].abs().sum() > 0
    for branches in (decoder.cls_branches, decoder.reg_branches):
        for branch in branches:
            assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in branch.parameters())


def test_wrong_bev_shape_is_rejected():
    config = tiny()
    with pytest.raises(ValueError, match="bev must be"):
        MapDecoder(config)(torch.zeros(1, config.geometry.bev_h * config.geometry.bev_w, config.dim + 1))
