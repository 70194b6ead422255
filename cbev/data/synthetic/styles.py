"""Style parameters of a synthetic city: street grid, buildings, vegetation, palettes.

Each VIGOR city has its own hand-set style, and the cross-area test cities (Chicago, San Francisco)
share none of their grid, height or palette parameters with the training cities (New York, Seattle),
so a model cannot pass the cross-area test by memorising one look. CVUSA towns and the CVACT
suburbs draw their styles from seeded families (train and test from the same family, as in the
real datasets). Colours are linear RGB albedos in [0, 1].
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Style:
    """Everything the world generator draws from; ranges are (min, max), lengths in metres."""

    name: str
    block_u_m: tuple[float, float]      # block length across the u roads (between road edges)
    block_v_m: tuple[float, float]      # block length across the v roads
    road_m: tuple[float, float]         # carriageway width
    sidewalk_m: float
    alley_m: float                      # 0: none; else a service lane through each block's middle
    grid_angle_deg: float               # rotation of the street grid (clockwise from north-south)
    lot_m: tuple[float, float]          # lot side (lots per block side = block / lot, rounded)
    height_median_m: float              # building heights: log-normal, clipped to height_range_m
    height_sigma: float
    height_range_m: tuple[float, float]
    setback_m: tuple[float, float]      # gap between a building and its lot boundary, per side
    pitched_frac: float                 # share of pitched roofs
    tower_frac: float                   # share of buildings with a second, different-height wing
    rooftop_frac: float                 # share of flat roofs with a box on top (plant room, stairs)
    open_lot_frac: float                # share of lots without a building (parks, lawns, parking)
    yard_grass_frac: float              # share of built lots whose open part is lawn (else paved)
    street_tree_spacing_m: float
    street_tree_prob: float
    park_tree_per_100m2: float
    canopy_radius_m: tuple[float, float]
    canopy_top_m: tuple[float, float]
    car_prob: float                     # occupancy of a parking slot along the kerb
    floor_m: float                      # storey height (window rows)
    window_spacing_m: tuple[float, float]
    shop_frac: float                    # share of buildings with shop windows on the ground floor
    roof_palette: tuple[RGB, ...]
    facade_palette: tuple[RGB, ...]
    grass_rgb: RGB
    road_rgb: RGB
    sidewalk_rgb: RGB
    paved_rgb: RGB
    window_rgb: RGB
    marking_rgb: RGB
    centre_line: bool                   # dashed centre markings on the main roads


_CAR_PALETTE = np.array([(0.85, 0.85, 0.86), (0.08, 0.08, 0.09), (0.55, 0.56, 0.58), (0.35, 0.36, 0.38),
                         (0.60, 0.08, 0.07), (0.10, 0.18, 0.45), (0.75, 0.72, 0.62), (0.15, 0.30, 0.18)],
                        dtype=np.float32)


def car_palette() -> np.ndarray:
    """Body colours of parked cars (common car colours: white, black, silver, grey, red, blue...)."""
    return _CAR_PALETTE


NEW_YORK = Style(
    name="NewYork",
    block_u_m=(55.0, 75.0), block_v_m=(150.0, 230.0), road_m=(10.0, 16.0), sidewalk_m=4.0, alley_m=0.0,
    grid_angle_deg=29.0,  # Manhattan's avenues run about 29 degrees east of true north
    lot_m=(9.0, 22.0), height_median_m=21.0, height_sigma=0.30, height_range_m=(8.0, 30.0),
    setback_m=(0.0, 0.4), pitched_frac=0.0, tower_frac=0.35, rooftop_frac=0.6, open_lot_frac=0.04,
    yard_grass_frac=0.1, street_tree_spacing_m=9.0, street_tree_prob=0.45, park_tree_per_100m2=0.5,
    canopy_radius_m=(2.0, 3.5), canopy_top_m=(7.0, 11.0), car_prob=0.75, floor_m=3.4,
    window_spacing_m=(1.8, 2.6), shop_frac=0.8,
    roof_palette=((0.28, 0.28, 0.29), (0.42, 0.41, 0.40), (0.55, 0.54, 0.52), (0.20, 0.20, 0.22),
                  (0.62, 0.62, 0.63)),
    facade_palette=((0.45, 0.22, 0.16), (0.55, 0.33, 0.24), (0.70, 0.64, 0.54), (0.36, 0.30, 0.27),
                    (0.52, 0.58, 0.64), (0.78, 0.75, 0.68)),
    grass_rgb=(0.22, 0.36, 0.14), road_rgb=(0.20, 0.20, 0.21), sidewalk_rgb=(0.58, 0.57, 0.55),
    paved_rgb=(0.45, 0.44, 0.42), window_rgb=(0.12, 0.15, 0.20), marking_rgb=(0.85, 0.75, 0.25),
    centre_line=True,
)

SEATTLE = Style(
    name="Seattle",
    block_u_m=(70.0, 100.0), block_v_m=(70.0, 110.0), road_m=(9.0, 13.0), sidewalk_m=3.0, alley_m=0.0,
    grid_angle_deg=0.0,
    lot_m=(12.0, 24.0), height_median_m=9.0, height_sigma=0.45, height_range_m=(5.0, 26.0),
    setback_m=(0.5, 3.0), pitched_frac=0.45, tower_frac=0.15, rooftop_frac=0.3, open_lot_frac=0.10,
    yard_grass_frac=0.6, street_tree_spacing_m=8.0, street_tree_prob=0.7, park_tree_per_100m2=1.2,
    canopy_radius_m=(2.5, 4.5), canopy_top_m=(8.0, 14.0), car_prob=0.6, floor_m=3.1,
    window_spacing_m=(2.0, 3.2), shop_frac=0.4,
    roof_palette=((0.24, 0.25, 0.25), (0.33, 0.35, 0.33), (0.40, 0.38, 0.34), (0.18, 0.19, 0.20)),
    facade_palette=((0.42, 0.44, 0.46), (0.55, 0.47, 0.38), (0.30, 0.38, 0.44), (0.62, 0.60, 0.56),
                    (0.46, 0.36, 0.30)),
    grass_rgb=(0.16, 0.32, 0.12), road_rgb=(0.23, 0.23, 0.24), sidewalk_rgb=(0.55, 0.55, 0.54),
    paved_rgb=(0.40, 0.40, 0.40), window_rgb=(0.10, 0.13, 0.16), marking_rgb=(0.90, 0.88, 0.80),
    centre_line=True,
)

CHICAGO = Style(
    name="Chicago",
    block_u_m=(95.0, 125.0), block_v_m=(170.0, 200.0), road_m=(12.0, 16.0), sidewalk_m=3.5, alley_m=5.0,
    grid_angle_deg=0.0,
    lot_m=(8.0, 16.0), height_median_m=12.0, height_sigma=0.40, height_range_m=(6.0, 30.0),
    setback_m=(0.8, 2.5), pitched_frac=0.2, tower_frac=0.2, rooftop_frac=0.5, open_lot_frac=0.07,
    yard_grass_frac=0.5, street_tree_spacing_m=10.0, street_tree_prob=0.6, park_tree_per_100m2=0.8,
    canopy_radius_m=(2.5, 4.0), canopy_top_m=(7.0, 12.0), car_prob=0.55, floor_m=3.6,
    window_spacing_m=(2.2, 3.0), shop_frac=0.5,
    roof_palette=((0.62, 0.60, 0.56), (0.75, 0.74, 0.72), (0.48, 0.46, 0.42), (0.30, 0.29, 0.28)),
    facade_palette=((0.72, 0.62, 0.40), (0.58, 0.28, 0.18), (0.66, 0.52, 0.36), (0.50, 0.46, 0.40),
                    (0.80, 0.74, 0.58)),
    grass_rgb=(0.26, 0.38, 0.16), road_rgb=(0.26, 0.26, 0.26), sidewalk_rgb=(0.62, 0.61, 0.58),
    paved_rgb=(0.50, 0.49, 0.46), window_rgb=(0.14, 0.14, 0.16), marking_rgb=(0.92, 0.92, 0.90),
    centre_line=False,
)

SAN_FRANCISCO = Style(
    name="SanFrancisco",
    block_u_m=(65.0, 90.0), block_v_m=(100.0, 140.0), road_m=(9.0, 12.0), sidewalk_m=3.0, alley_m=0.0,
    grid_angle_deg=-10.0,
    lot_m=(7.0, 11.0), height_median_m=9.5, height_sigma=0.22, height_range_m=(6.0, 20.0),
    setback_m=(0.0, 0.3), pitched_frac=0.1, tower_frac=0.1, rooftop_frac=0.2, open_lot_frac=0.03,
    yard_grass_frac=0.3, street_tree_spacing_m=9.0, street_tree_prob=0.35, park_tree_per_100m2=0.6,
    canopy_radius_m=(1.8, 3.0), canopy_top_m=(6.0, 9.0), car_prob=0.85, floor_m=3.0,
    window_spacing_m=(1.6, 2.2), shop_frac=0.4,
    roof_palette=((0.70, 0.68, 0.64), (0.56, 0.54, 0.50), (0.82, 0.80, 0.76), (0.45, 0.40, 0.36)),
    facade_palette=((0.85, 0.80, 0.68), (0.62, 0.72, 0.78), (0.70, 0.80, 0.66), (0.86, 0.66, 0.64),
                    (0.90, 0.88, 0.84), (0.78, 0.70, 0.52)),
    grass_rgb=(0.30, 0.40, 0.18), road_rgb=(0.30, 0.30, 0.31), sidewalk_rgb=(0.68, 0.66, 0.62),
    paved_rgb=(0.55, 0.53, 0.50), window_rgb=(0.16, 0.18, 0.22), marking_rgb=(0.95, 0.95, 0.95),
    centre_line=True,
)

VIGOR_STYLES = {"Chicago": CHICAGO, "NewYork": NEW_YORK, "SanFrancisco": SAN_FRANCISCO, "Seattle": SEATTLE}

_SUBURB = Style(
    name="suburb",
    block_u_m=(90.0, 160.0), block_v_m=(120.0, 220.0), road_m=(8.0, 11.0), sidewalk_m=2.0, alley_m=0.0,
    grid_angle_deg=0.0,
    lot_m=(18.0, 30.0), height_median_m=6.0, height_sigma=0.18, height_range_m=(5.0, 12.0),
    setback_m=(3.0, 8.0), pitched_frac=0.8, tower_frac=0.05, rooftop_frac=0.05, open_lot_frac=0.18,
    yard_grass_frac=0.9, street_tree_spacing_m=11.0, street_tree_prob=0.5, park_tree_per_100m2=0.9,
    canopy_radius_m=(2.5, 5.0), canopy_top_m=(6.0, 14.0), car_prob=0.25, floor_m=2.9,
    window_spacing_m=(2.5, 4.0), shop_frac=0.05,
    roof_palette=((0.26, 0.26, 0.27), (0.40, 0.32, 0.26), (0.50, 0.24, 0.16), (0.35, 0.36, 0.34),
                  (0.55, 0.53, 0.48)),
    facade_palette=((0.80, 0.78, 0.72), (0.62, 0.58, 0.50), (0.55, 0.62, 0.66), (0.72, 0.64, 0.48),
                    (0.60, 0.40, 0.30), (0.88, 0.86, 0.80)),
    grass_rgb=(0.24, 0.36, 0.14), road_rgb=(0.24, 0.24, 0.25), sidewalk_rgb=(0.60, 0.59, 0.56),
    paved_rgb=(0.46, 0.45, 0.43), window_rgb=(0.12, 0.14, 0.17), marking_rgb=(0.90, 0.85, 0.40),
    centre_line=True,
)


def overridden(style: Style, overrides: dict, key: str) -> Style:
    """`style` with the fields named in `overrides` replaced (lists become tuples, as the hand-set values);
    an unknown field or a value of another shape is a ConfigError naming `key`.<field>."""
    from cbev.errors import ConfigError

    names = {f.name for f in fields(Style)} - {"name"}
    changes = {}
    for name, value in overrides.items():
        if name not in names:
            raise ConfigError(f"no style parameter {name!r} (see the fields of Style in cbev/data/synthetic/"
                              f"styles.py)", key=f"{key}.{name}")
        like = getattr(style, name)
        shaped = _shaped(value, like)
        if shaped is None:
            raise ConfigError(f"{name} must be shaped like {_plain(like)!r}, not {value!r}", key=f"{key}.{name}")
        problem = _out_of_range(name, shaped)
        if problem:
            raise ConfigError(f"{name} {problem}, not {value!r}", key=f"{key}.{name}")
        changes[name] = shaped
    return replace(style, **changes)


def _out_of_range(name: str, value) -> str | None:
    """What is wrong with a shaped value of field `name`, or None: numbers finite and >= 0 (a grid angle
    any finite value), shares and colours within 0-1, ranges ordered."""
    if isinstance(value, bool):
        return None
    flat = np.ravel(np.asarray(value, dtype=np.float64))
    if not np.isfinite(flat).all():
        return "must be finite"
    if name == "grid_angle_deg":
        return None
    if (flat < 0).any():
        return "must be >= 0"
    if (name.endswith(("_frac", "_prob", "_rgb", "_palette"))) and (flat > 1).any():
        return "must lie within 0-1"
    if name.endswith("_m") and isinstance(value, tuple) and value[0] > value[1]:
        return "must be a range [min, max] with min <= max"
    return None


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _shaped(value, like):
    """`value` in the form of the hand-set `like` (bool, number, fixed-length range or colour, or a palette
    of colours of any length), or None when it does not have that shape."""
    if isinstance(like, bool):
        return value if isinstance(value, bool) else None
    if _number(like):
        return float(value) if _number(value) else None
    if not isinstance(value, (list, tuple)) or not value:
        return None
    if isinstance(like[0], tuple):  # a palette: any number of colours
        colours = [_shaped(v, like[0]) for v in value]
        return None if any(c is None for c in colours) else tuple(colours)
    if len(value) != len(like) or not all(_number(v) for v in value):
        return None
    return tuple(float(v) for v in value)


def _plain(value):
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def _jitter_rgb(rng: np.random.Generator, rgb: RGB, amount: float) -> RGB:
    out = np.clip(np.asarray(rgb) * (1.0 + rng.uniform(-amount, amount, 3)), 0.02, 0.98)
    return tuple(float(v) for v in out)


def _jitter_range(rng: np.random.Generator, lo_hi: tuple[float, float], amount: float) -> tuple[float, float]:
    f = 1.0 + rng.uniform(-amount, amount)
    return (lo_hi[0] * f, lo_hi[1] * f)


def suburb_style(rng: np.random.Generator, name: str, grass_rgb: RGB | None = None,
                 denser: bool = False) -> Style:
    """A seeded member of the suburb family (CVUSA towns, CVACT suburbs); `denser` for town centres."""
    base = _SUBURB
    style = replace(
        base, name=name,
        block_u_m=_jitter_range(rng, base.block_u_m, 0.25),
        block_v_m=_jitter_range(rng, base.block_v_m, 0.25),
        road_m=_jitter_range(rng, base.road_m, 0.15), grid_angle_deg=float(rng.uniform(-45.0, 45.0)),
        lot_m=_jitter_range(rng, base.lot_m, 0.2),
        height_median_m=float(base.height_median_m * rng.uniform(0.9, 1.25)),
        setback_m=_jitter_range(rng, base.setback_m, 0.3),
        pitched_frac=float(np.clip(base.pitched_frac + rng.uniform(-0.3, 0.15), 0.0, 1.0)),
        open_lot_frac=float(np.clip(base.open_lot_frac + rng.uniform(-0.1, 0.2), 0.0, 0.6)),
        street_tree_prob=float(np.clip(base.street_tree_prob + rng.uniform(-0.35, 0.4), 0.05, 0.95)),
        park_tree_per_100m2=float(base.park_tree_per_100m2 * rng.uniform(0.3, 1.8)),
        grass_rgb=_jitter_rgb(rng, grass_rgb or base.grass_rgb, 0.25),
        road_rgb=_jitter_rgb(rng, base.road_rgb, 0.2),
        roof_palette=tuple(_jitter_rgb(rng, c, 0.15) for c in base.roof_palette),
        facade_palette=tuple(_jitter_rgb(rng, c, 0.15) for c in base.facade_palette),
    )
    if denser:
        style = replace(style, lot_m=(12.0, 20.0), setback_m=(0.5, 3.0), height_median_m=9.0,
                        height_sigma=0.35, height_range_m=(5.0, 22.0), pitched_frac=0.3,
                        open_lot_frac=0.08, yard_grass_frac=0.3, car_prob=0.5, sidewalk_m=3.0, shop_frac=0.4)
    return style


def varied_style(style: Style, rng: np.random.Generator, amount: float) -> Style:
    """A seeded variation of `style` of strength `amount` (0: the style itself): every palette colour and
    surface jittered per channel, roofs and facades brightened or darkened as a whole, the grid turned and
    blocks and heights scaled. For a pretraining world whose cities should not share one look."""
    if amount <= 0:
        return style
    roof_gain, facade_gain = rng.uniform(1.0 - amount, 1.0 + amount, 2)

    def shade(colours: tuple, gain: float) -> tuple:
        return tuple(_jitter_rgb(rng, tuple(float(v) for v in np.clip(np.asarray(c) * gain, 0.02, 0.98)), amount)
                     for c in colours)

    return replace(
        style, name=f"{style.name}-varied",
        block_u_m=_jitter_range(rng, style.block_u_m, amount / 2),
        block_v_m=_jitter_range(rng, style.block_v_m, amount / 2),
        grid_angle_deg=float(style.grid_angle_deg + rng.uniform(-45.0, 45.0) * amount),
        height_median_m=float(style.height_median_m * rng.uniform(1.0 - amount / 2, 1.0 + amount / 2)),
        roof_palette=shade(style.roof_palette, roof_gain),
        facade_palette=shade(style.facade_palette, facade_gain),
        grass_rgb=_jitter_rgb(rng, style.grass_rgb, amount),
        road_rgb=_jitter_rgb(rng, style.road_rgb, amount),
        sidewalk_rgb=_jitter_rgb(rng, style.sidewalk_rgb, amount),
        paved_rgb=_jitter_rgb(rng, style.paved_rgb, amount),
    )


def district_style(base: Style, rng: np.random.Generator, name: str) -> Style:
    """A street structure drawn from a broad family of grid cities, with `base`'s materials.

    Ranges span the hand-set styles and beyond (blocks 50-260 m, lots 6-34 m, median heights 5-24 m, alleys
    in a third of the draws, any grid angle): a pretraining world of many layouts, not of one city's.
    """
    def span(lo: tuple[float, float], grow: tuple[float, float]) -> tuple[float, float]:
        a = float(rng.uniform(*lo))
        return (a, a * float(rng.uniform(*grow)))

    height = float(rng.uniform(5.0, 24.0))
    canopy_top = span((6.0, 9.0), (1.3, 1.8))  # drawn before the rest: the measured worlds' order
    return replace(
        base, name=name,
        block_u_m=span((50.0, 130.0), (1.1, 1.4)), block_v_m=span((60.0, 200.0), (1.1, 1.3)),
        road_m=span((8.0, 12.0), (1.2, 1.5)), sidewalk_m=float(rng.uniform(2.0, 4.5)),
        alley_m=float(rng.uniform(3.0, 6.0)) if rng.random() < 1 / 3 else 0.0,
        grid_angle_deg=float(rng.uniform(-45.0, 45.0)),
        lot_m=span((6.0, 20.0), (1.3, 1.7)),
        height_median_m=height, height_sigma=float(rng.uniform(0.15, 0.45)),
        height_range_m=(max(4.0, 0.5 * height), min(36.0, 2.5 * height)),
        setback_m=span((0.0, 3.0), (1.5, 3.0)) if rng.random() < 0.7 else (0.0, float(rng.uniform(0.2, 0.5))),
        pitched_frac=float(rng.uniform(0.0, 0.8)), tower_frac=float(rng.uniform(0.0, 0.4)),
        rooftop_frac=float(rng.uniform(0.0, 0.6)), open_lot_frac=float(rng.uniform(0.02, 0.2)),
        yard_grass_frac=float(rng.uniform(0.1, 0.9)), street_tree_spacing_m=float(rng.uniform(7.0, 12.0)),
        street_tree_prob=float(rng.uniform(0.3, 0.8)), park_tree_per_100m2=float(rng.uniform(0.4, 1.6)),
        canopy_radius_m=span((1.8, 3.0), (1.4, 1.8)), canopy_top_m=canopy_top,
        car_prob=float(rng.uniform(0.2, 0.9)), floor_m=float(rng.uniform(2.9, 3.7)),
        window_spacing_m=span((1.6, 2.6), (1.2, 1.5)), shop_frac=float(rng.uniform(0.05, 0.8)),
        centre_line=bool(rng.random() < 0.7),
    )


def canberra_style(rng: np.random.Generator, name: str) -> Style:
    """Leafy, low-rise Canberra suburbs: wide verges, detached houses, terracotta and grey roofs."""
    style = suburb_style(rng, name, grass_rgb=(0.30, 0.36, 0.16))
    return replace(
        style, sidewalk_m=4.0, street_tree_prob=0.75, street_tree_spacing_m=10.0,
        park_tree_per_100m2=1.6, canopy_top_m=(8.0, 16.0), canopy_radius_m=(3.0, 5.5),
        roof_palette=((0.55, 0.25, 0.16), (0.62, 0.32, 0.20), (0.30, 0.30, 0.32), (0.48, 0.46, 0.44),
                      (0.70, 0.66, 0.58)),
        open_lot_frac=0.22, car_prob=0.15, shop_frac=0.02,
    )
