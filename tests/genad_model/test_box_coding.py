"""Box code round trip, hand-computed codes and yaw wrapping."""
import math

import pytest
import torch

from genad_model.box_coding import decode_boxes, encode_boxes


def test_encode_matches_hand_computed_code():
    box = torch.tensor([1.0, 2.0, 3.0, math.e, 1.0, math.e ** 2, math.pi / 2, 4.0, 5.0])
    expected = torch.tensor([1.0, 2.0, 1.0, 0.0, 3.0, 2.0, 1.0, 0.0, 4.0, 5.0])
    torch.testing.assert_close(encode_boxes(box), expected, atol=1e-6, rtol=0)


def test_round_trip_recovers_boxes():
    g = torch.Generator().manual_seed(0)
    boxes = torch.cat([torch.randn(2, 5, 3, generator=g) * 10, 0.5 + 4 * torch.rand(2, 5, 3, generator=g),
                       (torch.rand(2, 5, 1, generator=g) * 2 - 1) * math.pi * 0.999, torch.randn(2, 5, 2, generator=g)], -1)
    torch.testing.assert_close(decode_boxes(encode_boxes(boxes)), boxes, atol=1e-5, rtol=1e-5)


def test_decoded_yaw_is_wrapped_to_minus_pi_pi():
    yaws = torch.tensor([3.5, -4.0, 2 * math.pi + 0.1, math.pi])
    boxes = torch.zeros(4, 9)
    boxes[:, 3:6] = 1.0
    boxes[:, 6] = yaws
    decoded = decode_boxes(encode_boxes(boxes))[:, 6]
    expected = torch.tensor([3.5 - 2 * math.pi, -4.0 + 2 * math.pi, 0.1, -math.pi])
    torch.testing.assert_close(decoded, expected, atol=1e-5, rtol=0)


def test_decode_accepts_unnormalised_sin_cos():
    code = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0 * math.sin(0.7), 2.0 * math.cos(0.7), 0.0, 0.0])
    assert decode_boxes(code)[6].item() == pytest.approx(0.7, abs=1e-6)


def test_wrong_shapes_are_rejected():
    with pytest.raises(ValueError, match="boxes must be"):
        encode_boxes(torch.zeros(3, 7))
    with pytest.raises(ValueError, match="codes must be"):
        decode_boxes(torch.zeros(3, 9))
