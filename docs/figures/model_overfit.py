"""Draw docs/images/model_overfit.png: the tiny GenAD on one synthetic batch before and after fitting it.

    python docs/figures/model_overfit.py [--steps 300] [--out docs/images/model_overfit.png]

It shows that every head learns end to end (boxes, map, agent futures, the plan); it is a picture, not a
benchmark of quality.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import cv2
import numpy as np
import torch

from genad_data.atomic_io import write_bytes
from genad_data.drawing import encode_png
from genad_model.config import tiny
from genad_model.model import GenAD
from genad_model.synthetic_batch import synthetic_batch
from genad_model.visualise import prediction_bev_image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", type=Path, default=Path("docs/images/model_overfit.png"))
    args = parser.parse_args()

    torch.manual_seed(0)
    config = dataclasses.replace(tiny(), history_frames=1)
    model = GenAD(config)
    batch = synthetic_batch(config, batch_size=1, seed=6)
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)

    def picture(title: str) -> np.ndarray:
        model.eval()
        with torch.no_grad():
            out = model(batch)
        model.train()
        return prediction_bev_image(config, batch, out, title=title)

    before = picture("tiny GenAD at initialisation")
    losses = []
    for step in range(args.steps):
        loss = model(batch).loss
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        optimiser.step()
        losses.append(loss.item())
        if step % 50 == 0:
            print(f"step {step:4d}  loss {loss.item():.3f}")
    after = picture(f"after {args.steps} steps on this batch (loss {losses[0]:.1f} -> {losses[-1]:.2f})")
    gap = np.full((before.shape[0], 8, 3), 255, np.uint8)
    write_bytes(args.out, encode_png(cv2.hconcat([before, gap, after])))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
