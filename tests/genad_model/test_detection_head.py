"""Agent decoder: shapes for the tiny config, references and centres inside the range, gradients."""
import pytest
import torch

from genad_model.config import tiny
from genad_model.detection_head import AgentDecoder, DetectionOutput
from genad_model.perception_decoder import PerceptionDecoderLayer, denormalise_xy


@pytest.fixture(scope="module")
def decoded():
    config = tiny()
    torch.manual_seed(0)
    decoder = AgentDecoder(config)
    bev = torch.randn(2, config.geometry.bev_h * config.geometry.bev_w, config.dim)
    return config, decoder, bev, decoder(bev)


def test_output_shapes_tiny_batch_two(decoded):
    config, _, _, out = decoded
    det = config.detection
    assert isinstance(out, DetectionOutput)
    assert out.cls_logits.shape == (det.layers, 2, det.queries, det.num_classes)
    assert out.box_codes.shape == (det.layers, 2, det.queries, 10)
    assert out.tokens.shape == (2, det.queries, config.dim)
    assert out.reference.shape == (2, det.queries, 2)


def test_references_and_centres_stay_inside_the_range(decoded):
    config, _, _, out = decoded
    geo = config.geometry
    assert ((out.reference > 0) & (out.reference < 1)).all()
    assert not out.reference.requires_grad
    for channel, (lo, hi) in zip((0, 1, 4), (geo.x_range_m, geo.y_range_m, geo.z_range_m)):
        values = out.box_codes[..., channel]
        assert ((values > lo) & (values < hi)).all()
    # the refined reference is the last layer's predicted centre, normalised
    torch.testing.assert_close(denormalise_xy(out.reference, geo), out.box_codes[-1, ..., :2].detach())


def test_initial_classification_is_at_the_prior(decoded):
    _, _, _, out = decoded
    # bias −4.595 = logit(0.01); the last Linear's weights keep the logits near it
    assert abs(out.cls_logits.sigmoid().mean().item() - 0.01) < 0.01


def test_samples_are_decoded_independently(decoded):
    _, decoder, bev, _ = decoded
    decoder.eval()
    with torch.no_grad():
        both = decoder(bev)
        first = decoder(bev[:1])
    decoder.train()
    torch.testing.assert_close(both.box_codes[:, :1], first.box_codes, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(both.tokens[:1], first.tokens, atol=1e-5, rtol=1e-5)


def test_gradients_reach_query_table_and_every_branch():
    config = tiny()
    torch.manual_seed(1)
    decoder = AgentDecoder(config)
    bev = torch.randn(1, config.geometry.bev_h * config.geometry.bev_w, config.dim, requires_grad=True)
    out = decoder(bev)
    (out.cls_logits.pow(2).sum() + out.box_codes.pow(2).sum() + out.tokens.sum()).backward()
    dim = config.dim
    table_grad = decoder.query_table.weight.grad
    assert table_grad[:, :dim].abs().sum() > 0 and table_grad[:, dim:].abs().sum() > 0   # positional and content
    assert decoder.reference_proj.weight.grad.abs().sum() > 0
    for branches in (decoder.cls_branches, decoder.reg_branches):
        for branch in branches:
            assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in branch.parameters())
    assert bev.grad.abs().sum() > 0


def test_wrong_bev_shape_is_rejected():
    config = tiny()
    with pytest.raises(ValueError, match="bev must be"):
        AgentDecoder(config)(torch.zeros(1, 10, config.dim))


def test_cross_attention_samples_the_bev_cell_under_the_reference():
    # rows of the BEV run along x, columns along y: with zero offsets, identity projections and one head,
    # a query whose reference is the centre of cell (row i, column j) reads exactly that cell's feature.
    bev_h, bev_w, dim = 6, 4, 8
    layer = PerceptionDecoderLayer(dim, heads=1, points=2, ffn_dim=16, dropout=0.0)
    attention = layer.cross_attention
    with torch.no_grad():
        attention.sampling_offsets.bias.zero_()
        attention.value_proj.weight.copy_(torch.eye(dim))
        attention.output_proj.weight.copy_(torch.eye(dim))
    bev = torch.randn(1, bev_h * bev_w, dim, generator=torch.Generator().manual_seed(0))
    cells = [(0, 0), (5, 1), (2, 3)]
    reference = torch.tensor([[[(i + 0.5) / bev_h, (j + 0.5) / bev_w] for i, j in cells]])   # (x̂, ŷ)
    query = torch.randn(1, len(cells), dim)
    out = layer.cross_attend(query, torch.zeros_like(query), bev, reference, (bev_h, bev_w))
    expected = bev[0, [i * bev_w + j for i, j in cells]]
    torch.testing.assert_close(out[0], expected, atol=1e-5, rtol=1e-5)
