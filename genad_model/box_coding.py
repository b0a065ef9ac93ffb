"""The 10-channel box code of the agent decoder and its inverse.

A box (``Targets.boxes`` layout, ego frame) is ``(x, y, z, w, l, h, yaw, vx, vy)``: centre in metres (z of the
box centre), size in metres, yaw in radians counter-clockwise from +x, velocity in m/s. Its code is
``(x, y, log w, log l, z, log h, sin yaw, cos yaw, vx, vy)``: the centre stays in metres (it is *not* scaled to
the perception range), so a matching cost or an L1 loss on codes compares centres in metres on both sides.
"""
from __future__ import annotations

import math

import torch

BOX_DIM = 9
CODE_DIM = 10


def encode_boxes(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 9) boxes → (..., 10) codes (non-finite velocities stay non-finite)."""
    if boxes.shape[-1] != BOX_DIM:
        raise ValueError(f"boxes must be (..., {BOX_DIM}) = x, y, z, w, l, h, yaw, vx, vy; got {tuple(boxes.shape)}")
    x, y, z, w, l, h, yaw, vx, vy = boxes.unbind(-1)
    return torch.stack([x, y, w.log(), l.log(), z, h.log(), yaw.sin(), yaw.cos(), vx, vy], -1)


def decode_boxes(codes: torch.Tensor) -> torch.Tensor:
    """(..., 10) codes → (..., 9) boxes; sizes are ``exp`` of the log channels, yaw = atan2(sin, cos) wrapped to
    [−π, π) (sin and cos need not be unit length)."""
    if codes.shape[-1] != CODE_DIM:
        raise ValueError(f"codes must be (..., {CODE_DIM}) = x, y, log w, log l, z, log h, sin, cos, vx, vy; "
                         f"got {tuple(codes.shape)}")
    x, y, log_w, log_l, z, log_h, sin, cos, vx, vy = codes.unbind(-1)
    yaw = torch.remainder(torch.atan2(sin, cos) + math.pi, 2.0 * math.pi) - math.pi
    return torch.stack([x, y, z, log_w.exp(), log_l.exp(), log_h.exp(), yaw, vx, vy], -1)
