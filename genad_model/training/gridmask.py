"""GridMask augmentation (Chen et al. 2020) as the official GenAD / VAD config uses it on the current frame.

Upstream (``GridMask(True, True, rotate=1, offset=False, ratio=0.5, mode=1, prob=0.7)``, applied in
``extract_img_feat`` to the normalised (B·6, 3, H, W) images of the current frame) draws **one** mask per batch
with numpy's global generator. Here each sample gets its own mask, drawn from a generator keyed by the sample's
key (``ShardDataset``'s ``sample_key``), so a sample is masked the same whatever the batch, the process count
(DDP) or a resume; the mask is shared by the sample's 6 cameras, as upstream's by the whole batch.

One mask for an H × W image: with probability ``p``: a period d ~ U{2, …, H−1}, stripes of width
l = min(max(int(d·ratio + 0.5), 1), d − 1) starting at offsets ~ U{0, …, d−1} along rows and columns of a
1.5H × 1.5W canvas, cropped at its centre; mode 0 hides the stripes, mode 1 (official) the cells between them,
≈ (1 − ratio)² = 25 % of the pixels. ``rotate=1`` means no rotation, so none is implemented.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

#: Mixed into the sample key so that the mask's stream differs from every other use of the key.
_STREAM = 0x67726964   # "grid"


@dataclass(frozen=True)
class GridMask:
    """Per-sample GridMask (module docstring): ``p`` probability, ``ratio`` stripe width / period, ``mode`` 1 hides
    the cells between the stripes."""

    p: float = 0.7
    ratio: float = 0.5
    mode: int = 1
    use_h: bool = True
    use_w: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0 or not 0.0 < self.ratio < 1.0 or self.mode not in (0, 1):
            raise ValueError(f"GridMask needs 0 <= p <= 1, 0 < ratio < 1 and mode 0 or 1, got {self}")

    def mask(self, key: int, height: int, width: int) -> np.ndarray | None:
        """(H, W) float32, 1 = keep, 0 = hide, of the sample with ``key``; None when it draws no mask."""
        rng = np.random.default_rng((int(key), _STREAM))
        if rng.random() > self.p:
            return None
        hh, ww = int(1.5 * height), int(1.5 * width)
        d = int(rng.integers(2, height)) if height > 2 else 2
        length = min(max(int(d * self.ratio + 0.5), 1), d - 1)
        st_h, st_w = int(rng.integers(d)), int(rng.integers(d))
        keep = np.ones((hh, ww), dtype=bool)
        if self.use_h:
            keep[_stripes(hh, d, length, st_h), :] = False
        if self.use_w:
            keep[:, _stripes(ww, d, length, st_w)] = False
        top, left = (hh - height) // 2, (ww - width) // 2
        keep = keep[top:top + height, left:left + width]
        if self.mode == 1:
            keep = ~keep
        return keep.astype(np.float32)

    def __call__(self, images: torch.Tensor, keys: Sequence[int] | torch.Tensor) -> torch.Tensor:
        """``images`` (B, C, 3, H, W) normalised, one mask per sample (shared by its C cameras) → masked copy."""
        b, _, _, h, w = images.shape
        keys = [int(k) for k in keys]
        if len(keys) != b:
            raise ValueError(f"GridMask: {len(keys)} keys for a batch of {b}")
        masks = [self.mask(k, h, w) for k in keys]
        if all(m is None for m in masks):
            return images
        stack = np.stack([np.ones((h, w), np.float32) if m is None else m for m in masks])
        weight = torch.from_numpy(stack).to(device=images.device, dtype=images.dtype)
        return images * weight[:, None, None]


def _stripes(size: int, period: int, length: int, start: int) -> np.ndarray:
    """(size,) bool: rows s … s + length − 1 for s = start + period·i, i < size // period (upstream's loop)."""
    offset = np.arange(size) - start
    return (offset >= 0) & (offset // period < size // period) & (offset % period < length)
