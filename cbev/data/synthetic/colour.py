"""Camera colour response of one view: white balance, exposure, saturation, haze and gamma.

The aerial and the street-view cameras get different responses (drawn per city for the aerial
mosaic, per panorama around a city-wide look for street view), so that colours never match
exactly across views, as with real satellite and street-view imagery.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ViewColour:
    gains: tuple[float, float, float]    # per-channel white balance
    exposure: float
    saturation: float                    # 1 keeps, < 1 washes out, > 1 boosts
    lift: tuple[float, float, float]     # additive haze / black level
    gamma: float                         # output = x ** (1 / gamma)
    noise: float                         # std of additive sensor noise (0..1 scale)

    @staticmethod
    def identity() -> "ViewColour":
        return ViewColour((1.0, 1.0, 1.0), 1.0, 1.0, (0.0, 0.0, 0.0), 1.0, 0.0)


def aerial_colour(rng: np.random.Generator) -> ViewColour:
    """A satellite mosaic's look: bluish haze, muted saturation, mild white-balance shift."""
    return ViewColour(
        gains=tuple(float(g) for g in rng.uniform(0.9, 1.1, 3) * (0.97, 1.0, 1.04)),
        exposure=float(rng.uniform(0.9, 1.2)), saturation=float(rng.uniform(0.65, 0.95)),
        lift=tuple(float(v) for v in rng.uniform(0.02, 0.06) * np.array((0.8, 0.9, 1.1))),
        gamma=float(rng.uniform(0.9, 1.1)), noise=0.012)


def street_colour(rng: np.random.Generator, base: ViewColour | None = None) -> ViewColour:
    """A street-view camera's look; with `base`, a per-image variation around it."""
    if base is None:
        return ViewColour(gains=tuple(float(g) for g in rng.uniform(0.88, 1.12, 3)),
                          exposure=float(rng.uniform(0.95, 1.3)), saturation=float(rng.uniform(0.95, 1.3)),
                          lift=(0.0, 0.0, 0.0), gamma=float(rng.uniform(0.95, 1.15)), noise=0.01)
    return ViewColour(gains=tuple(float(g) for g in np.asarray(base.gains) * rng.uniform(0.94, 1.06, 3)),
                      exposure=float(base.exposure * rng.uniform(0.8, 1.2)),
                      saturation=float(base.saturation * rng.uniform(0.9, 1.1)), lift=base.lift,
                      gamma=base.gamma, noise=base.noise)


_LUT_SIZE = 4096
# Sensor noise is read from a fixed bank at a random offset: as random per image as fresh draws
# for this purpose, at a fraction of the cost.
_NOISE_BANK = np.random.default_rng(20231213).standard_normal(1 << 21).astype(np.float32)


def apply_colour(image: np.ndarray, colour: ViewColour, rng: np.random.Generator | None = None) -> np.ndarray:
    """Map a float image (..., 3) in [0, 1+] through the response to uint8."""
    x = image.astype(np.float32) * (np.asarray(colour.gains, np.float32) * np.float32(colour.exposure))
    if colour.saturation != 1.0:
        luma = x[..., 0] * np.float32(0.299) + x[..., 1] * np.float32(0.587) + x[..., 2] * np.float32(0.114)
        x -= luma[..., None]
        x *= np.float32(colour.saturation)
        x += luma[..., None]
    x += np.asarray(colour.lift, np.float32)
    np.clip(x, 0.0, 1.0, out=x)
    # The gamma curve as a lookup table: a power per pixel costs more than the rest together.
    lut = (np.linspace(0.0, 1.0, _LUT_SIZE) ** (1.0 / colour.gamma) * 255.0).astype(np.float32)
    x *= np.float32(_LUT_SIZE - 1)
    y = lut[(x + np.float32(0.5)).astype(np.int32)]
    if colour.noise > 0 and rng is not None:
        size = y.size
        if size < _NOISE_BANK.size // 2:
            start = int(rng.integers(0, _NOISE_BANK.size - size))
            noise = _NOISE_BANK[start:start + size].reshape(y.shape)
        else:
            noise = rng.standard_normal(y.shape, dtype=np.float32)
        y += noise * np.float32(colour.noise * 255.0)
    y += np.float32(0.5)
    return np.clip(y, 0, 255).astype(np.uint8)
