"""Motion loss: zero for perfect predictions, hand-computed best mode, L1 and focal values."""
from __future__ import annotations

import math

import torch

from genad_model.batch import Targets
from genad_model.config import tiny
from genad_model.losses.motion import best_modes, motion_loss
from genad_model.trajectory_generator import TrajectoryOutput

STEPS, MODES = 6, 6


def _targets(futures: list[torch.Tensor], masks: list[torch.Tensor]) -> Targets:
    empty = torch.zeros(0)
    b = len(futures)
    return Targets(boxes=[torch.zeros(len(f), 9) for f in futures], labels=[torch.zeros(len(f), dtype=torch.long)
                                                                          for f in futures],
                   agent_future_xy=futures, agent_future_mask=masks, map_points=[empty] * b, map_labels=[empty] * b,
                   map_closed=[empty] * b, ego_future_xy=torch.zeros(b, STEPS, 2),
                   ego_future_mask=torch.ones(b, STEPS, dtype=torch.bool))


def _output(offsets: torch.Tensor, logits: torch.Tensor) -> TrajectoryOutput:
    return TrajectoryOutput(agent_offsets=offsets, agent_mode_logits=logits,
                            ego_offsets=torch.zeros(offsets.shape[0], 3, STEPS, 2))


def test_zero_when_predictions_equal_targets():
    g = torch.Generator().manual_seed(0)
    futures = [torch.randn(3, STEPS, 2, generator=g).cumsum(1), torch.randn(2, STEPS, 2, generator=g).cumsum(1)]
    masks = [torch.ones(3, STEPS, dtype=torch.bool), torch.ones(2, STEPS, dtype=torch.bool)]
    assignments = [(torch.tensor([4, 0, 2]), torch.tensor([0, 1, 2])), (torch.tensor([1, 3]), torch.tensor([1, 0]))]
    offsets = 5.0 + torch.randn(2, 5, MODES, STEPS, 2, generator=g)        # every mode far off…
    logits = torch.full((2, 5, MODES), -30.0)
    for b, (queries, gts) in enumerate(assignments):
        gt_offsets = torch.diff(futures[b], dim=1, prepend=torch.zeros(futures[b].shape[0], 1, 2))
        for q, gt in zip(queries.tolist(), gts.tolist()):
            offsets[b, q, 2] = gt_offsets[gt]                                 # …except mode 2, exact
            logits[b, q, 2] = 30.0
    losses = motion_loss(_output(offsets, logits), assignments, _targets(futures, masks), tiny())
    assert losses["motion.reg"].item() == 0.0
    assert losses["motion.cls"].item() < 1e-10


def test_hand_computed_values():
    config = tiny()
    # GT agent: 1 m per step forward, steps 5 and 6 not annotated.
    future = torch.stack([torch.arange(1.0, STEPS + 1), torch.zeros(STEPS)], -1)[None]
    mask = torch.tensor([[True] * 4 + [False] * 2])
    offsets = torch.zeros(1, 2, MODES, STEPS, 2)
    offsets[0, 0, 0, :, 0] = 1.0          # mode 0 follows the GT steps …
    offsets[0, 0, 0, 4:, 0] = 9.0         # … but runs away on the unannotated steps
    offsets[0, 0, 1, :, 0] = 1.5          # mode 1: 0.5 m too far every step
    logits = torch.zeros(1, 2, MODES)
    losses = motion_loss(_output(offsets, logits), [(torch.tensor([0]), torch.tensor([0]))],
                         _targets([future], [mask]), config)
    # Final step unannotated → best mode 0 (displacements × 0); L1 over the 4 annotated steps is 0.
    assert losses["motion.reg"].item() == 0.0
    # Focal with all logits 0 (p = 0.5): positive ¼·(½)²·ln 2, each negative ¾·(½)²·ln 2; 1 positive, 11 negatives.
    focal = 0.25 * 0.25 * math.log(2) + 11 * 0.75 * 0.25 * math.log(2)
    assert math.isclose(losses["motion.cls"].item(), config.loss.motion_cls * focal, rel_tol=1e-5)

    mask[:] = True
    losses = motion_loss(_output(offsets, logits), [(torch.tensor([0]), torch.tensor([0]))],
                         _targets([future], [mask]), config)
    # Final errors: mode 0 → |4 + 18 − 6| = 16, mode 1 → |9 − 6| = 3, others → 6: best is mode 1, L1 = 6 × 0.5.
    assert math.isclose(losses["motion.reg"].item(), config.loss.motion_reg * 3.0, rel_tol=1e-6)


def test_best_mode_by_final_displacement_matches_brute_force():
    g = torch.Generator().manual_seed(3)
    pred = torch.randn(4, MODES, STEPS, 2, generator=g)
    gt = torch.randn(4, STEPS, 2, generator=g)
    best = best_modes(pred, gt, torch.ones(4, dtype=torch.bool))
    for i in range(4):
        errors = [math.dist(pred[i, m].sum(0).tolist(), gt[i].sum(0).tolist()) for m in range(MODES)]
        assert best[i].item() == min(range(MODES), key=errors.__getitem__)


def test_no_matches_gives_finite_background_loss():
    offsets = torch.zeros(1, 2, MODES, STEPS, 2)
    logits = torch.zeros(1, 2, MODES)
    empty = torch.zeros(0, dtype=torch.long)
    losses = motion_loss(_output(offsets, logits), [(empty, empty)],
                         _targets([torch.zeros(0, STEPS, 2)], [torch.zeros(0, STEPS, dtype=torch.bool)]), tiny())
    assert losses["motion.reg"].item() == 0.0
    expected = 12 * 0.75 * 0.25 * math.log(2)             # 12 negatives, divided by max(matched, 1) = 1
    assert math.isclose(losses["motion.cls"].item(), tiny().loss.motion_cls * expected, rel_tol=1e-5)
