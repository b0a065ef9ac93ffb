"""The official optimiser and schedule (training.md §1.3), checked against hand-computed values."""
import math

import pytest

from genad_model.config import preset
from genad_model.model import GenAD
from genad_model.training.config import TrainConfig, apply_train_overrides, official_train
from genad_model.training.schedule import build_optimizer, lr_factor, parameter_groups


def test_warm_up_is_per_iteration_and_the_cosine_per_epoch():
    cfg = official_train()
    # iteration 0: the cosine at epoch 0 is 1, the warm-up starts at 1/3
    assert lr_factor(0, 3516, 60, cfg) == pytest.approx(1 / 3)
    # iteration 250: halfway through the warm-up, 1 − 0.5·(2/3)
    assert lr_factor(250, 3516, 60, cfg) == pytest.approx(1 - 0.5 * (2 / 3))
    assert lr_factor(500, 3516, 60, cfg) == pytest.approx(1.0)
    # constant within an epoch, then the next cosine value: r + (1 − r)·½(1 + cos(π/60))
    r = 1e-3
    assert lr_factor(3515, 3516, 60, cfg) == pytest.approx(1.0)
    assert lr_factor(3516, 3516, 60, cfg) == pytest.approx(r + (1 - r) * 0.5 * (1 + math.cos(math.pi / 60)))
    assert lr_factor(30 * 3516, 3516, 60, cfg) == pytest.approx(r + (1 - r) * 0.5)
    assert lr_factor(60 * 3516, 3516, 60, cfg) == pytest.approx(r)


def test_two_groups_the_resnet_at_a_tenth_the_fpn_at_full_lr():
    model = GenAD(preset("tiny"))
    groups = {g["name"]: g for g in parameter_groups(model, official_train())}
    names = {id(p): n for n, p in model.named_parameters()}
    assert all(names[id(p)].startswith("backbone.resnet.") for p in groups["backbone"]["params"])
    assert any(names[id(p)].startswith("backbone.neck.") for p in groups["other"]["params"])
    assert groups["backbone"]["lr"] == pytest.approx(2e-5) and groups["other"]["lr"] == pytest.approx(2e-4)
    trainable = sum(p.requires_grad for p in model.parameters())
    assert len(groups["backbone"]["params"]) + len(groups["other"]["params"]) == trainable


def test_the_scheduler_sets_each_group_from_its_own_base_lr():
    model = GenAD(preset("tiny"))
    optimizer, scheduler = build_optimizer(model, official_train(), steps_per_epoch=10, epochs=60)
    assert [g["weight_decay"] for g in optimizer.param_groups] == [0.01, 0.01]
    assert [g["lr"] for g in optimizer.param_groups] == pytest.approx([2e-5 / 3, 2e-4 / 3])
    for _ in range(600):
        optimizer.step()
        scheduler.step()
    factor = lr_factor(600, 10, 60, official_train())
    assert [g["lr"] for g in optimizer.param_groups] == pytest.approx([2e-5 * factor, 2e-4 * factor])


def test_train_overrides_convert_and_refuse_unknown_keys():
    cfg = apply_train_overrides(TrainConfig(), {"lr": "1e-3", "photometric": "false", "steps": "5",
                                                "betas": "0.8,0.9"})
    assert cfg.lr == 1e-3 and cfg.photometric is False and cfg.steps == 5 and cfg.betas == (0.8, 0.9)
    with pytest.raises(ValueError, match="unknown setting train.lrr"):
        apply_train_overrides(TrainConfig(), {"lrr": "1"})
    with pytest.raises(ValueError, match="train.lr='fast'"):
        apply_train_overrides(TrainConfig(), {"lr": "fast"})
