"""Camera images: ego2img after the resize, resize and padding, the photometric distortion's steps."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from genad_model.training.images import decode_jpeg, photometric_distortion, resize_pad_rgb, resized_hw, scale_ego2img


def front_camera_ego2img(f: float = 1000.0, cx: float = 800.0, cy: float = 450.0) -> np.ndarray:
    """A pinhole camera at the ego origin looking along +x (optical z = ego x, x = −ego y, y = −ego z)."""
    k = np.eye(4)
    k[:3, :3] = [[f, 0, cx], [0, f, cy], [0, 0, 1]]
    ego2cam = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=float)
    return k @ ego2cam


def project(m: np.ndarray, point) -> tuple[float, float]:
    p = m @ np.array([*point, 1.0])
    return p[0] / p[2], p[1] / p[2]


def test_ego2img_is_scaled_by_the_resize_ratio_of_each_axis():
    m = front_camera_ego2img()
    # ego (10, 1, 0.5): camera (−1, −0.5, 10) → u = 1000·(−1)/10 + 800 = 700, v = 1000·(−0.5)/10 + 450 = 400
    assert project(m, (10, 1, 0.5)) == pytest.approx((700, 400))
    # 1600×900 → 640×360 (the official 0.4): (280, 160)
    assert resized_hw(900, 1600, 640) == (360, 640)
    assert project(scale_ego2img(m, (1600, 900), (640, 360)), (10, 1, 0.5)) == pytest.approx((280, 160))
    # 1600×900 → width 100: height round(56.25) = 56, so sy = 56/900 differs from sx = 100/1600
    assert resized_hw(900, 1600, 100) == (56, 100)
    u, v = project(scale_ego2img(m, (1600, 900), (100, 56)), (10, 1, 0.5))
    assert (u, v) == pytest.approx((700 * 100 / 1600, 400 * 56 / 900))


def test_resize_pads_bottom_and_right_and_converts_to_rgb():
    bgr = np.zeros((90, 160, 3), np.uint8)
    bgr[..., 0] = 200                                         # blue in BGR
    out, (h, w) = resize_pad_rgb(bgr, (96, 160), "test")
    assert out.shape == (96, 160, 3) and (h, w) == (90, 160)
    assert (out[:90, :, 2] == 200).all() and (out[:90, :, :2] == 0).all()        # blue is the last RGB channel
    assert (out[90:] == 0).all()
    half, (h, w) = resize_pad_rgb(np.full((180, 320, 3), 7, np.uint8), (96, 160), "test")
    assert (h, w) == (90, 160) and (half[:90] == 7).all() and (half[90:] == 0).all()
    with pytest.raises(ValueError, match="more than the network input height"):
        resize_pad_rgb(np.zeros((200, 160, 3), np.uint8), (96, 160), "cam X")


class ScriptedRng:
    """Stands in for a numpy Generator: integers / uniform / permutation answer from scripts."""

    def __init__(self, integers, uniforms, permutation=(0, 1, 2)):
        self._i, self._u, self._p = list(integers), list(uniforms), np.array(permutation)

    def integers(self, n):
        return self._i.pop(0)

    def uniform(self, lo, hi):
        return self._u.pop(0)

    def permutation(self, n):
        return self._p


def test_photometric_steps_by_hand():
    grey = np.full((4, 4, 3), 100, np.uint8)                  # saturation 0: the HSV round trip is exact
    # brightness on (+10), contrast after HSV (mode draw 0) and on (×0.5), saturation off, hue off, no swap
    rng = ScriptedRng(integers=[1, 0, 0, 0, 1, 0], uniforms=[10.0, 0.5])
    assert (photometric_distortion(grey, rng) == 55).all()    # (100 + 10) · 0.5
    # contrast before HSV (mode draw 1) ×1.5, brightness −30 first: (100 − 30) · 1.5 = 105
    rng = ScriptedRng(integers=[1, 1, 1, 0, 0, 0], uniforms=[-30.0, 1.5])
    assert (photometric_distortion(grey, rng) == 105).all()
    # clipped to uint8: 250 + 32 → 255; a channel swap permutes B, G, R
    colour = np.zeros((2, 2, 3), np.uint8)
    colour[..., 0], colour[..., 2] = 250, 10                  # B 250, R 10
    rng = ScriptedRng(integers=[1, 0, 0, 0, 0, 1], uniforms=[32.0], permutation=(2, 1, 0))
    out = photometric_distortion(colour, rng)
    assert out[0, 0].tolist() == [42, 32, 255]                # (R 10+32, G 0+32, B min(282, 255)) after the swap


def test_photometric_is_a_function_of_the_generator():
    image = np.random.default_rng(0).integers(0, 256, (9, 16, 3)).astype(np.uint8)
    a = photometric_distortion(image, np.random.default_rng(5))
    b = photometric_distortion(image, np.random.default_rng(5))
    assert np.array_equal(a, b)
    outs = {photometric_distortion(image, np.random.default_rng(s)).tobytes() for s in range(6)}
    assert len(outs) > 1


def test_decode_refuses_empty_bytes_naming_the_image():
    with pytest.raises(ValueError, match="shard-0 sample x CAM_FRONT: empty JPEG bytes.*--no-images"):
        decode_jpeg(b"", "shard-0 sample x CAM_FRONT")
    ok, jpg = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))
    assert decode_jpeg(jpg.tobytes(), "x").shape == (8, 8, 3)
