"""Map loss: per decoder layer, Hungarian matching with permutation-equivalent targets, focal classification,
point L1 and a direction term.

Terms (weights from ``LossConfig``): ``map.cls`` = map_cls · focal(all V × C logits) / n; ``map.pts`` =
map_pts · Σ |p̂ − ĝ| over matched instances' normalised points vs the chosen GT ordering / n; ``map.dir`` =
map_dir · Σ (1 − cos) between consecutive-point direction vectors in metres / n; n = matched GT in the batch
(mean over processes, ≥ 1). The final layer gives ``map.cls`` …, earlier layers ``map.d0.cls`` …
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from genad_model.batch import Targets
from genad_model.config import GenADConfig
from genad_model.losses.detection import check_targets, layer_prefix
from genad_model.losses.focal import one_hot_targets, sigmoid_focal_loss
from genad_model.losses.reduction import average_factor
from genad_model.map_head import MapOutput
from genad_model.matching import map_orderings, match_map
from genad_model.perception_decoder import normalise_xy


def map_loss(output: MapOutput, targets: Targets, config: GenADConfig) -> dict[str, torch.Tensor]:
    """Named weighted loss terms of every map decoder layer."""
    layers, b, v, c = output.cls_logits.shape
    p = output.points.shape[3]
    if output.points.shape != (layers, b, v, p, 2):
        raise ValueError(f"points must be (L, B, V, P, 2) with (L, B, V) = {(layers, b, v)} as cls_logits, "
                         f"got {tuple(output.points.shape)}")
    check_targets(targets, b, ("map_points", "map_labels", "map_closed"))
    cfg, geo = config.loss, config.geometry
    gt_labels = [labels.reshape(-1) for labels in targets.map_labels]
    gt_orderings, gt_orderings_hat, gt_valid = [], [], []
    for i in range(b):
        gt_points = targets.map_points[i].to(output.points.dtype)
        if gt_points.numel() == 0:
            gt_points = gt_points.reshape(0, p, 2)
        if gt_points.shape[1:] != (p, 2):
            raise ValueError(f"targets.map_points[{i}] must be (V_i, {p}, 2), got {tuple(gt_points.shape)}")
        orderings, valid = map_orderings(gt_points, targets.map_closed[i].reshape(-1))
        gt_orderings.append(orderings)
        gt_orderings_hat.append(normalise_xy(orderings, geo))
        gt_valid.append(valid)
    terms: dict[str, torch.Tensor] = {}
    for layer in range(layers):
        logits, points = output.cls_logits[layer], output.points[layer]
        points_hat = normalise_xy(points, geo)
        labels = torch.full((b, v), c, dtype=torch.long, device=logits.device)   # c = background
        pred_rows, target_rows = [], []
        for i in range(b):
            pred_idx, gt_idx, order = match_map(logits[i], points_hat[i], gt_orderings_hat[i], gt_valid[i],
                                                gt_labels[i], cfg)
            labels[i, pred_idx] = gt_labels[i][gt_idx]
            pred_rows.append(points[i, pred_idx])
            target_rows.append(gt_orderings[i][gt_idx, order])
        pred, target = torch.cat(pred_rows), torch.cat(target_rows)                  # (M, P, 2) metres
        factor = average_factor(pred.shape[0], logits.device)
        cls_targets = one_hot_targets(labels.flatten(), c).view(b, v, c).to(logits.dtype)
        cls = sigmoid_focal_loss(logits, cls_targets, cfg.focal_alpha, cfg.focal_gamma) / factor
        pts = (normalise_xy(pred, geo) - normalise_xy(target, geo)).abs().sum() / factor
        cosine = F.cosine_similarity(pred.diff(dim=1), target.diff(dim=1), dim=-1)
        direction = (1.0 - cosine).sum() / factor
        prefix = layer_prefix("map", layer, layers)
        terms[prefix + "cls"] = cfg.map_cls * cls
        terms[prefix + "pts"] = cfg.map_pts * pts
        terms[prefix + "dir"] = cfg.map_dir * direction
    return terms
