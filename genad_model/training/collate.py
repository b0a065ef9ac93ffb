"""Batching dataset items (``DataLoader(collate_fn=collate)``) and turning the batch into the network's input.

Images travel as uint8 (B, F, 6, H, W, 3) — 4× less inter-process and host-to-device traffic than float — and
are normalised on the device by :meth:`LoaderBatch.to_batch`, which also applies the GridMask to the current
frame in training.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Sequence

import numpy as np
import torch

from genad_model.batch import Batch, Targets
from genad_model.training.gridmask import GridMask
from genad_model.training.images import IMAGE_MEAN_RGB, IMAGE_STD_RGB


@dataclass(frozen=True)
class LoaderBatch:
    """B samples on the host (shapes as ``genad_model.batch.Batch``; F frames, 6 cameras, H × W input).

    - ``images`` (B, F, 6, H, W, 3) uint8 RGB, resized, photometric-distorted (training), zero-padded at the
      bottom/right; ``image_hw`` (B, F, 6, 2) int64: (h, w) of each image inside its padding;
    - ``ego2img`` (B, F, 6, 4, 4), ``ego_motion`` (B, F, 3), ``ego_state`` (B, F, 5) float32; ``prev_valid``
      (B, F) bool; ``command`` (B,) int64;
    - ``targets``: the training targets on the host (``genad_model.batch.Targets``);
    - ``sample_tokens`` (B,) str; ``sample_keys`` (B,) int64: each sample's 63-bit key (seed, epoch, index).
    """

    images: torch.Tensor
    image_hw: torch.Tensor
    ego2img: torch.Tensor
    ego_motion: torch.Tensor
    prev_valid: torch.Tensor
    command: torch.Tensor
    ego_state: torch.Tensor
    targets: Targets
    sample_tokens: list[str]
    sample_keys: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]

    def pin_memory(self) -> LoaderBatch:
        """A copy with every tensor in page-locked memory (``DataLoader(pin_memory=True)`` calls this)."""
        def pin(value):
            if isinstance(value, torch.Tensor):
                return value.pin_memory()
            if isinstance(value, list) and value and isinstance(value[0], torch.Tensor):
                return [v.pin_memory() for v in value]
            if isinstance(value, Targets):
                return Targets(**{f.name: pin(getattr(value, f.name)) for f in fields(value)})
            return value
        return LoaderBatch(**{f.name: pin(getattr(self, f.name)) for f in fields(self)})

    def to_batch(self, device: torch.device | str = "cpu", gridmask: GridMask | None = None,
                 with_targets: bool = True) -> Batch:
        """The network input on ``device``: images as float32 (x − mean) / std per RGB channel (0–255 units; the
        same as x/255 with mean/255 and std/255), the padding zero after normalisation (as upstream, which pads
        after normalising), and ``gridmask`` (training) on the current frame only, one mask per sample keyed by
        ``sample_keys``. ``sample_seeds`` = ``sample_keys``."""
        images = self.images.to(device, non_blocking=True).permute(0, 1, 2, 5, 3, 4).float()
        mean = torch.tensor(IMAGE_MEAN_RGB, device=images.device).view(3, 1, 1)
        std = torch.tensor(IMAGE_STD_RGB, device=images.device).view(3, 1, 1)
        images = (images - mean) / std
        h, w = images.shape[-2:]
        size = self.image_hw.to(images.device)
        inside = ((torch.arange(h, device=images.device).view(h, 1) < size[..., 0, None, None])
                  & (torch.arange(w, device=images.device).view(1, w) < size[..., 1, None, None]))   # (B, F, 6, H, W)
        images = images * inside[:, :, :, None].to(images.dtype)
        if gridmask is not None:
            images = torch.cat([images[:, :-1], gridmask(images[:, -1], self.sample_keys.tolist())[:, None]], dim=1)
        return Batch(images=images, ego2img=self.ego2img.to(device, non_blocking=True),
                     ego_motion=self.ego_motion.to(device, non_blocking=True),
                     prev_valid=self.prev_valid.to(device, non_blocking=True),
                     command=self.command.to(device, non_blocking=True),
                     ego_state=self.ego_state.to(device, non_blocking=True),
                     targets=self.targets.to(device) if with_targets else None,
                     sample_seeds=self.sample_keys.to(device, non_blocking=True))


def collate(samples: Sequence[dict[str, Any]]) -> LoaderBatch:
    """Stack ``ShardDataset`` items into a :class:`LoaderBatch` (per-sample targets stay lists)."""
    if not samples:
        raise ValueError("collate: no samples")

    def stack(name: str, dtype: torch.dtype) -> torch.Tensor:
        return torch.from_numpy(np.stack([np.asarray(s[name]) for s in samples])).to(dtype)

    def listed(name: str, dtype: torch.dtype) -> list[torch.Tensor]:
        return [torch.from_numpy(np.ascontiguousarray(s[name])).to(dtype) for s in samples]

    return LoaderBatch(
        images=stack("images", torch.uint8), image_hw=stack("image_hw", torch.int64),
        ego2img=stack("ego2img", torch.float32), ego_motion=stack("ego_motion", torch.float32),
        prev_valid=stack("prev_valid", torch.bool), command=stack("command", torch.int64),
        ego_state=stack("ego_state", torch.float32),
        targets=Targets(
            boxes=listed("boxes", torch.float32), labels=listed("labels", torch.int64),
            agent_future_xy=listed("agent_future_xy", torch.float32),
            agent_future_mask=listed("agent_future_mask", torch.bool),
            map_points=listed("map_points", torch.float32), map_labels=listed("map_labels", torch.int64),
            map_closed=listed("map_closed", torch.bool),
            ego_future_xy=stack("ego_future_xy", torch.float32),
            ego_future_mask=stack("ego_future_mask", torch.bool)),
        sample_tokens=[str(s["sample_token"]) for s in samples],
        sample_keys=torch.tensor([int(s["sample_key"]) for s in samples], dtype=torch.int64))
