"""Pretrain the tiny ResNet on the train split's camera images, for ``genad-model train --pretrained FILE``.

GenAD starts from an ImageNet-pretrained ResNet-50; nothing can be downloaded here, and the ``tiny`` backbone
has no public weights. This benchmark gives it the closest thing the shards allow: a supervised 2-D task on
the same train images, a per-class heatmap of the 3-D box centres projected into each camera (CenterNet's
focal loss, Gaussians of one cell at stride 8), as BEVFormer and UniAD start from an FCOS3D-pretrained backbone.
The boxes are those the GenAD loader keeps (inside the perception range), so objects beyond it are negatives.
The head (layer3 + upsampled layer4 → 3×3 conv → 1×1 conv) is thrown away; the file holds ``ResNet.state_dict()``,
the keys ``ImageBackbone.load_pretrained`` reads.

    python benchmarks/pretrain_backbone.py SHARDS --out tiny-pretrained.pt --steps 2000
    genad-model train SHARDS --pretrained tiny-pretrained.pt ...

It prints the loss every 100 steps and the CPU time taken (count it in a training budget).
"""
from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import torch
from torch import nn

from genad_model.backbone import TINY_WIDTHS, ResNet
from genad_model.config import preset
from genad_model.losses.bev_heatmap import draw_centres, heatmap_loss
from genad_model.training.data import DataConfig, ShardDataset, collate, worker_init
from genad_model.training.sampler import EpochPlan, StepBatches

STRIDE = 8          # the heatmap's stride: layer3 of the tiny ResNet


class CentreHeatmapNet(nn.Module):
    """The tiny ResNet (layer1…layer4) and a small head: (N, 3, H, W) → (N, K, ⌈H/8⌉, ⌈W/8⌉) logits."""

    def __init__(self, num_classes: int) -> None:
        super().__init__()
        self.resnet = ResNet("tiny", out_stage=4)
        c3, c4 = TINY_WIDTHS[2], TINY_WIDTHS[3]
        self.head = nn.Sequential(nn.Conv2d(c3 + c4, 64, 3, padding=1), nn.ReLU(inplace=True),
                                  nn.Conv2d(64, num_classes, 1))
        nn.init.constant_(self.head[-1].bias, -2.19)     # CenterNet's prior: sigmoid = 0.1

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        r = self.resnet
        x = r.maxpool(r.relu(r.bn1(r.conv1(images))))
        x = r.layer2(r.layer1(x))
        f3 = r.layer3(x)
        f4 = nn.functional.interpolate(r.layer4(f3), size=f3.shape[-2:], mode="nearest")
        return self.head(torch.cat([f3, f4], 1))


def image_targets(boxes: list[torch.Tensor], labels: list[torch.Tensor], ego2img: torch.Tensor, hw: tuple[int, int],
                  num_classes: int) -> torch.Tensor:
    """(B·6, K, h, w) targets: each box centre (ego frame, m) projected with ``ego2img`` (B, 6, 4, 4) into each
    camera; a Gaussian (one cell) about its cell, exactly 1 there, where the centre is in front (depth
    > 0.5 m) and inside the image."""
    b, cams = ego2img.shape[:2]
    h, w = (hw[0] + STRIDE - 1) // STRIDE, (hw[1] + STRIDE - 1) // STRIDE
    out = torch.zeros(b, cams, num_classes, h, w)
    for i in range(b):
        if not len(boxes[i]):
            continue
        centres = torch.cat([boxes[i][:, :3], torch.ones(len(boxes[i]), 1)], 1)        # (N, 4)
        for c in range(cams):
            p = centres @ ego2img[i, c].T
            depth = p[:, 2]
            front = depth > 0.5
            u = p[:, 0] / depth.clamp(min=1e-6)
            v = p[:, 1] / depth.clamp(min=1e-6)
            inside = front & (u >= 0) & (u < hw[1]) & (v >= 0) & (v < hw[0])
            draw_centres(out[i, c], (v[inside] / STRIDE).floor().tolist(), (u[inside] / STRIDE).floor().tolist(),
                         labels[i][inside].tolist())
    return out.flatten(0, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("shards", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="the ResNet state dict to write")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch-size", type=int, default=4, help="keyframes per step (6 images each)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    cfg = preset("tiny")
    dataset = ShardDataset(args.shards, "train", DataConfig.from_model(cfg.replace(history_frames=0), train=True),
                           seed=args.seed)
    plan = EpochPlan(tuple(int(s) for s in dataset.index.scene_of), args.batch_size, args.seed)
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=StepBatches(plan, 0, args.steps),
                                         num_workers=args.workers, collate_fn=collate, worker_init_fn=worker_init,
                                         prefetch_factor=4 if args.workers else None)
    net = CentreHeatmapNet(cfg.detection.num_classes)
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=0.01)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=args.lr, total_steps=args.steps,
                                                    pct_start=0.05)
    hw = tuple(cfg.geometry.image_hw)
    t0, cpu0, running = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF).ru_utime, []
    for step, loader_batch in enumerate(loader, start=1):
        batch = loader_batch.to_batch("cpu")
        images = batch.images[:, -1].flatten(0, 1)                                  # (B·6, 3, H, W)
        target = image_targets(batch.targets.boxes, batch.targets.labels, batch.ego2img[:, -1], hw,
                               cfg.detection.num_classes)
        loss = heatmap_loss(net(images), target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 35.0)
        optimizer.step()
        scheduler.step()
        running.append(loss.item())
        if step % 100 == 0 or step == args.steps:
            print(f"step {step}/{args.steps}  loss {sum(running) / len(running):.4f}  "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
            running = []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(net.resnet.state_dict(), args.out)
    cpu = resource.getrusage(resource.RUSAGE_SELF).ru_utime - cpu0
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime
    print(f"wrote {args.out}: {args.steps} steps, {time.perf_counter() - t0:.0f} s wall, "
          f"{cpu + children:.0f} CPU-s (this process and its loader workers)")


if __name__ == "__main__":
    main()
