"""One georeferenced synthetic place: its world, its lit aerial mosaic and its street-view camera look."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image
from scipy import ndimage

from cbev.data.synthetic import aerial, colour, panorama
from cbev.data.synthetic.georef import Frame
from cbev.data.synthetic.styles import Style
from cbev.data.synthetic.world import BUILDING, CAR, STREET_KINDS, TRUNK, World, generate_world

# Seed streams: every random draw is keyed by (seed, dataset, place, purpose[, item]).
DATASET_CODES = {"vigor": 1, "cvusa": 2, "cvact": 3}
WORLD, LOOK, PANO, SPLIT, IDS, PLACE, STYLE = range(7)


def rng_for(seed: int, dataset: str, *keys: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), DATASET_CODES[dataset], *map(int, keys)])


@dataclass(frozen=True)
class City:
    name: str
    frame: Frame
    style: Style
    world: World                 # without cars
    aerial_world: World          # with the cars of the aerial's time
    ground_world: World          # with the cars of the street-view time
    sun: aerial.Sun
    mosaic: Image.Image          # the whole world seen from above, one pixel per cell
    street_look: colour.ViewColour


def build_city(name: str, style: Style, frame: Frame, seed: int, dataset: str, place: int,
               south: bool = False, world: World | None = None) -> City:
    """Generate the world of one place (unless `world` is given) and render its aerial mosaic."""
    if world is None:
        world = generate_world(style, frame.n, frame.cell_m, [int(seed), DATASET_CODES[dataset], place, WORLD])
    look = rng_for(seed, dataset, place, LOOK)
    sun = aerial.draw_sun(look, south=south)
    aerial_look = colour.aerial_colour(look)
    street_look = colour.street_colour(look)
    aerial_world = world.view("aerial")
    mosaic = aerial.render_city(aerial_world, sun, aerial_look, look)
    return City(name, frame, style, world, aerial_world, world.view("ground"), sun, mosaic, street_look)


def camera_cells(city: City) -> np.ndarray:
    """Boolean raster of cells a street-view camera may stand in: road or sidewalk, clear of
    buildings, trunks and the street-view time's cars by at least one cell."""
    g = city.ground_world
    blocked = np.isin(g.kind, (BUILDING, TRUNK, CAR))
    blocked = ndimage.binary_dilation(blocked, iterations=1)
    return np.isin(g.kind, STREET_KINDS) & ~blocked


def street_view(city: City, row: float, col: float, spec: panorama.PanoramaSpec,
                rng: np.random.Generator) -> np.ndarray:
    """The panorama (uint8 H x W x 3) of a camera at continuous cell position (row, col)."""
    sky = panorama.draw_sky(rng)
    look = colour.street_colour(rng, city.street_look)
    rgb, _, _ = panorama.render(city.ground_world, row, col, spec, sky, rng)
    return colour.apply_colour(rgb, look, rng)
