"""The optimiser and learning-rate schedule of the official config (training.md §1.3).

Two AdamW parameter groups: the ResNet (``backbone.resnet.*``) at ``lr · backbone_lr_mult`` and everything else
at ``lr``; weight decay on all of them. The lr factor of iteration ``it`` (0-based) is mmcv's
``CosineAnnealing`` evaluated per **epoch** ``e = it // steps_per_epoch``:
``c(e) = r + (1 − r)·½(1 + cos(π·e / epochs))`` with ``r = min_lr_ratio``, times the linear warm-up per
**iteration** ``w(it) = 1 − (1 − it / warmup_iters)·(1 − warmup_ratio)`` while ``it < warmup_iters``.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from genad_model.training.config import TrainConfig

BACKBONE_PREFIX = "backbone.resnet."


def lr_factor(iteration: int, steps_per_epoch: int, epochs: int, config: TrainConfig) -> float:
    """The multiplier of every group's base lr at ``iteration`` (see the module docstring)."""
    epoch = min(iteration // max(steps_per_epoch, 1), epochs)
    r = config.min_lr_ratio
    factor = r + (1.0 - r) * 0.5 * (1.0 + math.cos(math.pi * epoch / max(epochs, 1)))
    if iteration < config.warmup_iters:
        factor *= 1.0 - (1.0 - iteration / config.warmup_iters) * (1.0 - config.warmup_ratio)
    return factor


def parameter_groups(model: nn.Module, config: TrainConfig) -> list[dict]:
    """``[{"name": "backbone", ...}, {"name": "other", ...}]`` of the trainable parameters."""
    backbone, other = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (backbone if name.startswith(BACKBONE_PREFIX) else other).append(p)
    return [{"name": "backbone", "params": backbone, "lr": config.lr * config.backbone_lr_mult},
            {"name": "other", "params": other, "lr": config.lr}]


def build_optimizer(model: nn.Module, config: TrainConfig, steps_per_epoch: int, epochs: int
                    ) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.LambdaLR]:
    """AdamW over the two groups and the per-iteration scheduler (call ``scheduler.step()`` after each step)."""
    groups = [g for g in parameter_groups(model, config) if g["params"]]
    optimizer = torch.optim.AdamW(groups, lr=config.lr, betas=config.betas, eps=config.adam_eps,
                                  weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda it: lr_factor(it, steps_per_epoch, epochs, config))
    return optimizer, scheduler
