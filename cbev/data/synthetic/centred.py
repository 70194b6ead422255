"""Shared by the CVUSA- and CVACT-like writers: places whose aerial tiles are centred on the camera."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from cbev import geo
from cbev.data.synthetic.aerial import crop_tile
from cbev.data.synthetic.city import PLACE, City, build_city, camera_cells, rng_for, street_view
from cbev.data.synthetic.files import spread_sample
from cbev.data.synthetic.georef import frame_for_cell_size
from cbev.data.synthetic.panorama import MAX_RANGE_M, PanoramaSpec
from cbev.data.synthetic.styles import Style
from cbev.errors import DataError

CELL_M = 0.5
CAMERA_SPACING_M = 10.0   # cameras are picked at most one per square of this side (then closer if needed)
AREA_PER_CAMERA_M = 22.0  # side of the camera area grows with the square root of the count


@dataclass(frozen=True)
class Camera:
    row: float   # continuous cell position in its place's world
    col: float
    lat: float
    lon: float


def split_counts(total: int, parts: int) -> list[int]:
    base, extra = divmod(total, parts)
    return [base + (i < extra) for i in range(parts)]


def build_place(name: str, style: Style, lat: float, lon: float, count: int, zoom: int, native_px: int,
                seed: int, dataset: str, place: int, south: bool) -> tuple[City, list[Camera]]:
    """Generate a place big enough for `count` cameras, their tiles and their rays; pick the cameras."""
    inner_m = float(np.clip(np.sqrt(count) * AREA_PER_CAMERA_M, 60.0, 1200.0))
    tile_half_m = native_px * float(geo.metres_per_pixel(lat, zoom)) / 2
    margin_m = max(tile_half_m, MAX_RANGE_M) + 4.0
    n = int(np.ceil((inner_m + 2 * margin_m) / CELL_M / 2)) * 2
    frame = frame_for_cell_size(lat, lon, zoom, CELL_M, n)
    city = build_city(name, style, frame, seed, dataset, place, south=south)
    allowed = camera_cells(city)
    m = int(np.ceil(margin_m / frame.cell_m))
    rr, cc = np.nonzero(allowed[m:n - m, m:n - m])
    rng = rng_for(seed, dataset, place, PLACE)
    bin_cells = CAMERA_SPACING_M / frame.cell_m
    pick = spread_sample(rr, cc, bin_cells, count, rng)
    while pick.size < count and bin_cells > 1.0:
        bin_cells *= 0.7
        pick = spread_sample(rr, cc, bin_cells, count, rng)
    if pick.size < count:
        raise DataError(f"synthetic place {name} has room for {pick.size} cameras, {count} requested")
    rows = rr[pick] + m + rng.uniform(0.15, 0.85, pick.size)
    cols = cc[pick] + m + rng.uniform(0.15, 0.85, pick.size)
    lat_c, lon_c = frame.latlon(rows, cols)
    cams = [Camera(float(r), float(c), float(a), float(o)) for r, c, a, o in zip(rows, cols, lat_c, lon_c)]
    return city, cams


def centred_tile(city: City, cam: Camera, native_px: int, aerial_px: int) -> Image.Image:
    """The aerial of `native_px` native pixels centred on the camera, stored at aerial_px."""
    return crop_tile(city.mosaic, cam.row, cam.col, native_px / city.frame.px_per_cell, aerial_px)


def camera_view(city: City, cam: Camera, spec: PanoramaSpec, rng: np.random.Generator) -> np.ndarray:
    return street_view(city, cam.row, cam.col, spec, rng)
