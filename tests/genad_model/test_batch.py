"""Batch validation: shapes of every per-frame field, named in the error."""
import dataclasses

import pytest
import torch

from genad_model.config import tiny
from genad_model.synthetic_batch import synthetic_batch

CONFIG = tiny()


def test_synthetic_ego_state_is_one_uniform_circular_motion_row_per_frame():
    batch = synthetic_batch(CONFIG, batch_size=2, seed=0, with_targets=False)
    frames = CONFIG.history_frames + 1
    assert batch.ego_state.shape == (2, frames, 5)
    vx, vy, ax, ay, yaw_rate = batch.ego_state.unbind(-1)
    # the per-frame motion is v·dt forward and ω·dt of yaw (rows f > 0), dt = 0.5 s
    torch.testing.assert_close(batch.ego_motion[:, 1:, 0], 0.5 * vx[:, 1:])
    torch.testing.assert_close(batch.ego_motion[:, 1:, 2], 0.5 * yaw_rate[:, 1:])
    torch.testing.assert_close(ay, vx * yaw_rate)                    # centripetal acceleration v·ω
    assert (vy == 0).all() and (ax == 0).all()


@pytest.mark.parametrize("shape", [(2, 5), (2, 2, 5), (2, 3, 4)])
def test_ego_state_must_be_b_f_5(shape):
    batch = synthetic_batch(CONFIG, batch_size=2, seed=0, with_targets=False)
    with pytest.raises(ValueError, match=r"ego_state must have shape \(2, 3, 5\)"):
        dataclasses.replace(batch, ego_state=torch.zeros(shape))


def test_ego_state_may_be_absent():
    batch = synthetic_batch(CONFIG, batch_size=1, seed=0, with_targets=False)
    assert dataclasses.replace(batch, ego_state=None).ego_state is None


def test_sample_seeds_are_b_int64_and_travel_with_to():
    batch = synthetic_batch(CONFIG, batch_size=2, seed=0, with_targets=False)
    seeded = dataclasses.replace(batch, sample_seeds=torch.tensor([3, 4]))
    assert seeded.to("cpu").sample_seeds.tolist() == [3, 4]
    with pytest.raises(ValueError, match=r"sample_seeds must be \(2,\) int64"):
        dataclasses.replace(batch, sample_seeds=torch.tensor([3]))
    with pytest.raises(ValueError, match=r"sample_seeds must be \(2,\) int64"):
        dataclasses.replace(batch, sample_seeds=torch.tensor([3.0, 4.0]))
