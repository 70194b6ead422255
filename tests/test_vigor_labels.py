"""Every line of the real (corrected) VIGOR label files: format, geometry, and Table 5 side lengths."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cbev import geo
from cbev.data import vigor

# Lines per file. `wc -l` reports one less for the label files and for NewYork's satellite list:
# their last line has no final newline. The satellite lists add up to the paper's 90,618 aerials;
# same-area train / test of three cities are 38,501 / 38,498 of the paper's 52,609 / 52,605.
LINES = {
    "Chicago/same_area_balanced_test__corrected.txt": 12739,
    "Chicago/same_area_balanced_train__corrected.txt": 12740,
    "NewYork/same_area_balanced_test__corrected.txt": 13884,
    "NewYork/same_area_balanced_train__corrected.txt": 13885,
    "Seattle/same_area_balanced_test__corrected.txt": 11875,
    "Seattle/same_area_balanced_train__corrected.txt": 11876,
}
AERIALS = {"Chicago": 22308, "NewYork": 23279, "SanFrancisco": 24255, "Seattle": 20776}
# VIGOR chose positives with its constant 0.114 m per pixel: the central quarter of a 640 px
# aerial is +-160 px = +-18.24 m from the centre, the whole image +-36.48 m.
QUARTER_M = 160 * 0.114
HALF_M = 320 * 0.114


@pytest.fixture(scope="module")
def vigor_dir(shared_dir: Path) -> Path:
    path = shared_dir / "data" / "vigor-splits-corrected"
    if not path.is_dir():
        pytest.skip(f"{path} is absent")
    return path


@pytest.fixture(scope="module")
def tables(vigor_dir: Path) -> dict[str, vigor.LabelTable]:
    return {rel: vigor.parse_label_file(vigor_dir / rel) for rel in LINES}


@pytest.fixture(scope="module")
def satellite_lists(vigor_dir: Path) -> dict[str, list[str]]:
    return {city: vigor.read_satellite_list(vigor_dir / city / "satellite_list.txt") for city in vigor.CITIES}


def test_line_counts(tables: dict[str, vigor.LabelTable], satellite_lists: dict[str, list[str]]) -> None:
    assert {rel: len(t) for rel, t in tables.items()} == LINES
    assert {city: len(names) for city, names in satellite_lists.items()} == AERIALS
    assert sum(AERIALS.values()) == 90618
    for t in tables.values():  # no blank lines: line numbers are 1..n
        np.testing.assert_array_equal(t.line, np.arange(1, len(t) + 1))


def test_first_record(vigor_dir: Path) -> None:
    first = vigor.read_labels(vigor_dir / "Chicago/same_area_balanced_test__corrected.txt")[0]
    assert first.panorama == "L-1poX8YZAmBZVLMqBu-4w,41.877949,-87.689396,.jpg"
    assert (first.lat, first.lon) == (41.877949, -87.689396)
    assert len(first.aerials) == 4
    assert first.aerials[0] == vigor.AerialRef("satellite_41.877971796211014_-87.68943505304125.png",
                                               41.877971796211014, -87.68943505304125, 23.0, -29.0)
    assert first.aerials[3].d0 == -307.0 and first.aerials[3].d1 == 297.0


def test_aerials_are_listed_and_form_a_block(tables: dict[str, vigor.LabelTable],
                                             satellite_lists: dict[str, list[str]]) -> None:
    for rel, t in tables.items():
        listed = set(satellite_lists[rel.split("/")[0]])
        assert set(t.aerial.ravel()) <= listed, rel
        # The four aerials of a line are the 2 x 2 block of grid cells around the panorama.
        assert (np.sort(t.aerial, axis=1)[:, 1:] != np.sort(t.aerial, axis=1)[:, :-1]).all(), rel
        lat_s, lon_s = np.sort(t.aerial_lat, axis=1), np.sort(t.aerial_lon, axis=1)
        assert (lat_s[:, 0] == lat_s[:, 1]).all() and (lat_s[:, 2] == lat_s[:, 3]).all(), rel
        assert (lat_s[:, 1] < lat_s[:, 2]).all() and (lon_s[:, 1] < lon_s[:, 2]).all(), rel


def test_deltas_agree_with_mercator_geometry(tables: dict[str, vigor.LabelTable]) -> None:
    """(d0, d1) against the camera pixel computed from the two file names, for every aerial."""
    errors = []
    for rel, t in tables.items():
        drow, dcol = geo.latlon_to_pixel_offset(t.aerial_lat, t.aerial_lon,
                                                t.lat[:, None], t.lon[:, None], 20)
        cam_row, cam_col = vigor.camera_pixel(t.d0, t.d1)
        err = np.stack([cam_row - (320 + drow), cam_col - (320 + dcol)])
        # Measured: at most 5.6 px (row) / 4.5 px (column) in any file, 0.6 m at these resolutions.
        assert np.abs(err).max() <= 6.0, rel
        # No bias (measured <= 0.023 px; standard error ~0.01): a sign or centre slip would show here.
        assert np.abs(err.mean(axis=(1, 2))).max() < 0.05, rel
        errors.append(err.reshape(2, -1))
        if rel.startswith("Seattle"):
            # The original VIGOR constant 0.114 m/px is off by 13 % at Seattle: tens of pixels.
            const = (np.asarray(geo.local_metres(t.aerial_lat, t.aerial_lon, t.lat[:, None],
                                                 t.lon[:, None])[1]) / 0.114)
            assert np.abs(320 + const - cam_col).max() > 30
    err = np.concatenate(errors, axis=1)
    # Measured over all 307,996 aerials: mean |error| 1.63 px per axis, 2.50 px as a distance.
    assert np.abs(err).mean() < 2.0
    assert np.hypot(*err).mean() < 3.0


def test_positive_and_semi_positive_regions(tables: dict[str, vigor.LabelTable]) -> None:
    """Positives lie in the central quarter (in VIGOR's 0.114 m/px metres), semi-positives outside it."""
    tol = 0.1  # metres: the distance formula of the dataset authors is not known to better than ~1 px
    for rel, t in tables.items():
        north, east = geo.local_metres(t.aerial_lat, t.aerial_lon, t.lat[:, None], t.lon[:, None])
        cheb = np.maximum(np.abs(north), np.abs(east))
        assert cheb[:, 0].max() < QUARTER_M + tol, rel
        assert cheb[:, 1:].min() > QUARTER_M - tol, rel
        assert cheb[:, 1:].max() < HALF_M + tol, rel
        row, col = vigor.camera_pixel(t.d0, t.d1)
        assert ((row[:, 0] >= 0) & (row[:, 0] < 640) & (col[:, 0] >= 0) & (col[:, 0] < 640)).all(), rel
    # So in true pixels the positive region is not the central 320 px: at Seattle (10.1 cm/px)
    # positives reach 183 px from the centre and semi-positive cameras fall outside the image.
    sea = tables["Seattle/same_area_balanced_train__corrected.txt"]
    assert np.maximum(np.abs(sea.d0[:, 0]), np.abs(sea.d1[:, 0])).max() > 175
    row, col = vigor.camera_pixel(sea.d0[:, 1:], sea.d1[:, 1:])
    assert ((row < 0) | (row >= 640) | (col < 0) | (col >= 640)).any()


# Table 5 (paper.tex, tab:datasets-metadata): aerial side lengths in metres, (min, max).
TABLE5 = {
    "same-area": (vigor.CITIES, (64.3, 75.3)),
    "cross-area train": (vigor.CROSS_TRAIN_CITIES, (64.3, 72.3)),
    "cross-area test": (vigor.CROSS_TEST_CITIES, (71.0, 75.3)),
}


@pytest.mark.parametrize("split", list(TABLE5))
def test_table5_side_lengths(split: str, satellite_lists: dict[str, list[str]]) -> None:
    cities, (lo, hi) = TABLE5[split]
    names = [n for c in cities for n in satellite_lists[c]]
    side = vigor.side_lengths_m(names)
    # Web-Mercator sizes (what m_per_px uses): same 64.40 / 75.56, train 64.40 / 72.44,
    # test 71.12 / 75.56 m.
    assert abs(side.min() - lo) < 0.5 and abs(side.max() - hi) < 0.5
    # The published digits are the north-south ground extent on the WGS84 ellipsoid: they match
    # to the rounding of the last digit.
    lat, _ = vigor.parse_aerial_names(names)
    top, _ = geo.pixel_offset_to_latlon(lat, 0.0, -320.0, 0.0, 20)
    bottom, _ = geo.pixel_offset_to_latlon(lat, 0.0, 320.0, 0.0, 20)
    extent = np.asarray(geo.meridian_arc_m(top)) - np.asarray(geo.meridian_arc_m(bottom))
    assert abs(extent.min() - lo) <= 0.05 and abs(extent.max() - hi) <= 0.05
