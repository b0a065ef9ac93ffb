"""The optional BEV centre-heatmap head and loss (not GenAD; off in every preset)."""
import math

import torch

from genad_model.bev_heatmap import PRIOR_PROBABILITY, BEVHeatmapHead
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
