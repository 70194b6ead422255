"""Cities of districts (the pretraining world's many layouts): the composite is its districts' worlds, cell by cell."""
from __future__ import annotations

import numpy as np
import pytest

from cbev.data.synthetic.districts import composite, district_map
from cbev.data.synthetic.styles import NEW_YORK, SEATTLE, district_style
from cbev.data.synthetic.vigor_writer import vigor_city
from cbev.data.synthetic.world import generate_world

N, CELL_M = 240, 0.6


@pytest.fixture(scope="module")
def parts():
    rng = np.random.default_rng(3)
    styles = [district_style(NEW_YORK, rng, f"d{k}") for k in range(3)]
    worlds = [generate_world(s, N, CELL_M, [7, k]) for k, s in enumerate(styles)]
    owner = district_map(N, CELL_M, 50.0, len(worlds), rng)
    return worlds, owner, composite(worlds, owner)


def test_district_map_gives_every_style_a_share_of_the_city(parts):
    _, owner, _ = parts
    assert set(np.unique(owner)) == {0, 1, 2}
    assert owner.shape == (N, N)
    # About (144 m / 50 m)^2 = 9 districts over 3 styles: each style holds a good share of the city.
    shares = np.bincount(owner.ravel(), minlength=3) / owner.size
    assert shares.min() > 0.1


def test_composite_takes_each_cell_from_its_district(parts):
    worlds, owner, merged = parts
    for field in ("kind", "height", "top_rgb", "side_rgb", "canopy_top", "canopy_bot", "canopy_rgb"):
        out = getattr(merged, field)
        for k, w in enumerate(worlds):
            here = owner == k
            assert np.array_equal(out[here], getattr(w, field)[here]), field


def test_composite_lots_keep_their_windows_and_cars_their_district(parts):
    worlds, owner, merged = parts
    for k, w in enumerate(worlds):
        here = (owner == k) & (w.lot >= 0)
        assert np.array_equal(merged.win_spacing[merged.lot[here]], w.win_spacing[w.lot[here]])
        assert np.array_equal(merged.win_rgb[merged.lot[here]], w.win_rgb[w.lot[here]])
    assert np.array_equal(merged.lot >= 0, np.choose(owner, [w.lot >= 0 for w in worlds]))
    # Every car cell lies in the district of the world it came from, and each view shows that world's cars.
    for view in ("aerial", "ground"):
        got = merged.view(view)
        want = np.choose(owner, [w.view(view).kind for w in worlds])
        assert np.array_equal(got.kind, want)


def test_district_styles_vary_structure_and_keep_materials():
    rng = np.random.default_rng(0)
    drawn = [district_style(SEATTLE, rng, f"d{k}") for k in range(40)]
    assert all(s.roof_palette == SEATTLE.roof_palette and s.grass_rgb == SEATTLE.grass_rgb for s in drawn)
    assert len({s.grid_angle_deg for s in drawn}) == 40
    assert 0 < sum(s.alley_m > 0 for s in drawn) < 40
    assert min(s.block_u_m[0] for s in drawn) < 70 < 110 < max(s.block_u_m[0] for s in drawn)


def test_vigor_city_of_districts_leaves_other_cities_alone():
    spec = {"cities": ["NewYork"], "styles": 2, "size_m": 60.0}
    plain, _ = vigor_city(0, 3, 0)
    other, _ = vigor_city(0, 3, 0, districts=spec)     # Chicago is not named: unchanged
    assert np.array_equal(np.asarray(plain.mosaic), np.asarray(other.mosaic))
    mixed, _ = vigor_city(1, 3, 0, districts=spec)
    assert mixed.world.style == "NewYork-d0+NewYork-d1"
    again, _ = vigor_city(1, 3, 0, districts=spec)
    assert np.array_equal(np.asarray(mixed.mosaic), np.asarray(again.mosaic))
