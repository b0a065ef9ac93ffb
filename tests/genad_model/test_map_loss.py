"""Map loss: zero at perfect (equivalently ordered) predictions, hand-computed point and direction terms,
empty samples, names per layer."""
import dataclasses

import pytest
import torch

from genad_model.config import tiny
from genad_model.losses.map import map_loss
from genad_model.map_head import MapOutput
from genad_model.synthetic_batch import synthetic_batch

CONFIG = tiny()
C = CONFIG.map.num_classes


def output_from(logits: torch.Tensor, points: torch.Tensor) -> MapOutput:
    _, b, v, p, _ = points.shape
    return MapOutput(cls_logits=logits, points=points, tokens=torch.zeros(b, v, p, 4))


def with_map(points: list[torch.Tensor], labels: list[torch.Tensor], closed: list[torch.Tensor]):
    base = synthetic_batch(CONFIG, len(points)).targets
    return dataclasses.replace(base, map_points=points, map_labels=labels, map_closed=closed)


def test_perfect_predictions_in_any_equivalent_ordering_give_zero_loss():
    targets = synthetic_batch(CONFIG, batch_size=2, seed=1).targets    # lines and rings, 6 per sample
    layers, queries = 2, 9
    logits = torch.full((layers, 2, queries, C), -30.0)
    points = torch.zeros(layers, 2, queries, CONFIG.map.points, 2)
    for b in range(2):
        for i, (line, closed) in enumerate(zip(targets.map_points[b], targets.map_closed[b])):
            q = queries - 1 - i
            points[:, b, q] = line.roll(-3, 0).flip(0) if closed else line.flip(0)   # equivalent, not the original
            logits[:, b, q, targets.map_labels[b][i]] = 30.0
    terms = map_loss(output_from(logits, points), targets, CONFIG)
    assert set(terms) == {f"map.{p}{t}" for p in ("", "d0.") for t in ("cls", "pts", "dir")}
    for name, value in terms.items():
        assert 0.0 <= value.item() < 1e-6, name


def test_point_and_direction_terms_by_hand():
    # GT straight along +x; the prediction's last point turns 90° left: directions (1,0),(1,0) vs (1,0),(0,1)
    gt = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]])
    pred = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]).view(1, 1, 1, 3, 2)
    targets = with_map([gt], [torch.tensor([2])], [torch.tensor([False])])
    logits = torch.tensor([[0.0, 0.0, 0.0]]).view(1, 1, 1, 3)
    terms = map_loss(output_from(logits, pred), targets, CONFIG)
    # normalised L1: |Δx| = 1 m over the 60 m x-range, |Δy| = 1 m over the 30 m y-range
    assert terms["map.pts"].item() == pytest.approx(1.0 * (1 / 60 + 1 / 30), rel=1e-5)
    # 1 − cos: 0 for the first segment, 1 for the second
    assert terms["map.dir"].item() == pytest.approx(0.005 * 1.0, rel=1e-5)
    p = 0.5   # sigmoid(0): one positive (class 2) and two negatives
    focal = 0.25 * (1 - p) ** 2 * -torch.log(torch.tensor(p)).item() + 2 * 0.75 * p ** 2 * -torch.log(torch.tensor(1 - p)).item()
    assert terms["map.cls"].item() == pytest.approx(2.0 * focal, rel=1e-5)


def test_reversed_prediction_of_an_open_line_costs_nothing_but_a_ring_shift_of_a_line_does():
    gt = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.5], [3.0, 1.5]]])
    logits = torch.zeros(1, 1, 1, C)
    line = with_map([gt], [torch.tensor([0])], [torch.tensor([False])])
    reversed_terms = map_loss(output_from(logits, gt.flip(1).view(1, 1, 1, 4, 2)), line, CONFIG)
    assert reversed_terms["map.pts"].item() < 1e-7
    shifted_terms = map_loss(output_from(logits, gt.roll(1, 1).view(1, 1, 1, 4, 2)), line, CONFIG)
    assert shifted_terms["map.pts"].item() > 0.01      # a cyclic shift is equivalent only for rings
    ring = with_map([gt], [torch.tensor([0])], [torch.tensor([True])])
    ring_terms = map_loss(output_from(logits, gt.roll(1, 1).view(1, 1, 1, 4, 2)), ring, CONFIG)
    assert ring_terms["map.pts"].item() < 1e-7


def test_samples_without_ground_truth_only_have_background_classification():
    targets = with_map([torch.zeros(0, 3, 2)] * 2, [torch.zeros(0, dtype=torch.long)] * 2,
                       [torch.zeros(0, dtype=torch.bool)] * 2)
    logits = torch.zeros(1, 2, 4, C, requires_grad=True)
    points = torch.randn(1, 2, 4, 3, 2, requires_grad=True)
    terms = map_loss(output_from(logits, points), targets, CONFIG)
    # 2 samples × 4 queries × C classes, all background at p = 0.5, average factor clamped to 1
    expected = 2.0 * 2 * 4 * C * 0.75 * 0.25 * -torch.log(torch.tensor(0.5)).item()
    assert terms["map.cls"].item() == pytest.approx(expected, rel=1e-5)
    assert terms["map.pts"].item() == 0.0 and terms["map.dir"].item() == 0.0
    sum(terms.values()).backward()
    assert logits.grad.abs().sum() > 0


def test_point_count_mismatch_is_rejected():
    targets = with_map([torch.zeros(1, 5, 2)], [torch.tensor([0])], [torch.tensor([False])])
    with pytest.raises(ValueError, match="map_points"):
        map_loss(output_from(torch.zeros(1, 1, 1, C), torch.zeros(1, 1, 1, 3, 2)), targets, CONFIG)
