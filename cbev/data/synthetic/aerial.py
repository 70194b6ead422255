"""Orthographic north-up aerial rendering: sun lighting, cast shadows and tile extraction.

A whole city is lit once (shadows need the neighbourhood of a tile anyway, and a real aerial
mosaic has one sun per flight); tiles are then area-resampled crops of that image, so that
overlapping tiles agree pixel for pixel where they overlap, as real mosaics do.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image
from scipy import ndimage

from cbev.data.synthetic.colour import ViewColour, apply_colour
from cbev.data.synthetic.world import World

_MAX_SLOPE = 2.5  # steeper height steps are walls (invisible from above): no normal from them


@dataclass(frozen=True)
class Sun:
    azimuth_deg: float     # direction toward the sun, clockwise from north
    elevation_deg: float
    sun_rgb: tuple[float, float, float]
    sky_rgb: tuple[float, float, float]  # ambient light from the sky (what shadows receive)


def draw_sun(rng: np.random.Generator, south: bool = False) -> Sun:
    """A late-morning to afternoon sun: in the southern sky north of the tropics, northern below them."""
    az = rng.uniform(110.0, 250.0) if not south else rng.uniform(-70.0, 70.0) % 360.0
    return Sun(azimuth_deg=float(az), elevation_deg=float(rng.uniform(35.0, 65.0)),
               sun_rgb=(0.95, 0.92, 0.84), sky_rgb=(0.28, 0.31, 0.38))


def top_surface(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Height and albedo seen from straight above: the canopy where it is higher than the solid."""
    over = world.canopy_top > world.height
    z = np.where(over, world.canopy_top, world.height)
    albedo = np.where(over[..., None], world.canopy_rgb, world.top_rgb)
    return z.astype(np.float32), albedo.astype(np.float32)


def shadow_mask(z: np.ndarray, cell_m: float, sun: Sun) -> np.ndarray:
    """True where the surface `z` is hidden from the sun by the surface itself.

    A cell is in shadow when some cell toward the sun rises above the sun ray through it:
    z(p + s u) - |s u| tan(elevation) > z(p). The maximum over s is accumulated one whole-raster
    shift per step, up to the distance the tallest point can cast a shadow.
    """
    n = z.shape[0]
    az, el = np.radians(sun.azimuth_deg), np.radians(sun.elevation_deg)
    drow, dcol = -np.cos(az), np.sin(az)
    tan_el = np.tan(el)
    z_max = float(z.max())
    steps = int(np.ceil(z_max / (cell_m * tan_el))) + 1
    pad = steps + 1
    zp = np.pad(z, pad, mode="constant", constant_values=0.0)
    best = np.full((n, n), -np.inf, dtype=np.float32)
    tmp = np.empty_like(best)
    seen = set()
    for s in range(1, steps + 1):
        r, c = int(round(s * drow)), int(round(s * dcol))
        if (r, c) in seen:
            continue
        seen.add((r, c))
        drop = np.float32(np.hypot(r, c) * cell_m * tan_el)
        np.subtract(zp[pad + r:pad + r + n, pad + c:pad + c + n], drop, out=tmp)
        np.maximum(best, tmp, out=best)
    return best > z + 0.05


def shade(world: World, sun: Sun) -> tuple[np.ndarray, np.ndarray]:
    """Lit colour (n, n, 3) float and the soft shadow fraction (n, n) of a world seen from above."""
    z, albedo = top_surface(world)
    gy, gx = np.gradient(z, world.cell_m)  # d/d(south), d/d(east)
    wall = (np.abs(gx) > _MAX_SLOPE) | (np.abs(gy) > _MAX_SLOPE)
    gx, gy = np.where(wall, 0, gx), np.where(wall, 0, gy)
    az, el = np.radians(sun.azimuth_deg), np.radians(sun.elevation_deg)
    s_east, s_south, s_up = np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)
    lambert = np.clip((-gx * s_east - gy * s_south + s_up) / np.sqrt(gx * gx + gy * gy + 1), 0, 1)
    shadow = ndimage.uniform_filter(shadow_mask(z, world.cell_m, sun).astype(np.float32), size=3)
    light = (np.asarray(sun.sky_rgb, np.float32)
             + np.asarray(sun.sun_rgb, np.float32) * (lambert * (1 - shadow))[..., None].astype(np.float32))
    return albedo * light, shadow


def render_city(world: World, sun: Sun, colour: ViewColour, rng: np.random.Generator) -> Image.Image:
    """The whole city as an 8-bit RGB image, one pixel per cell."""
    lit, _ = shade(world, sun)
    return Image.fromarray(apply_colour(lit, colour, rng), mode="RGB")


def crop_tile(city: Image.Image, centre_row: float, centre_col: float, side_cells: float,
              out_px: int) -> Image.Image:
    """North-up tile of `side_cells` cells centred at a continuous cell position, resized to out_px."""
    half = side_cells / 2
    box = (centre_col - half, centre_row - half, centre_col + half, centre_row + half)
    if min(box) < 0 or box[2] > city.width or box[3] > city.height:
        raise ValueError(f"tile {box} leaves the {city.width} x {city.height} city raster")
    if abs(side_cells - out_px) < 1e-9 and all(abs(b - round(b)) < 1e-9 for b in box):
        return city.crop(tuple(int(round(b)) for b in box))  # aligned and same size: exact pixels
    resample = Image.Resampling.BOX if out_px <= side_cells else Image.Resampling.BICUBIC
    return city.resize((out_px, out_px), resample=resample, box=box)
