"""Detection loss: zero at perfect predictions, closed-form focal and L1 values, NaN velocities, empty samples,
names per layer, and the returned assignment."""
import dataclasses
import math

import pytest
import torch

from genad_model.box_coding import encode_boxes
from genad_model.config import tiny
from genad_model.detection_head import DetectionOutput
from genad_model.losses.detection import detection_loss
from genad_model.losses.reduction import average_factor
from genad_model.synthetic_batch import synthetic_batch

CONFIG = tiny()
K = CONFIG.detection.num_classes


def output_from(logits: torch.Tensor, codes: torch.Tensor) -> DetectionOutput:
    """(L, B, Q, K) logits and (L, B, Q, 10) codes → a DetectionOutput (tokens/reference are not used by the loss)."""
    _, b, q, _ = logits.shape
    return DetectionOutput(cls_logits=logits, box_codes=codes, tokens=torch.zeros(b, q, 4),
                           reference=torch.zeros(b, q, 2))


def perfect_output(targets, queries: int, layers: int, perms: list[torch.Tensor]) -> DetectionOutput:
    """GT i of sample b at query perms[b][i]: its exact code and a confident logit; other queries far and negative."""
    b = len(targets.boxes)
    logits = torch.full((layers, b, queries, K), -30.0)
    codes = torch.zeros(layers, b, queries, 10)
    codes[..., 0] = 500.0
    for i, perm in enumerate(perms):
        gt_codes = encode_boxes(targets.boxes[i])
        codes[:, i, perm] = gt_codes
        logits[:, i, perm, targets.labels[i]] = 30.0
    return output_from(logits, codes)


def focal_by_hand(logit: float, positive: bool, alpha: float = 0.25, gamma: float = 2.0) -> float:
    p = 1.0 / (1.0 + math.exp(-logit))
    if positive:
        return alpha * (1 - p) ** gamma * -math.log(p)
    return (1 - alpha) * p ** gamma * -math.log(1 - p)


def test_perfect_predictions_give_zero_loss_and_the_right_assignment():
    targets = synthetic_batch(CONFIG, batch_size=2, seed=0).targets
    g = torch.Generator().manual_seed(0)
    perms = [torch.randperm(12, generator=g)[:len(boxes)] for boxes in targets.boxes]
    terms, assignment = detection_loss(perfect_output(targets, 12, 2, perms), targets, CONFIG)
    assert set(terms) == {"det.cls", "det.box", "det.d0.cls", "det.d0.box"}
    for name, value in terms.items():
        assert 0.0 <= value.item() < 1e-6, name
    for perm, (pred_idx, gt_idx) in zip(perms, assignment):
        assert perm[gt_idx].tolist() == pred_idx.tolist()
        assert sorted(gt_idx.tolist()) == list(range(len(perm)))


def test_focal_and_box_terms_equal_the_closed_form():
    box = torch.tensor([[4.0, -3.0, 0.9, 1.8, 4.4, 1.5, 0.4, 2.0, -1.0]])
    targets = dataclasses.replace(synthetic_batch(CONFIG, 1).targets, boxes=[box], labels=[torch.tensor([1])])
    logits = torch.tensor([[0.5, 1.0], [-1.0, 2.0]])                    # (Q = 2, K = 2)
    codes = torch.zeros(2, 10)
    codes[0] = encode_boxes(box)[0] + torch.tensor([1.0, 0, 0, 0, 0, 0, 0, 0, 2.0, 0])   # 1 m in x, 2 m/s in vx
    codes[1, 0] = 100.0                                                  # far away: never matched
    terms, assignment = detection_loss(output_from(logits[None, None], codes[None, None]), targets, CONFIG)
    assert assignment[0][0].tolist() == [0] and assignment[0][1].tolist() == [0]
    focal = (focal_by_hand(0.5, False) + focal_by_hand(1.0, True) + focal_by_hand(-1.0, False)
             + focal_by_hand(2.0, False))
    assert terms["det.cls"].item() == pytest.approx(2.0 * focal / 1, rel=1e-5)
    assert terms["det.box"].item() == pytest.approx(0.25 * (1.0 * 1.0 + 0.2 * 2.0), rel=1e-5)


@pytest.mark.parametrize("velocity, expected_velocity_term", [
    ((float("nan"), float("nan")), 0.0),          # both velocity channels masked
    ((float("nan"), -1.0), 0.2 * 3.0),            # only vx masked; vy off by 3 m/s at code weight 0.2
])
def test_a_nan_velocity_masks_only_the_velocity_channels(velocity, expected_velocity_term):
    box = torch.tensor([[4.0, -3.0, 0.9, 1.8, 4.4, 1.5, 0.4, *velocity]])
    targets = dataclasses.replace(synthetic_batch(CONFIG, 1).targets, boxes=[box], labels=[torch.tensor([0])])
    codes = torch.tensor([[4.0, -3.0, math.log(1.8), math.log(4.4), 0.9, math.log(1.5), math.sin(0.4),
                           math.cos(0.4), 0.0, 0.0]])
    codes += torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 5.0, -4.0]])   # x +1 m, log h +0.5, vx, vy off
    codes = codes[None, None].clone().requires_grad_()
    terms, _ = detection_loss(output_from(torch.zeros(1, 1, 1, K), codes), targets, CONFIG)
    # the centre and size channels are still regressed: 1.0 + 0.5 at weight 1, plus any finite velocity channel
    assert terms["det.box"].item() == pytest.approx(0.25 * (1.0 + 0.5 + expected_velocity_term), rel=1e-5)
    assert torch.isfinite(terms["det.cls"])
    terms["det.box"].backward()
    assert torch.isfinite(codes.grad).all()
    assert codes.grad[0, 0, 0, 8].item() == 0.0 and codes.grad[0, 0, 0, 0].item() != 0.0


def test_samples_without_ground_truth_only_have_background_classification():
    targets = dataclasses.replace(synthetic_batch(CONFIG, 2).targets, boxes=[torch.zeros(0, 9)] * 2,
                                  labels=[torch.zeros(0, dtype=torch.long)] * 2)
    logits = torch.tensor([-1.0, 0.0, 2.0]).view(1, 1, 3, 1).expand(1, 2, 3, 1).contiguous().requires_grad_()
    codes = torch.randn(1, 2, 3, 10, requires_grad=True)
    terms, assignment = detection_loss(output_from(logits, codes), targets, CONFIG)
    expected = 2.0 * 2 * sum(focal_by_hand(z, False) for z in (-1.0, 0.0, 2.0))   # average factor clamped to 1
    assert terms["det.cls"].item() == pytest.approx(expected, rel=1e-5)
    assert terms["det.box"].item() == 0.0
    assert all(len(p) == 0 and len(g) == 0 for p, g in assignment)
    sum(terms.values()).backward()
    assert logits.grad.abs().sum() > 0


def test_assignment_comes_from_the_final_layer():
    box = torch.tensor([[4.0, -3.0, 0.9, 1.8, 4.4, 1.5, 0.4, 0.0, 0.0]])
    targets = dataclasses.replace(synthetic_batch(CONFIG, 1).targets, boxes=[box], labels=[torch.tensor([0])])
    codes = torch.full((2, 1, 3, 10), 50.0)
    codes[0, 0, 2] = encode_boxes(box)[0]       # layer 0 predicts it at query 2
    codes[1, 0, 1] = encode_boxes(box)[0]       # the final layer at query 1
    _, assignment = detection_loss(output_from(torch.zeros(2, 1, 3, K), codes), targets, CONFIG)
    assert assignment[0][0].tolist() == [1]


def test_average_factor_is_the_count_clamped_when_not_distributed():
    assert average_factor(0, "cpu").item() == 1.0
    assert average_factor(7, "cpu").item() == 7.0
    assert average_factor(torch.tensor(0.25), "cpu").item() == 1.0
