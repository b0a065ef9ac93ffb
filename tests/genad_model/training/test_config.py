"""Training settings refuse values no run can use, naming the field as ``--set train.FIELD`` spells it."""
from __future__ import annotations

import pytest

from genad_model.training.config import TrainConfig, apply_train_overrides, official_train, tiny_train


@pytest.mark.parametrize("field, value", [("steps", 0), ("epochs", 0), ("batch_size", 0), ("threads", 0),
                                          ("workers", -1), ("ckpt_every", 0), ("val_every", -1), ("val_scenes", 0),
                                          ("lr", 0.0), ("lr", float("nan")), ("grad_clip", -1.0),
                                          ("gridmask_p", 1.5), ("min_lr_ratio", -0.1), ("betas", (0.9, 1.0)),
                                          ("device", "tpu"), ("amp", "fp16"), ("history_pool", 0), ("seed", -1)])
def test_a_value_out_of_range_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"train.{field}"):
        TrainConfig(**{field: value})


def test_the_presets_and_their_round_trip_are_valid():
    for cfg in (official_train(), tiny_train()):
        assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert TrainConfig(steps=None, val_scenes=None, val_every=0, grad_clip=0.0, gridmask_p=0.0).steps is None


def test_an_override_out_of_range_is_refused():
    with pytest.raises(ValueError, match=r"train.batch_size must be an integer >= 1, got 0"):
        apply_train_overrides(tiny_train(), {"batch_size": "0"})
