"""Georeference of a world raster: the Web-Mercator pixel grid it is laid on.

A world of n x n cells is centred on (lat0, lon0); one cell is `px_per_cell` native pixels of
zoom `zoom`, so cell coordinates map to Mercator pixel offsets by a scale and a shift, exactly as
the aerial images of the real datasets do. The 3D geometry uses one metric cell size, that of the
centre latitude; across a world of at most a few kilometres the Mercator scale changes by less
than 0.1 % (cos(lat) varies by tan(lat) * distance / earth radius), a few centimetres at its edges.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbev import geo


@dataclass(frozen=True)
class Frame:
    lat0: float
    lon0: float
    zoom: int
    px_per_cell: float
    n: int

    @property
    def cell_m(self) -> float:
        """Metres per cell at the centre latitude."""
        return float(self.px_per_cell * geo.metres_per_pixel(self.lat0, self.zoom))

    def px_offset(self, row: np.ndarray | float, col: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Native-pixel offset (drow south, dcol east) of a continuous cell position from the centre."""
        c = self.n / 2
        return ((np.asarray(row, dtype=float) - c) * self.px_per_cell,
                (np.asarray(col, dtype=float) - c) * self.px_per_cell)

    def latlon(self, row: np.ndarray | float, col: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) in degrees of a continuous cell position."""
        drow, dcol = self.px_offset(row, col)
        lat, lon = geo.pixel_offset_to_latlon(self.lat0, self.lon0, drow, dcol, self.zoom)
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)

    def cells(self, lat: np.ndarray | float, lon: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous cell position of (lat, lon): the inverse of `latlon`."""
        drow, dcol = geo.latlon_to_pixel_offset(self.lat0, self.lon0, lat, lon, self.zoom)
        c = self.n / 2
        return (np.asarray(drow, dtype=float) / self.px_per_cell + c,
                np.asarray(dcol, dtype=float) / self.px_per_cell + c)


def frame_for_cell_size(lat0: float, lon0: float, zoom: int, cell_m: float, n: int) -> Frame:
    """A frame whose cells are `cell_m` metres at the centre latitude."""
    return Frame(lat0, lon0, zoom, cell_m / float(geo.metres_per_pixel(lat0, zoom)), n)


def coord(x: float) -> str:
    """A coordinate as written in file names: the shortest text that reads back as the same float."""
    return repr(float(x))
