"""The batch plan: deterministic, scene-chunked, and split over processes so that W processes see exactly what
one process with the same global batch sees."""
import numpy as np
import pytest

from genad_model.training.sampler import EpochPlan, StepBatches

SCENES = tuple(s for s in range(10) for _ in range(7))          # 10 scenes × 7 keyframes = 70


def test_an_epoch_visits_every_keyframe_and_pads_by_wrapping():
    plan = EpochPlan(SCENES, global_batch=8, seed=3)
    assert plan.steps_per_epoch == 9                              # ceil(70 / 8)
    order = plan.order(0)
    assert len(order) == 72
    assert sorted(set(order.tolist())) == list(range(70))
    assert order[70:].tolist() == order[:2].tolist()              # wrapped round


def test_the_order_is_a_function_of_seed_and_epoch():
    a, b = EpochPlan(SCENES, 8, seed=3), EpochPlan(SCENES, 8, seed=3)
    assert np.array_equal(a.order(2), b.order(2))
    assert not np.array_equal(a.order(0), a.order(1))
    assert not np.array_equal(a.order(0), EpochPlan(SCENES, 8, seed=4).order(0))


def test_keyframes_of_a_chunk_of_scenes_stay_together():
    plan = EpochPlan(SCENES, 4, seed=0, chunk_scenes=2)
    scene = np.asarray(SCENES)[plan.order(0)[:70]]
    # 5 chunks of 2 scenes × 7 keyframes: each block of 14 consecutive keyframes comes from exactly 2 scenes
    for start in range(0, 70, 14):
        assert len(set(scene[start:start + 14])) == 2


def test_processes_split_each_global_batch_into_contiguous_slices():
    one = EpochPlan(SCENES, 4, seed=1)
    ranks = [EpochPlan(SCENES, 4, seed=1, rank=r, world_size=2) for r in range(2)]
    for step in (0, 5, 17, 18, 30):                               # 18 steps per epoch: across epochs
        assert one.batch_keys(step) == ranks[0].batch_keys(step) + ranks[1].batch_keys(step)
    assert ranks[1].local_batch == 2


def test_step_batches_resume_where_they_stopped():
    plan = EpochPlan(SCENES, 4, seed=1)
    full = list(StepBatches(plan, 0, 30))
    assert list(StepBatches(plan, 0, 12)) + list(StepBatches(plan, 12, 30)) == full
    assert full[20] == plan.batch_keys(20)
    assert {epoch for batch in full for _, epoch in batch} == {0, 1}   # 18 steps per epoch


def test_bad_plans_are_refused():
    with pytest.raises(ValueError, match="multiple of the number of processes"):
        EpochPlan(SCENES, 3, world_size=2)
    with pytest.raises(ValueError, match="no training keyframes"):
        EpochPlan((), 2)
