"""Detection loss: per decoder layer, Hungarian matching, focal classification and weighted L1 on box codes.

Terms (weights from ``LossConfig``): ``det.cls`` = det_cls · focal(all Q × K logits, matched queries one-hot,
the rest background) / n; ``det.box`` = det_box · Σ code_weights · |code − encode_boxes(GT)| over matched
queries and the target code's finite channels / n (a box with a NaN velocity keeps its position, size and yaw
regression and loses only the vx / vy channels); n = matched GT in the batch (mean over processes, ≥ 1). The final
layer gives ``det.cls``/``det.box``, earlier layers ``det.d0.cls``, ``det.d1.cls``, …
"""
from __future__ import annotations

import torch

from genad_model.batch import Targets
from genad_model.box_coding import encode_boxes
from genad_model.config import GenADConfig
from genad_model.detection_head import DetectionOutput
from genad_model.losses.focal import one_hot_targets, sigmoid_focal_loss
from genad_model.losses.reduction import average_factor
from genad_model.matching import match_detections


def layer_prefix(task: str, layer: int, layers: int) -> str:
    """``"det."`` for the final layer, ``"det.d0."`` … for the earlier ones."""
    return f"{task}." if layer == layers - 1 else f"{task}.d{layer}."


def check_targets(targets: Targets, batch: int, names: tuple[str, ...]) -> None:
    for name in names:
        if len(getattr(targets, name)) != batch:
            raise ValueError(f"targets.{name} must hold {batch} tensors (one per sample), "
                             f"got {len(getattr(targets, name))}")


def detection_loss(output: DetectionOutput, targets: Targets,
                   config: GenADConfig) -> tuple[dict[str, torch.Tensor], list[tuple[torch.Tensor, torch.Tensor]]]:
    """Named weighted loss terms and, per sample, the final layer's assignment (query indices, GT indices)."""
    layers, b, q, k = output.cls_logits.shape
    if output.box_codes.shape != (layers, b, q, 10):
        raise ValueError(f"box_codes must be {(layers, b, q, 10)} to match cls_logits, "
                         f"got {tuple(output.box_codes.shape)}")
    check_targets(targets, b, ("boxes", "labels"))
    cfg = config.loss
    code_weights = output.box_codes.new_tensor(cfg.det_code_weights)
    terms: dict[str, torch.Tensor] = {}
    assignment: list[tuple[torch.Tensor, torch.Tensor]] = []
    for layer in range(layers):
        logits, codes = output.cls_logits[layer], output.box_codes[layer]
        labels = torch.full((b, q), k, dtype=torch.long, device=logits.device)   # k = background
        pred_rows, target_rows = [], []
        assignment = []
        for i in range(b):
            gt_boxes, gt_labels = targets.boxes[i].reshape(-1, 9), targets.labels[i].reshape(-1)
            pred_idx, gt_idx = match_detections(logits[i], codes[i], gt_boxes, gt_labels, cfg)
            assignment.append((pred_idx, gt_idx))
            labels[i, pred_idx] = gt_labels[gt_idx]
            pred_rows.append(codes[i, pred_idx])
            target_rows.append(encode_boxes(gt_boxes[gt_idx]).to(codes.dtype))
        matched = sum(len(p) for p, _ in assignment)
        factor = average_factor(matched, logits.device)
        cls_targets = one_hot_targets(labels.flatten(), k).view(b, q, k).to(logits.dtype)
        cls = sigmoid_focal_loss(logits, cls_targets, cfg.focal_alpha, cfg.focal_gamma) / factor
        pred, target = torch.cat(pred_rows), torch.cat(target_rows)
        finite = torch.isfinite(target)             # per channel: a NaN velocity masks only vx / vy
        error = (pred - torch.where(finite, target, torch.zeros_like(target))).abs() * finite
        box = (error * code_weights).sum() / factor
        prefix = layer_prefix("det", layer, layers)
        terms[prefix + "cls"] = cfg.det_cls * cls
        terms[prefix + "box"] = cfg.det_box * box
    return terms, assignment
