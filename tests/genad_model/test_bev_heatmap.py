"""The optional BEV centre-heatmap head and loss (not GenAD; off in every preset)."""
import math

import pytest
import torch

from genad_model.bev_heatmap import PRIOR_PROBABILITY, BEVHeatmapHead, heatmap_peaks
from genad_model.config import GeometryConfig, apply_overrides, preset
from genad_model.losses.bev_heatmap import SIGMA_CELLS, heatmap_loss, heatmap_targets
from genad_model.model import GenAD
from genad_model.synthetic_batch import synthetic_batch

# 60 m x 30 m on a 6 x 3 grid: 10 m cells along x (rows), 10 m along y (columns)
GEO = GeometryConfig(x_range_m=(-30.0, 30.0), y_range_m=(-15.0, 15.0), bev_h=6, bev_w=3)


def test_targets_peak_at_the_centre_cell_and_gaussian_around_it():
    boxes = [torch.tensor([[12.0, -4.0, 1.0], [100.0, 0.0, 0.0]])]      # row floor(42/10) = 4, column floor(11/10) = 1
    labels = [torch.tensor([2, 0])]                                        # the second box lies outside the grid
    t = heatmap_targets(boxes, labels, GEO, num_classes=3)
    assert t.shape == (1, 3, 6, 3)
    assert t[0, 2, 4, 1] == 1.0 and int(t.eq(1.0).sum()) == 1
    assert math.isclose(float(t[0, 2, 3, 1]), math.exp(-1 / (2 * SIGMA_CELLS ** 2)), rel_tol=1e-6)
    assert math.isclose(float(t[0, 2, 5, 2]), math.exp(-2 / (2 * SIGMA_CELLS ** 2)), rel_tol=1e-6)
    assert t[0, :2].abs().sum() == 0                                       # other classes, and the outside box


def test_loss_closed_form_at_zero_logits():
    # p = 1/2 everywhere: a positive costs (1/2)^2 log 2, a negative with target t costs (1 - t)^4 (1/2)^2 log 2
    targets = torch.zeros(1, 1, 2, 2)
    targets[0, 0, 0, 0], targets[0, 0, 0, 1] = 1.0, 0.5
    loss = heatmap_loss(torch.zeros(1, 1, 2, 2), targets)
    log2 = math.log(2.0)
    expected = 0.25 * log2 + (0.5 ** 4) * 0.25 * log2 + 2 * 0.25 * log2     # one positive: divided by 1
    assert math.isclose(float(loss), expected, rel_tol=1e-6)


def test_head_starts_at_the_prior_and_reads_rows_as_x():
    cfg = apply_overrides(preset("tiny"), {"loss.bev_heatmap": "1"})
    torch.manual_seed(0)
    head = BEVHeatmapHead(cfg)
    h, w, d = cfg.geometry.bev_h, cfg.geometry.bev_w, cfg.dim
    bev = torch.zeros(1, h * w, d)
    torch.nn.init.zeros_(head.net[0].bias)
    logits = head(bev)
    assert logits.shape == (1, cfg.detection.num_classes, h, w)
    assert torch.allclose(logits.sigmoid(), torch.full_like(logits, PRIOR_PROBABILITY), atol=1e-6)
    r, c = 5, 7                                   # BEV token r * bev_w + c is grid cell (row r: x, column c: y)
    bev[0, r * w + c] = 1.0
    changed = (head(bev) - logits).abs().sum(dim=(0, 1)) > 0
    assert changed[r, c] and changed[r - 1:r + 2, c - 1:c + 2].all()      # the 3x3 conv's reach, nothing else
    assert int(changed.sum()) == 9


def test_off_by_default_and_a_loss_term_when_on():
    assert GenAD(preset("tiny")).bev_heatmap is None
    cfg = apply_overrides(preset("tiny"), {"loss.bev_heatmap": "0.5"})
    torch.manual_seed(0)
    model = GenAD(cfg)
    out = model(synthetic_batch(cfg, batch_size=2, seed=1))
    assert "bev.heatmap" in out.losses and torch.isfinite(out.losses["bev.heatmap"])
    out.loss.backward()
    assert model.bev_heatmap.net[0].weight.grad.abs().sum() > 0


def test_peaks_are_local_maxima_highest_first():
    logits = torch.full((1, 2, 6, 3), -5.0)
    logits[0, 1, 4, 1] = 3.0            # a peak of class 1 ...
    logits[0, 1, 3, 1] = 2.0            # ... and its neighbour, suppressed by the 3x3 max-pool
    logits[0, 0, 0, 2] = 1.0            # a weaker peak of class 0 in a corner
    scores, classes, cells = heatmap_peaks(logits, 3)
    assert classes[0, :2].tolist() == [1, 0]
    assert cells[0, :2].tolist() == [4 * 3 + 1, 0 * 3 + 2]            # row-major, rows along x
    assert torch.allclose(scores[0, :2], torch.tensor([3.0, 1.0]).sigmoid())
    # the next pick is a cell of the flat background (a plateau is its own maximum), never the suppressed neighbour
    assert torch.isclose(scores[0, 2], torch.tensor(-5.0).sigmoid())
    assert (int(classes[0, 2]), int(cells[0, 2])) != (1, 3 * 3 + 1)


def test_heatmap_query_init_starts_queries_at_the_peaks():
    cfg = apply_overrides(preset("tiny"), {"loss.bev_heatmap": "1", "detection.query_init": "heatmap",
                                           "detection.queries": "2"})
    torch.manual_seed(0)
    decoder = GenAD(cfg).agent_decoder
    h, w, d = cfg.geometry.bev_h, cfg.geometry.bev_w, cfg.dim
    logits = torch.full((1, cfg.detection.num_classes, h, w), -9.0)
    logits[0, 3, 10, 20] = 4.0
    logits[0, 0, 2, 5] = 2.0
    bev = torch.randn(1, h * w, d)
    query_pos, query, reference = decoder.initial_queries(bev, logits)
    # the cell centres in normalised (x̂, ŷ): ((row + 0.5) / bev_h, (column + 0.5) / bev_w)
    assert torch.allclose(reference[0, :, :2], torch.tensor([[10.5 / h, 20.5 / w], [2.5 / h, 5.5 / w]]))
    expected = bev[0, [10 * w + 20, 2 * w + 5]] + decoder.class_embedding.weight[[3, 0]]
    assert torch.allclose(query[0], expected)
    assert torch.allclose(query_pos[0], decoder.position_mlp(reference[0, :, :2]))
    out = decoder(bev, logits)
    assert out.box_codes.shape == (cfg.detection.layers, 1, 2, 10)


def test_heatmap_query_init_needs_the_heatmap_and_trains_every_parameter():
    with pytest.raises(ValueError, match="loss.bev_heatmap > 0"):
        apply_overrides(preset("tiny"), {"detection.query_init": "heatmap"})
    cfg = apply_overrides(preset("tiny"), {"loss.bev_heatmap": "1", "detection.query_init": "heatmap"})
    torch.manual_seed(0)
    model = GenAD(cfg)
    assert not hasattr(model.agent_decoder, "query_table")
    with pytest.raises(ValueError, match="heatmap_logits"):
        model.agent_decoder(torch.zeros(1, cfg.geometry.bev_h * cfg.geometry.bev_w, cfg.dim))
    model(synthetic_batch(cfg, batch_size=2, seed=1)).loss.backward()
    unused = [n for n, p in model.named_parameters() if p.grad is None]
    assert unused == []
    model.eval()
    with torch.no_grad():                          # inference (no targets) runs the heatmap head for the queries
        out = model(synthetic_batch(cfg, batch_size=1, seed=2, with_targets=False))
    assert out.detection.box_codes.shape[2] == cfg.detection.queries
