"""VIGOR-like data in the official layout: four cities, overlapping aerial tiles, panoramas, labels.

Geometry (as the real dataset): aerial tiles are 640 native pixels at zoom 20 (about 72 m),
on a grid of tile centres 320 native pixels apart (50 % overlap) in Web-Mercator pixels; the
stored image has `aerial_px` pixels but covers the same 640 px frame, so label deltas stay in
the 640 px frame. A world cell is 5 native pixels (0.50 to 0.59 m depending on the city), so
tile centres are 64 cells apart and every camera stands on a whole native pixel: the deltas are
exact integers. The central quarter of each tile is its search region (the regions tile the
plane); up to `panos_per_region` panoramas stand on roads or sidewalks in the region of each
interior tile, so that every panorama has its positive and the three semi-positives (the tiles
that also contain it, outside their central quarter).

Labels: `splits__corrected` holds the true Web-Mercator deltas (d0 = aerial minus panorama
latitude as Mercator northing in pixels, d1 = aerial minus panorama longitude in pixels).
`splits` emulates the original VIGOR labels, which converted metric offsets to pixels with one
constant ground resolution of 0.114 m/px for every city: d_original = d_true * m_per_px(lat) / 0.114,
rounded like the real files (m_per_px of the aerial's latitude). Both are written as "%.1f".
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cbev import geo
from cbev.data.synthetic import files
from cbev.data.synthetic.aerial import crop_tile
from cbev.data.synthetic.city import (DATASET_CODES, IDS, PANO, PLACE, SPLIT, STYLE, City, build_city, camera_cells,
                                     rng_for, street_view)
from cbev.data.synthetic.georef import Frame, coord
from cbev.data.synthetic.options import check_vigor_options
from cbev.data.synthetic.panorama import MAX_RANGE_M, PanoramaSpec
from cbev.data.synthetic.districts import composite, district_map
from cbev.data.synthetic.styles import VIGOR_STYLES, district_style, overridden, varied_style
from cbev.data.synthetic.world import generate_world
from cbev.io import atomic_folder

# City centres (lat, lon): Chicago Loop, Midtown Manhattan, San Francisco Civic Center, Seattle downtown.
CITIES = (("Chicago", 41.8781, -87.6298), ("NewYork", 40.7484, -73.9857),
          ("SanFrancisco", 37.7749, -122.4194), ("Seattle", 47.6062, -122.3321))
ZOOM = 20
TILE_PX = 640
STEP_PX = 320            # tile centres: half a tile apart (50 % overlap)
PX_PER_CELL = 5
TILE_CELLS = TILE_PX // PX_PER_CELL
STEP_CELLS = STEP_PX // PX_PER_CELL
ORIGINAL_M_PER_PX = 0.114  # the constant ground resolution of the original VIGOR labels


def _margin_cells(lat: float) -> int:
    """Cells of world beyond the tiles so that rays from any panorama stay in the world."""
    cell_m = PX_PER_CELL * float(geo.metres_per_pixel(lat, ZOOM))
    # Panoramas stand at least 1.5 tile steps inside the tiled area.
    need = int(np.ceil(MAX_RANGE_M / cell_m)) - (STEP_CELLS + STEP_CELLS // 2)
    return max(16, need)


def city_frame(lat: float, lon: float, tiles_per_side: int) -> tuple[Frame, int]:
    """The world frame of a city and its margin (cells from the world edge to the first tile's edge)."""
    margin = _margin_cells(lat)
    n = STEP_CELLS * (tiles_per_side + 1) + 2 * margin
    return Frame(lat, lon, ZOOM, PX_PER_CELL, n), margin


def tile_centre_cells(a: np.ndarray | int, b: np.ndarray | int, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell position of the centre of tile (a, b) (row a from the north, column b from the west)."""
    return margin + STEP_CELLS * (np.asarray(a) + 1), margin + STEP_CELLS * (np.asarray(b) + 1)


def tile_name(frame: Frame, a: int, b: int, margin: int) -> str:
    r, c = tile_centre_cells(a, b, margin)
    lat, lon = frame.latlon(r, c)
    return f"satellite_{coord(lat)}_{coord(lon)}.png"


def _place_panoramas(allowed: np.ndarray, margin: int, tiles: int, per_region: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Camera pixels (row, col, relative to the world's corner, in native px) and their positive tile.

    Search region of tile a: cells [margin + 64 a + 32, margin + 64 a + 96); interior tiles only.
    Candidates are spread at most one per sub-region (a region split into s x s, s = 2 for up to 4
    panoramas, else ceil(sqrt(per_region))) before the first `per_region` are taken.
    """
    lo = margin + STEP_CELLS + STEP_CELLS // 2              # region of tile 1 starts here
    hi = margin + STEP_CELLS * (tiles - 1) + STEP_CELLS // 2  # region of tile T-2 ends here
    rr, cc = np.nonzero(allowed[lo:hi, lo:hi])
    rr, cc = rr + lo, cc + lo
    half = STEP_CELLS // 2
    sub = STEP_CELLS // max(2, int(np.ceil(np.sqrt(per_region))))  # side of a sub-region bin
    qa, qb = (rr - margin - half) // sub, (cc - margin - half) // sub
    prio = rng.random(rr.size)
    bins = qa * 100_000 + qb
    order = np.lexsort((prio, bins))
    first = order[np.r_[True, bins[order][1:] != bins[order][:-1]]]
    ta, tb = (rr[first] - margin - half) // STEP_CELLS, (cc[first] - margin - half) // STEP_CELLS
    region = ta * 100_000 + tb
    order = np.lexsort((prio[first], region))
    reg_sorted = region[order]
    start = np.r_[True, reg_sorted[1:] != reg_sorted[:-1]]
    group_start = np.maximum.accumulate(np.where(start, np.arange(order.size), 0))
    rank = np.arange(order.size) - group_start
    pick = first[order[rank < per_region]]
    pick = pick[np.lexsort((cc[pick], rr[pick]))]          # north to south, west to east
    n = pick.size
    # A whole native pixel strictly inside the cell (never on a cell edge, never the tile centre).
    py = rr[pick] * PX_PER_CELL + rng.integers(1, PX_PER_CELL, n)
    px = cc[pick] * PX_PER_CELL + rng.integers(1, PX_PER_CELL, n)
    a = (rr[pick] - margin - half) // STEP_CELLS
    b = (cc[pick] - margin - half) // STEP_CELLS
    return py, px, a, b


def write_vigor(out_dir: str | Path, cfg: dict, seed: int) -> Path:
    """Write the VIGOR-like dataset into out_dir/vigor (official layout); returns that folder.

    `cfg` is the `synthetic` config section (its `vigor` part is used) or the `vigor` part itself.
    """
    cfg = cfg.get("vigor", cfg)
    check_vigor_options(cfg)
    tiles, per_region, aerial_px = cfg["tiles_per_side"], cfg["panos_per_region"], cfg["aerial_px"]
    spec = PanoramaSpec.full(*cfg["pano_size"])
    target = Path(out_dir) / "vigor"
    with atomic_folder(target) as root:
        meta = {"generator": "cbev.data.synthetic", "seed": int(seed), "config": cfg, "cities": {}}
        for place, (name, lat, lon) in enumerate(CITIES):
            meta["cities"][name] = _write_city(root, name, lat, lon, place, tiles, per_region, aerial_px,
                                               spec, seed, float(cfg.get("style_jitter", 0.0)),
                                               cfg.get("districts"), cfg.get("style_overrides"))
        (root / "synthetic.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return target


def vigor_city(place: int, tiles_per_side: int, seed: int, style_jitter: float = 0.0,
               districts: dict | None = None, style_overrides: dict | None = None) -> tuple[City, int]:
    """The world and mosaic of VIGOR city number `place` (index into CITIES) and its margin in cells;
    `style_overrides` (synthetic.vigor.style_overrides) replaces style parameters of the cities it names;
    `style_jitter` > 0 varies the city's style (synthetic.vigor.style_jitter, see `varied_style`);
    `districts` (synthetic.vigor.districts) makes the cities it names of districts of many structures."""
    name, lat, lon = CITIES[place]
    frame, margin = city_frame(lat, lon, tiles_per_side)
    style = VIGOR_STYLES[name]
    if style_overrides and name in style_overrides:  # no draw: every other city and draw is unchanged
        style = overridden(style, style_overrides[name], f"synthetic.vigor.style_overrides.{name}")
    if style_jitter > 0:  # its own seed stream: without it every other draw is unchanged
        style = varied_style(style, rng_for(seed, "vigor", place, STYLE), style_jitter)
    world = None
    if districts and name in districts["cities"]:
        rng = rng_for(seed, "vigor", place, STYLE, 1)
        styles = [district_style(style, rng, f"{name}-d{k}") for k in range(districts["styles"])]
        owner = district_map(frame.n, frame.cell_m, districts["size_m"], len(styles), rng)
        # one world per style, each its own stream (100 + k: beside the city's own purposes)
        keys = [int(seed), DATASET_CODES["vigor"], place]
        world = composite([generate_world(st, frame.n, frame.cell_m, keys + [100 + k]) for k, st in enumerate(styles)],
                          owner)
    return build_city(name, style, frame, seed, "vigor", place, world=world), margin


def _write_city(root: Path, name: str, lat: float, lon: float, place: int, tiles: int, per_region: int,
                aerial_px: int, spec: PanoramaSpec, seed: int, style_jitter: float = 0.0,
                districts: dict | None = None, style_overrides: dict | None = None) -> dict:
    city, margin = vigor_city(place, tiles, seed, style_jitter, districts, style_overrides)
    frame = city.frame

    # Aerial tiles; the satellite list runs south to north, west to east, as the real lists do.
    names = [[tile_name(frame, a, b, margin) for b in range(tiles)] for a in range(tiles)]
    for a in range(tiles):
        for b in range(tiles):
            r, c = tile_centre_cells(a, b, margin)
            tile = crop_tile(city.mosaic, float(r), float(c), TILE_CELLS, aerial_px)
            files.save_png(root / name / "satellite" / names[a][b], tile)
    sat_list = [names[a][b] for a in reversed(range(tiles)) for b in range(tiles)]

    # Panoramas and their four aerials.
    rng = rng_for(seed, "vigor", place, PLACE)
    py, px, a, b = _place_panoramas(camera_cells(city), margin, tiles, per_region, rng)
    ids = files.random_ids(rng_for(seed, "vigor", place, IDS), py.size)
    plat, plon = frame.latlon(py / PX_PER_CELL, px / PX_PER_CELL)
    cy, cx = tile_centre_cells(a, b, margin)
    dy = py - cy * PX_PER_CELL                           # camera south of the positive's centre (px)
    dx = px - cx * PX_PER_CELL                           # camera east of it
    sy, sx = np.sign(dy), np.sign(dx)
    swap = rng.random(py.size) < 0.5                     # the real files list either neighbour first
    corrected, original = [], []
    for i in range(py.size):
        side = [(a[i] + sy[i], b[i]), (a[i], b[i] + sx[i])]
        if swap[i]:
            side.reverse()
        fields_c, fields_o = [], []
        for ta, tb in [(a[i], b[i])] + side + [(a[i] + sy[i], b[i] + sx[i])]:
            r, c = tile_centre_cells(ta, tb, margin)
            d0 = int(py[i] - r * PX_PER_CELL)            # sat lat - pano lat, as northing pixels
            d1 = int(c * PX_PER_CELL - px[i])            # sat lon - pano lon, pixels
            scale = float(geo.metres_per_pixel(frame.latlon(r, c)[0], ZOOM)) / ORIGINAL_M_PER_PX
            fields_c.append(f"{names[ta][tb]} {d0:.1f} {d1:.1f}")
            fields_o.append(f"{names[ta][tb]} {round(d0 * scale):.1f} {round(d1 * scale):.1f}")
        pano = f"{ids[i]},{coord(plat[i])},{coord(plon[i])},.jpg"
        corrected.append(" ".join([pano] + fields_c))
        original.append(" ".join([pano] + fields_o))
        image = street_view(city, py[i] / PX_PER_CELL, px[i] / PX_PER_CELL, spec,
                            rng_for(seed, "vigor", place, PANO, i))
        files.save_jpeg(root / name / "panorama" / pano, image)

    order = rng_for(seed, "vigor", place, SPLIT).permutation(py.size)
    train = np.sort(order[: py.size // 2])
    test = np.sort(order[py.size // 2:])
    for folder, suffix, lines in (("splits", "", original), ("splits__corrected", "__corrected", corrected)):
        d = root / folder / name
        files.write_lines(d / "satellite_list.txt", sat_list)
        files.write_lines(d / f"pano_label_balanced{suffix}.txt", lines)
        files.write_lines(d / f"same_area_balanced_train{suffix}.txt", [lines[i] for i in train])
        files.write_lines(d / f"same_area_balanced_test{suffix}.txt", [lines[i] for i in test])
    return {"style": city.style.name, "lat0": lat, "lon0": lon, "cells": frame.n, "margin_cells": margin,
            "cell_m": frame.cell_m, "sun_azimuth_deg": city.sun.azimuth_deg,
            "sun_elevation_deg": city.sun.elevation_deg, "panoramas": int(py.size), "aerials": tiles * tiles}
