"""The prediction picture: size from the perception range, targets and predictions where they belong."""
import numpy as np
import torch

from genad_data.classes import DETECTION_CLASSES
from genad_data.drawing import CLASS_COLORS
from genad_model.config import tiny
from genad_model.model import GenAD
from genad_model.synthetic_batch import synthetic_batch
from genad_model.visualise import prediction_bev_image


def test_picture_size_and_the_ground_truth_ego_future_is_drawn():
    torch.manual_seed(0)
    config = tiny()
    batch = synthetic_batch(config, batch_size=2, seed=0)
    model = GenAD(config).eval()
    with torch.no_grad():
        out = model(batch)
    image = prediction_bev_image(config, batch, out, index=1, px_per_m=5.0)
    # 60 m + 2 × 2 m margin forward, 30 m + 2 × 2 m lateral, 5 px/m
    assert image.shape == (320, 170, 3) and image.dtype == np.uint8
    # the ground-truth ego future's last point (magenta) lands at its pixel: x up, y left
    x, y = batch.targets.ego_future_xy[1, -1].tolist()
    col, row = round((17.0 - y) * 5.0), round((32.0 - x) * 5.0)
    patch = image[row - 2:row + 3, col - 2:col + 3].reshape(-1, 3)
    assert ((patch == (255, 0, 255)).all(-1)).any()
    # with the threshold at 0 every query's box is drawn in its class colour
    everything = prediction_bev_image(config, batch, out, index=1, px_per_m=5.0, score_threshold=0.0)
    label = out.detection.cls_logits[-1, 1, 0].argmax().item()
    color = CLASS_COLORS[DETECTION_CLASSES[label]]
    assert ((everything == color).all(-1)).sum() > ((image == color).all(-1)).sum()
