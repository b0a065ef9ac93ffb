"""Camera images for the network: JPEG decode, photometric distortion, resize, pad, and the matching ``ego2img``.

Per camera: ``cv2.imdecode`` (BGR, the stored h × w) → photometric distortion (training) → resize to the input
width W keeping the aspect, W × round(h·W/w) (``INTER_AREA`` when shrinking, ``INTER_LINEAR`` when enlarging) →
RGB → zero-pad at the bottom and right to the input H × W (uint8). Normalisation ((x − mean) / std per RGB
channel, 0–255 units) and the zeroing of the padding after it happen on the device
(``genad_model.training.collate.LoaderBatch.to_batch``).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Normalisation of the RGB input (ImageNet statistics, 0–255 units, as the official config).
IMAGE_MEAN_RGB: tuple[float, float, float] = (123.675, 116.28, 103.53)
IMAGE_STD_RGB: tuple[float, float, float] = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class PhotometricSettings:
    """Upstream ``PhotoMetricDistortionMultiViewImage`` (every step with probability 0.5)."""

    brightness_delta: float = 32.0
    contrast_range: tuple[float, float] = (0.5, 1.5)
    saturation_range: tuple[float, float] = (0.5, 1.5)
    hue_delta: float = 18.0          # degrees
    swap_channels: bool = True       # upstream's last step: a random permutation of B, G, R


def decode_jpeg(data: bytes, where: str) -> np.ndarray:
    """(h, w, 3) uint8 BGR of JPEG bytes; ``where`` names the image in the error."""
    if len(data) == 0:
        raise ValueError(f"{where}: empty JPEG bytes (shards without images: convert without --no-images)")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{where}: the JPEG bytes do not decode")
    return image


def photometric_distortion(image_bgr: np.ndarray, rng: np.random.Generator,
                           settings: PhotometricSettings = PhotometricSettings()) -> np.ndarray:
    """Upstream's photometric distortion of a (h, w, 3) uint8 BGR image, its random draws from ``rng``.

    In float32 as upstream: brightness (+U(−32, 32)); contrast (×U(0.5, 1.5)) either before the HSV step or after
    it (a fair coin); in HSV (H in degrees, as ``cv2.cvtColor`` on float32) saturation ×U(0.5, 1.5) and hue
    +U(−18, 18) wrapped to [0, 360]; back to BGR; a random channel permutation. Each step has probability 0.5.
    The one difference from upstream: the result is rounded and clipped to uint8 (upstream keeps out-of-range
    floats up to the normalisation)."""
    s = settings
    img = image_bgr.astype(np.float32)
    if rng.integers(2):
        img += np.float32(rng.uniform(-s.brightness_delta, s.brightness_delta))
    contrast_last = rng.integers(2) == 0
    if not contrast_last and rng.integers(2):
        img *= np.float32(rng.uniform(*s.contrast_range))
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    if rng.integers(2):
        hsv[..., 1] *= np.float32(rng.uniform(*s.saturation_range))
    if rng.integers(2):
        hue = hsv[..., 0]
        hue += np.float32(rng.uniform(-s.hue_delta, s.hue_delta))
        hue[hue > 360] -= 360
        hue[hue < 0] += 360
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    if contrast_last and rng.integers(2):
        img *= np.float32(rng.uniform(*s.contrast_range))
    if s.swap_channels and rng.integers(2):
        img = img[..., rng.permutation(3)]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def resized_hw(height: int, width: int, input_width: int) -> tuple[int, int]:
    """(h, w) of an image of ``height`` × ``width`` scaled to the input width: (round(h·W/w), W)."""
    return int(round(height * input_width / width)), int(input_width)


def resize_pad_rgb(image_bgr: np.ndarray, image_hw: tuple[int, int], where: str) -> tuple[np.ndarray, tuple[int, int]]:
    """(the (H, W, 3) uint8 RGB network image, (h, w) of the resized image inside it, at the top left)."""
    height, width = image_bgr.shape[:2]
    h, w = resized_hw(height, width, image_hw[1])
    if h > image_hw[0]:
        raise ValueError(f"{where}: a {width}x{height} image resized to width {w} is {h} px high, more than the "
                         f"network input height {image_hw[0]} (GeometryConfig.image_hw {tuple(image_hw)})")
    if (h, w) != (height, width):
        interpolation = cv2.INTER_AREA if w < width else cv2.INTER_LINEAR
        image_bgr = cv2.resize(image_bgr, (w, h), interpolation=interpolation)
    out = np.zeros((image_hw[0], image_hw[1], 3), dtype=np.uint8)
    out[:h, :w] = image_bgr[..., ::-1]
    return out, (h, w)


def scale_ego2img(ego2img: np.ndarray, stored_wh: tuple[int, int], resized_wh: tuple[int, int]) -> np.ndarray:
    """(4, 4) ego → pixels of the resized image: diag(sx, sy, 1, 1) @ ``ego2img`` with sx = w_resized / w_stored,
    sy = h_resized / h_stored (padding at the bottom and right does not move pixels)."""
    sx = resized_wh[0] / stored_wh[0]
    sy = resized_wh[1] / stored_wh[1]
    return np.diag([sx, sy, 1.0, 1.0]) @ np.asarray(ego2img, dtype=np.float64).reshape(4, 4)
