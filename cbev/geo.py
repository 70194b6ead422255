"""Geometry of the three datasets: Web-Mercator pixels, great-circle distances and UTM.

Conventions (the one place they are written down; every module follows them):

- Web Mercator: the native pixel of zoom level z is the pixel of the 256 px tile pyramid,
  metres per native pixel = 156543.03392 * cos(lat) / 2**z. An image stored at S px whose native
  frame is N px has N / S times that. Latitudes and longitudes are degrees (WGS84) everywhere.
- Aerial images are north-up: rows run south, columns run east. Pixel offsets are (drow, dcol).
- VIGOR label deltas (d0, d1) are in the 640 px native frame at zoom 20: the camera stands at
  row = 320 + d0, col = 320 - d1 (d0 = satellite minus panorama latitude in pixels of Mercator
  northing, d1 = satellite minus panorama longitude in pixels).
- Panoramas are equirectangular and north-aligned by default: the centre column looks north and
  azimuth grows to the right (clockwise seen from above). Column u of W has azimuth
  ((u + 0.5) / W - 0.5) * 360 deg. Row 0 looks up (elevation +90 deg for a full 180 deg panorama).
- Heading theta (deg, clockwise from north): the camera's panorama is the north-aligned one
  rolled by np.roll(pano, -round(theta / 360 * W), axis=width), so its centre column looks at theta.
- BEV maps (l_B x l_B cells) are in the camera frame: camera at ((l_B - 1) / 2, (l_B - 1) / 2),
  forward = up (row decreasing), right = column increasing. A point at distance r and relative
  azimuth a (clockwise from forward) lies at row = c - r cos a, col = c + r sin a (in cells).
- Score-volume slice i is the heading theta_i = i * 360 / n_theta clockwise from north: the BEV
  template is rotated clockwise (as displayed: rows down, columns right) by theta_i before it is
  correlated with the north-up aerial map.
- Translation hypothesis (i, j) of the n_t x n_t grid is the valid-correlation offset (i + o, j + o)
  with o = (l_A - l_B + 1 - n_t) // 2; the camera then sits at aerial-map cell
  (i + o + (l_B - 1) / 2, j + o + (l_B - 1) / 2).
- Great-circle distances use a sphere of mean radius 6371008.8 m; haversine_rad is the central
  angle (radians on the unit sphere), the metric of hard-negative mining by GPS.
- UTM is the WGS84 transverse Mercator (scale 0.9996, false easting 500 km, false northing 10,000 km
  in the south), evaluated with Krueger's series in the third flattening to order n**6
  (nanometre accuracy within a zone).

Every function accepts Python floats or numpy arrays and broadcasts; arrays in, arrays out.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

WEB_MERCATOR_M_PER_PX_Z0 = 156543.03392  # equator, zoom 0, 256 px tiles
WEB_MERCATOR_RADIUS_M = 6378137.0
EARTH_MEAN_RADIUS_M = 6371008.8
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
UTM_K0 = 0.9996
UTM_FALSE_EASTING = 500_000.0
UTM_FALSE_NORTHING_SOUTH = 10_000_000.0


def _out(x: np.ndarray) -> np.ndarray | float:
    """Return a Python float for 0-d results so scalar callers get scalars."""
    return float(x) if np.ndim(x) == 0 else x


def wrap_lon(lon_deg: ArrayLike) -> np.ndarray | float:
    """Longitude wrapped into [-180, 180)."""
    return _out((np.asarray(lon_deg, dtype=float) + 180.0) % 360.0 - 180.0)


def metres_per_pixel(lat_deg: ArrayLike, zoom: ArrayLike) -> np.ndarray | float:
    """Ground metres per native Web-Mercator pixel at latitude `lat_deg` and zoom level `zoom`."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    return _out(WEB_MERCATOR_M_PER_PX_Z0 * np.cos(lat) / np.exp2(np.asarray(zoom, dtype=float)))


def mercator_y(lat_deg: ArrayLike) -> np.ndarray | float:
    """Web-Mercator northing in metres (EPSG:3857 y): R * ln tan(pi/4 + lat/2)."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    return _out(WEB_MERCATOR_RADIUS_M * np.arcsinh(np.tan(lat)))


def mercator_y_to_lat(y_m: ArrayLike) -> np.ndarray | float:
    """Inverse of `mercator_y`: latitude in degrees of a Web-Mercator northing in metres."""
    y = np.asarray(y_m, dtype=float) / WEB_MERCATOR_RADIUS_M
    return _out(np.degrees(np.arctan(np.sinh(y))))


def _pixel_m(zoom: ArrayLike) -> np.ndarray:
    """Web-Mercator metres (at the equator) per native pixel of `zoom`."""
    return WEB_MERCATOR_M_PER_PX_Z0 / np.exp2(np.asarray(zoom, dtype=float))


def latlon_to_pixel_offset(lat0: ArrayLike, lon0: ArrayLike, lat1: ArrayLike, lon1: ArrayLike,
                           zoom: ArrayLike) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Pixel offset (drow south, dcol east) of point 1 from point 0 in the native grid at `zoom`."""
    px = _pixel_m(zoom)
    drow = (np.asarray(mercator_y(lat0)) - np.asarray(mercator_y(lat1))) / px
    dlon = np.radians(np.asarray(wrap_lon(np.asarray(lon1, dtype=float) - np.asarray(lon0, dtype=float))))
    dcol = WEB_MERCATOR_RADIUS_M * dlon / px
    return _out(drow), _out(dcol)


def pixel_offset_to_latlon(lat0: ArrayLike, lon0: ArrayLike, drow: ArrayLike, dcol: ArrayLike,
                           zoom: ArrayLike) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Inverse of `latlon_to_pixel_offset`: the point at pixel offset (drow, dcol) from point 0."""
    px = _pixel_m(zoom)
    y1 = np.asarray(mercator_y(lat0)) - np.asarray(drow, dtype=float) * px
    dlon = np.degrees(np.asarray(dcol, dtype=float) * px / WEB_MERCATOR_RADIUS_M)
    lon1 = np.asarray(lon0, dtype=float) + dlon
    return mercator_y_to_lat(y1), wrap_lon(lon1)


def local_metres(lat0: ArrayLike, lon0: ArrayLike, lat: ArrayLike,
                 lon: ArrayLike) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(north, east) metres of a point from (lat0, lon0), as an aerial image centred at lat0 measures them.

    That is the Web-Mercator pixel offset times the metres per pixel at lat0, so that distances
    agree with pose errors computed as pixels times `metres_per_pixel`.
    """
    drow, dcol = latlon_to_pixel_offset(lat0, lon0, lat, lon, 0)
    scale = np.asarray(metres_per_pixel(lat0, 0))
    return _out(-np.asarray(drow) * scale), _out(np.asarray(dcol) * scale)


def haversine_rad(lat0: ArrayLike, lon0: ArrayLike, lat1: ArrayLike, lon1: ArrayLike) -> np.ndarray | float:
    """Central angle in radians between two points (great circle on the unit sphere)."""
    p0, p1 = np.radians(np.asarray(lat0, dtype=float)), np.radians(np.asarray(lat1, dtype=float))
    dlam = np.radians(np.asarray(lon1, dtype=float) - np.asarray(lon0, dtype=float))
    h = np.sin((p1 - p0) / 2) ** 2 + np.cos(p0) * np.cos(p1) * np.sin(dlam / 2) ** 2
    return _out(2.0 * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0))))


def haversine_m(lat0: ArrayLike, lon0: ArrayLike, lat1: ArrayLike, lon1: ArrayLike) -> np.ndarray | float:
    """Great-circle distance in metres on the mean-radius sphere."""
    return _out(EARTH_MEAN_RADIUS_M * np.asarray(haversine_rad(lat0, lon0, lat1, lon1)))


# Krueger series of the transverse Mercator (coefficients in the third flattening n, to n**6).
_N = WGS84_F / (2.0 - WGS84_F)
_E = np.sqrt(WGS84_F * (2.0 - WGS84_F))  # first eccentricity
_RECT_A = WGS84_A / (1.0 + _N) * (1.0 + _N**2 / 4 + _N**4 / 64 + _N**6 / 256)  # rectifying radius


def _poly(coeffs: tuple[float, ...]) -> float:
    """Evaluate sum c_k n**k for k = 1.. (coefficient list starts at n**1)."""
    return sum(c * _N ** (k + 1) for k, c in enumerate(coeffs))


_ALPHA = np.array([
    _poly((1 / 2, -2 / 3, 5 / 16, 41 / 180, -127 / 288, 7891 / 37800)),
    _poly((0, 13 / 48, -3 / 5, 557 / 1440, 281 / 630, -1983433 / 1935360)),
    _poly((0, 0, 61 / 240, -103 / 140, 15061 / 26880, 167603 / 181440)),
    _poly((0, 0, 0, 49561 / 161280, -179 / 168, 6601661 / 7257600)),
    _poly((0, 0, 0, 0, 34729 / 80640, -3418889 / 1995840)),
    _poly((0, 0, 0, 0, 0, 212378941 / 319334400)),
])
_BETA = np.array([
    _poly((1 / 2, -2 / 3, 37 / 96, -1 / 360, -81 / 512, 96199 / 604800)),
    _poly((0, 1 / 48, 1 / 15, -437 / 1440, 46 / 105, -1118711 / 3870720)),
    _poly((0, 0, 17 / 480, -37 / 840, -209 / 4480, 5569 / 90720)),
    _poly((0, 0, 0, 4397 / 161280, -11 / 504, -830251 / 7257600)),
    _poly((0, 0, 0, 0, 4583 / 161280, -108847 / 3991680)),
    _poly((0, 0, 0, 0, 0, 20648693 / 638668800)),
])
_J2 = 2.0 * np.arange(1, 7)  # 2j for j = 1..6


def _conformal_tan(tau: np.ndarray) -> np.ndarray:
    """tan of the conformal latitude from tan of the geodetic latitude."""
    sigma = np.sinh(_E * np.arctanh(_E * tau / np.sqrt(1.0 + tau**2)))
    return tau * np.sqrt(1.0 + sigma**2) - sigma * np.sqrt(1.0 + tau**2)


def _tm_forward(lat_deg: ArrayLike, dlon_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Unscaled transverse Mercator (x east, y north) in metres, dlon from the central meridian."""
    phi = np.radians(np.asarray(lat_deg, dtype=float))
    lam = np.radians(np.asarray(dlon_deg, dtype=float))
    tau_c = _conformal_tan(np.tan(phi))
    xi_c = np.arctan2(tau_c, np.cos(lam))
    eta_c = np.arcsinh(np.sin(lam) / np.sqrt(tau_c**2 + np.cos(lam) ** 2))
    a = _ALPHA.reshape((-1,) + (1,) * np.ndim(xi_c))
    j2 = _J2.reshape(a.shape)
    xi = xi_c + np.sum(a * np.sin(j2 * xi_c) * np.cosh(j2 * eta_c), axis=0)
    eta = eta_c + np.sum(a * np.cos(j2 * xi_c) * np.sinh(j2 * eta_c), axis=0)
    return _RECT_A * eta, _RECT_A * xi


def _tm_inverse(x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `_tm_forward`: (lat, dlon) in degrees."""
    xi = np.asarray(y_m, dtype=float) / _RECT_A
    eta = np.asarray(x_m, dtype=float) / _RECT_A
    b = _BETA.reshape((-1,) + (1,) * np.ndim(xi))
    j2 = _J2.reshape(b.shape)
    xi_c = xi - np.sum(b * np.sin(j2 * xi) * np.cosh(j2 * eta), axis=0)
    eta_c = eta - np.sum(b * np.cos(j2 * xi) * np.sinh(j2 * eta), axis=0)
    tau_c = np.sin(xi_c) / np.sqrt(np.sinh(eta_c) ** 2 + np.cos(xi_c) ** 2)
    lam = np.arctan2(np.sinh(eta_c), np.cos(xi_c))
    # Newton's method on the conformal latitude; converges to machine precision in 2-3 steps.
    tau = tau_c.copy()
    for _ in range(5):
        tc = _conformal_tan(tau)
        dtc_dtau = (np.sqrt((1.0 + tc**2) * (1.0 + tau**2)) * (1.0 - _E**2)
                    / ((1.0 + (1.0 - _E**2) * tau**2)))
        tau = tau + (tau_c - tc) / dtc_dtau
    return np.degrees(np.arctan(tau)), np.degrees(lam)


def meridian_arc_m(lat_deg: ArrayLike) -> np.ndarray | float:
    """Distance in metres along the WGS84 meridian from the equator to `lat_deg` (signed)."""
    return _out(_tm_forward(lat_deg, 0.0)[1])


def utm_central_meridian(zone: int) -> float:
    """Longitude in degrees of the central meridian of UTM zone `zone` (1..60)."""
    if not 1 <= int(zone) <= 60:
        raise ValueError(f"UTM zone must be 1..60, got {zone}")
    return 6.0 * int(zone) - 183.0


def latlon_to_utm(lat: ArrayLike, lon: ArrayLike, zone: int,
                  south: bool) -> tuple[np.ndarray | float, np.ndarray | float]:
    """WGS84 (lat, lon) in degrees -> UTM (easting, northing) in metres in the given zone."""
    x, y = _tm_forward(lat, np.asarray(wrap_lon(np.asarray(lon, dtype=float) - utm_central_meridian(zone))))
    easting = UTM_K0 * x + UTM_FALSE_EASTING
    northing = UTM_K0 * y + (UTM_FALSE_NORTHING_SOUTH if south else 0.0)
    return _out(easting), _out(northing)


def utm_to_latlon(easting: ArrayLike, northing: ArrayLike, zone: int,
                  south: bool) -> tuple[np.ndarray | float, np.ndarray | float]:
    """UTM (easting, northing) in metres in the given zone -> WGS84 (lat, lon) in degrees."""
    x = (np.asarray(easting, dtype=float) - UTM_FALSE_EASTING) / UTM_K0
    y = (np.asarray(northing, dtype=float) - (UTM_FALSE_NORTHING_SOUTH if south else 0.0)) / UTM_K0
    lat, dlon = _tm_inverse(x, y)
    return _out(lat), wrap_lon(dlon + utm_central_meridian(zone))
