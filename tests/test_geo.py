"""Geometry: Web-Mercator pixels against an independent formula, distances, UTM against published points."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from cbev import geo

WGS84_E2 = geo.WGS84_F * (2 - geo.WGS84_F)


def dms(d: float, m: float, s: float) -> float:
    return float(np.sign(d) * (abs(d) + m / 60 + s / 3600))


def tile_pixel(lat: np.ndarray, lon: np.ndarray, zoom: int) -> tuple[np.ndarray, np.ndarray]:
    """World pixel (row, col) of the 256 px tile pyramid, written with the sine form of the northing."""
    s = np.sin(np.radians(lat))
    size = 256 * 2.0**zoom
    row = (0.5 - np.log((1 + s) / (1 - s)) / (4 * np.pi)) * size
    col = (lon + 180.0) / 360.0 * size
    return row, col


def test_metres_per_pixel_values() -> None:
    assert geo.metres_per_pixel(0.0, 0) == pytest.approx(156543.03392, rel=1e-15)
    assert geo.metres_per_pixel(60.0, 0) == pytest.approx(156543.03392 / 2, rel=1e-12)
    lat = np.array([37.75, 40.74, 41.87, 47.6])
    out = geo.metres_per_pixel(lat, 20)
    assert isinstance(out, np.ndarray) and out.shape == (4,)
    np.testing.assert_allclose(out, 156543.03392 * np.cos(np.radians(lat)) / 2**20, rtol=1e-14)
    np.testing.assert_allclose(geo.metres_per_pixel(lat, 21), out / 2, rtol=1e-14)
    # VIGOR at zoom 20 has 10.1 to 11.8 cm per pixel over its latitudes.
    assert 0.100 < out.min() and out.max() < 0.119


def test_mercator_y_and_inverse() -> None:
    assert geo.mercator_y(0.0) == 0.0
    # The Web-Mercator world is a square: latitude 85.0511... maps to half the circumference.
    assert geo.mercator_y(85.05112877980659) == pytest.approx(np.pi * 6378137.0, abs=1e-6)
    lat = np.linspace(-85, 85, 1001)
    np.testing.assert_allclose(geo.mercator_y_to_lat(geo.mercator_y(lat)), lat, atol=1e-12)
    np.testing.assert_allclose(geo.mercator_y(-lat), -np.asarray(geo.mercator_y(lat)), atol=1e-6)


def test_pixel_offset_matches_tile_pyramid() -> None:
    rng = np.random.default_rng(0)
    lat0, lon0 = rng.uniform(-70, 70, 500), rng.uniform(-179, 179, 500)
    lat1, lon1 = lat0 + rng.uniform(-0.01, 0.01, 500), lon0 + rng.uniform(-0.01, 0.01, 500)
    for zoom in (0, 19, 20, 21):
        drow, dcol = geo.latlon_to_pixel_offset(lat0, lon0, lat1, lon1, zoom)
        r0, c0 = tile_pixel(lat0, lon0, zoom)
        r1, c1 = tile_pixel(lat1, lon1, zoom)
        # Offsets of up to ~10^4 px at zoom 21; the two formulas agree to float rounding of world pixels.
        np.testing.assert_allclose(drow, r1 - r0, atol=2e-6 * 2.0**zoom / 2**19 + 1e-9)
        np.testing.assert_allclose(dcol, c1 - c0, atol=2e-6 * 2.0**zoom / 2**19 + 1e-9)


def test_pixel_offset_directions_and_scale() -> None:
    # One pixel east / south at lat 40 is metres_per_pixel on the ground (same sphere as the grid).
    lat0, lon0, zoom = 40.0, -74.0, 20
    mpp = geo.metres_per_pixel(lat0, zoom)
    lat_e, lon_e = geo.pixel_offset_to_latlon(lat0, lon0, 0.0, 100.0, zoom)
    lat_s, lon_s = geo.pixel_offset_to_latlon(lat0, lon0, 100.0, 0.0, zoom)
    assert lat_e == pytest.approx(lat0, abs=1e-12) and lon_e > lon0
    assert lat_s < lat0 and lon_s == pytest.approx(lon0, abs=1e-12)
    r = geo.WEB_MERCATOR_RADIUS_M
    assert r * geo.haversine_rad(lat0, lon0, lat_e, lon_e) == pytest.approx(100 * mpp, rel=1e-6)
    # Southward the Mercator scale changes with latitude: 100 px span the scale at the midpoint.
    mid = (lat0 + lat_s) / 2
    assert r * geo.haversine_rad(lat0, lon0, lat_s, lon_s) == pytest.approx(
        100 * geo.metres_per_pixel(mid, zoom), rel=1e-9)
    north, east = geo.local_metres(lat0, lon0, lat_s, lon_e)
    assert north == pytest.approx(-100 * mpp, rel=1e-9) and east == pytest.approx(100 * mpp, rel=1e-9)


def test_mercator_differs_from_flat_approximation() -> None:
    # 1.5 km north of lat 60 at zoom 20: a flat scale says 20000 px; the Mercator northing grows by
    # the second-order term tan(lat) * dlat / 2 (4 px here).
    lat0 = 60.0
    mpp = geo.metres_per_pixel(lat0, 20)
    dphi = 20000 * mpp / geo.WEB_MERCATOR_RADIUS_M
    lat1 = lat0 + np.degrees(dphi)
    drow, _ = geo.latlon_to_pixel_offset(lat0, 0.0, lat1, 0.0, 20)
    r0, _ = tile_pixel(np.array(lat0), np.array(0.0), 20)
    r1, _ = tile_pixel(np.array(lat1), np.array(0.0), 20)
    assert drow == pytest.approx(float(r1 - r0), abs=1e-4)
    assert drow == pytest.approx(-20000 * (1 + np.tan(np.radians(lat0)) * dphi / 2), abs=0.01)
    assert abs(drow + 20000) > 4


def test_pixel_offset_inverse_is_exact() -> None:
    rng = np.random.default_rng(1)
    lat0, lon0 = rng.uniform(-80, 80, 2000), rng.uniform(-180, 180, 2000)
    drow, dcol = rng.uniform(-5000, 5000, 2000), rng.uniform(-5000, 5000, 2000)
    lat1, lon1 = geo.pixel_offset_to_latlon(lat0, lon0, drow, dcol, 20)
    back_r, back_c = geo.latlon_to_pixel_offset(lat0, lon0, lat1, lon1, 20)
    np.testing.assert_allclose(back_r, drow, atol=1e-6)
    np.testing.assert_allclose(back_c, dcol, atol=1e-6)
    assert np.all((lon1 >= -180) & (lon1 < 180))


def test_pixel_offset_across_antimeridian() -> None:
    drow, dcol = geo.latlon_to_pixel_offset(0.0, 179.9999, 0.0, -179.9999, 20)
    assert drow == 0.0
    assert dcol == pytest.approx(0.0002 / 360 * 256 * 2**20, rel=1e-6)


def test_scalars_in_scalars_out() -> None:
    out = geo.latlon_to_pixel_offset(40.0, -74.0, 40.001, -74.001, 20)
    assert all(isinstance(v, float) for v in out)
    assert isinstance(geo.haversine_m(0.0, 0.0, 1.0, 1.0), float)


def test_haversine() -> None:
    assert geo.haversine_rad(0.0, 0.0, 0.0, 90.0) == pytest.approx(np.pi / 2, abs=1e-15)
    assert geo.haversine_rad(0.0, 0.0, 90.0, 0.0) == pytest.approx(np.pi / 2, abs=1e-15)
    assert geo.haversine_rad(10.0, 20.0, -10.0, -160.0) == pytest.approx(np.pi, abs=1e-7)
    assert geo.haversine_m(40.0, -74.0, 41.0, -74.0) == pytest.approx(geo.EARTH_MEAN_RADIUS_M * np.pi / 180)
    rng = np.random.default_rng(2)
    a = rng.uniform(-80, 80, (4, 100))
    d = geo.haversine_rad(a[0], a[1], a[2], a[3])
    np.testing.assert_allclose(d, geo.haversine_rad(a[2], a[3], a[0], a[1]), atol=1e-15)
    # Brute force: the angle between the two unit vectors.
    def unit(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        p, lam = np.radians(lat), np.radians(lon)
        return np.stack([np.cos(p) * np.cos(lam), np.cos(p) * np.sin(lam), np.sin(p)])
    u, v = unit(a[0], a[1]), unit(a[2], a[3])
    np.testing.assert_allclose(d, np.arctan2(np.linalg.norm(np.cross(u.T, v.T), axis=1), (u * v).sum(0)),
                               atol=1e-12)


# Published worked examples of the GDA94 Technical Manual (zone 55 south; GRS80 and WGS84 differ
# there by far less than the 1 mm of the printed values).
PUBLISHED_UTM = [
    ((dms(-37, 57, 3.7203), dms(144, 25, 29.5244)), (273741.297, 5796489.777)),  # Flinders Peak
    ((dms(-37, 39, 10.1561), dms(143, 55, 35.3839)), (228854.052, 5828259.038)),  # Buninyong
]


@pytest.mark.parametrize("latlon,en", PUBLISHED_UTM)
def test_utm_published_points(latlon: tuple[float, float], en: tuple[float, float]) -> None:
    e, n = geo.latlon_to_utm(*latlon, 55, True)
    assert abs(e - en[0]) < 1e-3 and abs(n - en[1]) < 1e-3
    lat, lon = geo.utm_to_latlon(*en, 55, True)
    assert geo.haversine_m(lat, lon, *latlon) < 1e-3


def snyder_utm(lat: float, lon: float, lon0: float, south: bool) -> tuple[float, float]:
    """The USGS series of Snyder (1987), eq. 8-9/8-10, written independently as a cross-check."""
    a, e2 = geo.WGS84_A, WGS84_E2
    ep2 = e2 / (1 - e2)
    p = np.radians(lat)
    n = a / np.sqrt(1 - e2 * np.sin(p) ** 2)
    t, c, aa = np.tan(p) ** 2, ep2 * np.cos(p) ** 2, np.radians(lon - lon0) * np.cos(p)
    m = a * ((1 - e2 / 4 - 3 * e2**2 / 64 - 5 * e2**3 / 256) * p
             - (3 * e2 / 8 + 3 * e2**2 / 32 + 45 * e2**3 / 1024) * np.sin(2 * p)
             + (15 * e2**2 / 256 + 45 * e2**3 / 1024) * np.sin(4 * p) - 35 * e2**3 / 3072 * np.sin(6 * p))
    x = 0.9996 * n * (aa + (1 - t + c) * aa**3 / 6 + (5 - 18 * t + t * t + 72 * c - 58 * ep2) * aa**5 / 120)
    y = 0.9996 * (m + n * np.tan(p) * (aa**2 / 2 + (5 - t + 9 * c + 4 * c * c) * aa**4 / 24
                                         + (61 - 58 * t + t * t + 600 * c - 330 * ep2) * aa**6 / 720))
    return 500000 + x, y + (1e7 if south else 0.0)


def test_utm_canberra_two_ways() -> None:
    # Canberra (the CVACT area): E 693,714.434 m, N 6,093,725.185 m in zone 55 south.
    e, n = geo.latlon_to_utm(-35.2809, 149.1300, 55, True)
    assert e == pytest.approx(693714.434, abs=1e-3) and n == pytest.approx(6093725.185, abs=1e-3)
    se, sn = snyder_utm(-35.2809, 149.1300, 147.0, True)
    assert abs(e - se) < 1e-3 and abs(n - sn) < 1e-3


def test_utm_snyder_agreement_over_zone() -> None:
    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(-60, 60, 200), rng.uniform(-2.5, 2.5, 200) + 147.0
    e, n = geo.latlon_to_utm(lat, lon, 55, False)
    se, sn = snyder_utm(lat, lon, 147.0, False)
    # Snyder's series is truncated in e'^2 and the longitude; within 2.5 deg it holds to a millimetre.
    assert np.abs(e - se).max() < 1e-3 and np.abs(n - sn).max() < 1e-3


def test_meridian_arc_and_central_meridian_northing_by_quadrature() -> None:
    a, e2 = geo.WGS84_A, WGS84_E2
    for lat in (-80.0, -35.2809, 0.0, 12.5, 47.6, 84.0):
        arc = quad(lambda p: a * (1 - e2) / (1 - e2 * np.sin(p) ** 2) ** 1.5, 0.0, np.radians(lat),
                   epsabs=1e-7, epsrel=1e-13)[0]
        assert geo.meridian_arc_m(lat) == pytest.approx(arc, abs=1e-6)
        _, n = geo.latlon_to_utm(lat, 147.0, 55, False)
        assert n == pytest.approx(0.9996 * arc, abs=1e-6)
    # The quarter meridian of WGS84 is 10,001,965.729 m.
    assert geo.meridian_arc_m(90.0) == pytest.approx(10001965.729, abs=1e-3)


@pytest.mark.parametrize("south", [False, True])
def test_utm_round_trip(south: bool) -> None:
    rng = np.random.default_rng(4)
    zone = 55
    lat = rng.uniform(0.5, 84, 5000) * (-1 if south else 1)
    lon = geo.utm_central_meridian(zone) + rng.uniform(-3, 3, 5000)
    e, n = geo.latlon_to_utm(lat, lon, zone, south)
    lat2, lon2 = geo.utm_to_latlon(e, n, zone, south)
    assert np.max(geo.haversine_m(lat, lon, lat2, lon2)) < 1e-3
    e2, n2 = geo.latlon_to_utm(lat2, lon2, zone, south)
    assert np.max(np.abs(e2 - e)) < 1e-3 and np.max(np.abs(n2 - n)) < 1e-3


def test_utm_zone_bounds() -> None:
    assert geo.utm_central_meridian(1) == -177.0 and geo.utm_central_meridian(55) == 147.0
    with pytest.raises(ValueError):
        geo.utm_central_meridian(61)
