"""Photometric augmentation: a random colour jitter drawn for each view independently.

Sample4Geo's recipe jitters brightness, contrast, saturation and hue of each view on its own (with
blur, dropout and JPEG noise); this is the colour part, as one 3 x 3 colour matrix and an offset per
image so that it costs one small matrix product. Factors follow torchvision's ColorJitter: brightness,
contrast and saturation are scaled by U(1 - s, 1 + s), the hue is turned by U(-s, s) of a full turn.
"""
from __future__ import annotations

import numpy as np

_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)
# RGB <-> YIQ: a hue change is a rotation of the (I, Q) chroma plane.
_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]],
                       dtype=np.float32)
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ).astype(np.float32)


def colour_matrix(brightness: float, contrast: float, saturation: float, hue_turns: float,
                  mean_luma: float) -> tuple[np.ndarray, np.ndarray]:
    """(3 x 3 matrix M, offset b) with out = rgb @ M.T + b (values in [0, 1]): the hue turned, then the
    saturation, brightness and contrast (blended with the image's mean grey level) scaled."""
    c, s = np.cos(2.0 * np.pi * hue_turns), np.sin(2.0 * np.pi * hue_turns)
    hue = _YIQ_TO_RGB @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float32) @ _RGB_TO_YIQ
    grey = np.outer(np.ones(3, dtype=np.float32), _LUMA)
    sat = saturation * np.eye(3, dtype=np.float32) + (1.0 - saturation) * grey
    m = brightness * contrast * (sat @ hue)
    b = np.full(3, (1.0 - contrast) * brightness * mean_luma, dtype=np.float32)
    return m.astype(np.float32), b


def colour_jitter(image: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """A jittered copy of a uint8 HWC RGB image (strength 0: the image itself)."""
    if strength <= 0:
        return image
    x = image.astype(np.float32) / 255.0
    brightness, contrast, saturation = rng.uniform(1.0 - strength, 1.0 + strength, size=3)
    m, b = colour_matrix(brightness, contrast, saturation, rng.uniform(-strength, strength),
                         float(x.reshape(-1, 3).mean(0) @ _LUMA))
    out = x.reshape(-1, 3) @ m.T + b
    return (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(image.shape)
