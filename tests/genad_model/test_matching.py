"""Hungarian matching vs brute force, hand-made costs, map orderings and the padded-ordering sentinel."""
import itertools
import math

import pytest
import torch

from genad_model.box_coding import encode_boxes
from genad_model.config import LossConfig
from genad_model.matching import (
    ORDERING_SENTINEL,
    detection_cost,
    hungarian,
    map_cost,
    map_orderings,
    match_map,
)


def brute_force_min(cost: torch.Tensor) -> float:
    nq, ng = cost.shape
    if nq >= ng:
        return min(sum(cost[q, g].item() for g, q in enumerate(qs)) for qs in itertools.permutations(range(nq), ng))
    return min(sum(cost[q, g].item() for q, g in enumerate(gs)) for gs in itertools.permutations(range(ng), nq))


def test_hand_made_3x2_example():
    # rows = predictions, columns = GT; the pairs (q1, g0) + (q0, g1) cost 2 + 1 = 3, every other pairing ≥ 4.
    cost = torch.tensor([[4.0, 1.0], [2.0, 8.0], [3.0, 3.0]])
    pred_idx, gt_idx = hungarian(cost)
    assert pred_idx.tolist() == [0, 1]
    assert gt_idx.tolist() == [1, 0]


@pytest.mark.parametrize("shape", [(4, 3), (5, 5), (3, 5), (6, 2), (1, 4)])
def test_matches_brute_force(shape):
    g = torch.Generator().manual_seed(sum(shape))
    for _ in range(5):
        cost = torch.rand(*shape, generator=g) * 10
        pred_idx, gt_idx = hungarian(cost)
        assert len(pred_idx) == min(shape)
        assert len(set(pred_idx.tolist())) == len(pred_idx) and len(set(gt_idx.tolist())) == len(gt_idx)
        assert cost[pred_idx, gt_idx].sum().item() == pytest.approx(brute_force_min(cost), abs=1e-5)


def test_empty_and_invalid_costs():
    pred_idx, gt_idx = hungarian(torch.zeros(5, 0))
    assert pred_idx.shape == (0,) and gt_idx.shape == (0,) and pred_idx.dtype == torch.long
    with pytest.raises(ValueError, match="non-finite"):
        hungarian(torch.tensor([[1.0, float("nan")]]))
    with pytest.raises(ValueError, match="cost must be"):
        hungarian(torch.zeros(3))


def focal_cost_by_hand(logit: float, alpha: float = 0.25, gamma: float = 2.0) -> float:
    p = 1.0 / (1.0 + math.exp(-logit))
    return alpha * (1 - p) ** gamma * -math.log(p) - (1 - alpha) * p ** gamma * -math.log(1 - p)


def test_detection_cost_by_hand():
    loss = LossConfig()
    logits = torch.tensor([[0.3, -1.2], [2.0, 0.5]])
    gt_boxes = torch.tensor([[1.0, 2.0, 0.5, 2.0, 4.0, 1.5, 0.3, float("nan"), 1.0],
                             [-3.0, 4.0, 1.0, 1.0, 1.0, 1.0, -2.0, 0.0, 0.0]])
    gt_labels = torch.tensor([1, 0])
    codes = torch.randn(2, 10, generator=torch.Generator().manual_seed(3))
    cost = detection_cost(logits, codes, gt_boxes, gt_labels, loss)
    for q in range(2):
        for n in range(2):
            b = gt_boxes[n].tolist()
            target = [b[0], b[1], math.log(b[3]), math.log(b[4]), b[2], math.log(b[5]), math.sin(b[6]), math.cos(b[6])]
            l1 = sum(abs(codes[q, c].item() - target[c]) for c in range(8))   # velocity (NaN here) is not used
            expected = 2.0 * focal_cost_by_hand(logits[q, gt_labels[n]].item()) + 0.25 * l1
            assert cost[q, n].item() == pytest.approx(expected, abs=1e-5)


def test_open_line_has_forward_and_reversed_orderings():
    line = torch.tensor([[[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]]])
    orderings, valid = map_orderings(line, torch.tensor([False]))
    assert orderings.shape == (1, 6, 3, 2)
    assert valid.tolist() == [[True, True, False, False, False, False]]
    torch.testing.assert_close(orderings[0, 0], line[0])
    torch.testing.assert_close(orderings[0, 1], torch.tensor([[2.0, 1.0], [1.0, 0.5], [0.0, 0.0]]))
    assert (orderings[0, 2:] == ORDERING_SENTINEL).all()


def test_closed_ring_has_every_cyclic_shift_in_both_directions():
    ring = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])    # points a b c d, not repeated
    a, b, c, d = ring.tolist()
    expected = [[a, b, c, d], [b, c, d, a], [c, d, a, b], [d, a, b, c],          # forward, starting at a, b, c, d
                [a, d, c, b], [b, a, d, c], [c, b, a, d], [d, c, b, a]]          # reversed, starting at a, b, c, d
    orderings, valid = map_orderings(ring[None], torch.tensor([True]))
    assert valid.all()
    assert orderings[0].tolist() == expected


def test_sentinel_ordering_is_never_chosen():
    loss = LossConfig()
    line = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]])
    orderings, valid = map_orderings(line, torch.tensor([False]))
    # A prediction sitting exactly on the sentinel would cost 0 against a padded slot if it could be chosen.
    pred = torch.full((1, 3, 2), ORDERING_SENTINEL)
    cost, ordering = map_cost(torch.zeros(1, 3), pred, orderings, valid, torch.tensor([0]), loss)
    assert ordering.item() in (0, 1)
    assert math.isfinite(cost.item()) and cost.item() > 1000


def test_map_matching_finds_the_equivalent_ordering():
    loss = LossConfig()
    ring = torch.tensor([[0.0, 0.0], [0.4, 0.0], [0.4, 0.3], [0.0, 0.3]])
    line = torch.tensor([[0.1, 0.9], [0.5, 0.9], [0.9, 0.8], [0.95, 0.5]])
    orderings, valid = map_orderings(torch.stack([ring, line]), torch.tensor([True, False]))
    # query 0 = the line reversed, query 1 = the ring reversed starting at point 2, query 2 = far away
    pred = torch.stack([line.flip(0), ring[[2, 1, 0, 3]], torch.full((4, 2), 5.0)])
    logits = torch.zeros(3, 3)
    pred_idx, gt_idx, order = match_map(logits, pred, orderings, valid, torch.tensor([1, 0]), loss)
    assert pred_idx.tolist() == [0, 1] and gt_idx.tolist() == [1, 0]
    assert order.tolist() == [1, 4 + 2]
    torch.testing.assert_close(orderings[gt_idx, order], pred[pred_idx])


def test_encode_used_by_cost_is_metric():
    # the L1 cost compares centres in metres: moving a prediction 1 m along x adds det_match_box · 1
    loss = LossConfig()
    box = torch.tensor([[5.0, -2.0, 0.8, 1.8, 4.5, 1.6, 0.2, 0.0, 0.0]])
    code = encode_boxes(box)
    shifted = code.clone()
    shifted[0, 0] += 1.0
    logits = torch.zeros(1, 10)
    difference = detection_cost(logits, shifted, box, torch.tensor([0]), loss) - \
        detection_cost(logits, code, box, torch.tensor([0]), loss)
    assert difference.item() == pytest.approx(loss.det_match_box, abs=1e-6)
