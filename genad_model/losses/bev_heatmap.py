"""The auxiliary BEV centre-heatmap loss (``genad_model.bev_heatmap``): CenterNet's penalty-reduced focal loss."""
from __future__ import annotations

import torch

from genad_model.config import GeometryConfig
from genad_model.losses.reduction import average_factor

#: Standard deviation of a centre's Gaussian, in cells (along x and y).
SIGMA_CELLS = 1.0


def heatmap_targets(boxes: list[torch.Tensor], labels: list[torch.Tensor], geometry: GeometryConfig,
                    num_classes: int) -> torch.Tensor:
    """(B, num_classes, bev_h, bev_w) in [0, 1]: per sample and class, the maximum over its boxes of a Gaussian
    (``SIGMA_CELLS``) about the cell holding the box centre, which is exactly 1. ``boxes[i]`` (N_i, ≥ 2): centre
    x, y first (ego frame, m); ``labels[i]`` (N_i,) class ids. Boxes whose centre is outside the grid are left out."""
    h, w = geometry.bev_h, geometry.bev_w
    device = boxes[0].device if boxes else torch.device("cpu")
    out = torch.zeros(len(boxes), num_classes, h, w, device=device)
    for i, (b, lab) in enumerate(zip(boxes, labels)):
        if not len(b):
            continue
        r = torch.floor((b[:, 0] - geometry.x_range_m[0]) / geometry.cell_x_m)
        c = torch.floor((b[:, 1] - geometry.y_range_m[0]) / geometry.cell_y_m)
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w) & (lab >= 0) & (lab < num_classes)
        draw_centres(out[i], r[inside].tolist(), c[inside].tolist(), lab[inside].tolist())
    return out


def draw_centres(heatmap: torch.Tensor, rows: list[float], cols: list[float], classes: list[int],
                 sigma_cells: float = SIGMA_CELLS) -> None:
    """In place on ``heatmap`` (K, H, W): the maximum with a Gaussian (``sigma_cells``) about each cell
    (rows[j], cols[j]) in channel classes[j], exactly 1 at that cell."""
    h, w = heatmap.shape[-2:]
    r_grid = torch.arange(h, device=heatmap.device, dtype=heatmap.dtype)[:, None]
    c_grid = torch.arange(w, device=heatmap.device, dtype=heatmap.dtype)[None, :]
    for r, c, k in zip(rows, cols, classes):
        g = torch.exp(-((r_grid - r) ** 2 + (c_grid - c) ** 2) / (2 * sigma_cells ** 2))
        heatmap[k] = torch.maximum(heatmap[k], g)


def heatmap_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's focal loss of logits (B, K, H, W) against ``heatmap_targets``: cells with target 1 are
    positives (−(1−p)^α log p), the others negatives weighted by (1−t)^β (−p^α log(1−p)); the sum divided by the
    number of positives over the global batch (``average_factor``)."""
    log_p = torch.nn.functional.logsigmoid(logits)
    log_not_p = torch.nn.functional.logsigmoid(-logits)
    p = log_p.exp()
    positive = targets.eq(1.0)
    pos = -((1 - p) ** alpha) * log_p
    neg = -((1 - targets) ** beta) * (p ** alpha) * log_not_p
    total = torch.where(positive, pos, neg).sum()
    return total / average_factor(positive.sum(), logits.device)
