"""What a GenAD network is made of: parameter counts per component, and a printable description."""
from __future__ import annotations

import json

from torch import nn

from genad_model.config import GenADConfig


def parameter_table(model: nn.Module) -> list[tuple[str, int, int]]:
    """(component, parameters, trainable parameters) for each top-level child, then ``total``."""
    rows = []
    for name, child in model.named_children():
        params = list(child.parameters())
        rows.append((name, sum(p.numel() for p in params), sum(p.numel() for p in params if p.requires_grad)))
    rows.append(("total", sum(r[1] for r in rows), sum(r[2] for r in rows)))
    return rows


def describe(config: GenADConfig, model: nn.Module) -> str:
    """The configuration as JSON followed by the parameter table."""
    lines = [json.dumps(config.to_dict(), indent=2), "", f"{'component':<14} {'parameters':>12} {'trainable':>12}"]
    lines += [f"{name:<14} {total:>12,} {trainable:>12,}" for name, total, trainable in parameter_table(model)]
    return "\n".join(lines)
