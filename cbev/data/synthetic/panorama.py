"""Equirectangular street-view panoramas ray-cast over the world's height field.

Column u of W looks at azimuth ((u + 0.5) / W - 0.5) * 360 deg (clockwise from north, the centre
column north); row v looks at elevation el_top - (v + 0.5) * (el_top - el_bottom) / H. A full
panorama spans +90..-90 deg; a CVUSA-like strip spans a band around the horizon (`PanoramaSpec.band`).

For each column the height field is sampled along the ray at increasing distances r_k. The solid
height h_k is seen under the elevation tangent t_k = (h_k - cam_h) / r_k, and the running maximum
M_k of t_k is the skyline so far: the ray of tangent T first hits the solid at the first k with
M_k >= T, found for all rows at once with one searchsorted over all columns (rows of M offset so
that the flattened array stays sorted). Floating tree canopies are slabs [bottom, top]: each
canopy sample covers one contiguous range of rows, and the nearest canopy per pixel is kept.
There is no sun in the panorama (lighting and shadows belong to the aerial view only).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cbev.data.synthetic.world import BUILDING, CAR, World

CAMERA_HEIGHT_M = 2.5
MAX_RANGE_M = 100.0
_LIM = 1000.0  # tangents are clipped to +-_LIM (within 0.06 deg of the vertical)
SKY, TOP, SIDE, CANOPY, FAR = range(5)  # what each pixel shows (render's `what` output)


@dataclass(frozen=True)
class PanoramaSpec:
    height: int
    width: int
    el_top_deg: float
    el_bottom_deg: float

    @staticmethod
    def full(height: int, width: int) -> "PanoramaSpec":
        """A complete equirectangular panorama (+90 to -90 deg)."""
        return PanoramaSpec(height, width, 90.0, -90.0)

    @staticmethod
    def band(height: int, width: int) -> "PanoramaSpec":
        """A strip centred on the horizon with square pixels: +-180 H / W deg (CVUSA-like crops)."""
        half = 180.0 * height / width
        return PanoramaSpec(height, width, half, -half)

    def elevations_deg(self) -> np.ndarray:
        v = np.arange(self.height) + 0.5
        return self.el_top_deg - v * (self.el_top_deg - self.el_bottom_deg) / self.height

    def azimuths_deg(self) -> np.ndarray:
        return ((np.arange(self.width) + 0.5) / self.width - 0.5) * 360.0


@dataclass(frozen=True)
class SkyLook:
    zenith_rgb: tuple[float, float, float]
    horizon_rgb: tuple[float, float, float]
    cloud_cover: float        # 0..1
    haze_m: float             # distance at which 63 % of a colour is haze


def draw_sky(rng: np.random.Generator) -> SkyLook:
    z = np.array([0.22, 0.42, 0.78]) * rng.uniform(0.85, 1.15, 3)
    h = np.array([0.72, 0.80, 0.90]) * rng.uniform(0.92, 1.08, 3)
    return SkyLook(tuple(np.clip(z, 0, 1).tolist()), tuple(np.clip(h, 0, 1).tolist()),
                   float(rng.uniform(0.0, 0.7)), float(rng.uniform(400.0, 1500.0)))


@lru_cache(maxsize=8)
def ray_distances(cell_m: float, max_range_m: float = MAX_RANGE_M) -> np.ndarray:
    """Sample distances: half a cell apart near the camera, growing 1.5 % per step further out."""
    r = [0.25 * cell_m]
    while r[-1] < max_range_m:
        r.append(r[-1] + max(0.5 * cell_m, 0.015 * r[-1]))
    out = np.array(r, dtype=np.float64)
    out.setflags(write=False)
    return out


def _interp_matrix(x: np.ndarray, n: int) -> np.ndarray:
    """(len(x), n) weights of linear interpolation at positions x in 0..n-1 (clamped)."""
    x = np.clip(x, 0, n - 1)
    i = np.minimum(np.floor(x).astype(np.int64), n - 2)
    f = x - i
    m = np.zeros((x.size, n), dtype=np.float32)
    m[np.arange(x.size), i] = 1 - f
    m[np.arange(x.size), i + 1] = f
    return m


def _sky(spec: PanoramaSpec, sky: SkyLook, rng: np.random.Generator) -> np.ndarray:
    """(W, H, 3) sky colours: horizon-to-zenith gradient and soft clouds (a coarse noise grid
    over azimuth x elevation, interpolated bilinearly by two small weight matrices)."""
    el_deg = spec.elevations_deg()
    el = np.radians(np.clip(el_deg, 0, 90))
    f = np.sqrt(np.sin(el))[None, :, None]
    base = np.asarray(sky.horizon_rgb) * (1 - f) + np.asarray(sky.zenith_rgb) * f
    base = np.broadcast_to(base, (spec.width, spec.height, 3)).astype(np.float32)
    if sky.cloud_cover <= 0:
        return base
    n_az, n_el = 20, 5
    coarse = rng.standard_normal((n_az + 1, n_el)).astype(np.float32)
    coarse[-1] = coarse[0]  # wraps around in azimuth
    a = _interp_matrix((np.arange(spec.width) + 0.5) / spec.width * n_az, n_az + 1)
    e = _interp_matrix(np.clip(el_deg, 0, 90) / 90.0 * (n_el - 1), n_el)
    # einsum's own loops, not BLAS: the same bytes whatever the thread count.
    field = np.einsum("we,he->wh", np.einsum("wa,ae->we", a, coarse, optimize=False), e, optimize=False)
    cloud = np.clip((field - (1.0 - 2.0 * sky.cloud_cover)) * 0.7, 0, 0.85)
    cloud *= np.clip(el_deg / 4.0, 0, 1)[None, :].astype(np.float32)
    return base + cloud[..., None] * (np.float32(0.93) - base)


def render(world: World, cam_row: float, cam_col: float, spec: PanoramaSpec, sky: SkyLook,
           rng: np.random.Generator, cam_h: float = CAMERA_HEIGHT_M,
           max_range_m: float = MAX_RANGE_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast a north-aligned panorama at continuous cell position (cam_row, cam_col).

    Returns the linear colour (H, W, 3) float32, what each pixel shows (H, W) in
    {SKY, TOP, SIDE, CANOPY, FAR}, and the horizontal distance to what it shows (H, W; inf for sky).
    """
    f32 = np.float32
    n, cell = world.n, world.cell_m
    h_px, w_px = spec.height, spec.width
    rk64 = ray_distances(cell, max_range_m)
    rk = rk64.astype(f32)
    k_n = rk.size
    az = np.radians(spec.azimuths_deg())
    d_row, d_col = (-np.cos(az)).astype(f32), np.sin(az).astype(f32)  # north = row decreasing
    steps = (rk64 / cell).astype(f32)
    rows = f32(cam_row) + d_row[:, None] * steps[None, :]             # (W, K)
    cols = f32(cam_col) + d_col[:, None] * steps[None, :]
    ir, ic = np.floor(rows).astype(np.intp), np.floor(cols).astype(np.intp)
    inside = ((ir >= 0) & (ir < n) & (ic >= 0) & (ic < n)).ravel()
    flat = np.where(inside, (ir * n + ic).ravel(), 0)                 # (W * K,)
    height = np.where(inside, world.height.reshape(-1)[flat], f32(0))

    tangent = np.tan(np.radians(spec.elevations_deg()))
    tangent = np.clip(tangent, -_LIM * 0.999, _LIM * 0.999)           # (H,), decreasing with v
    skyline = np.maximum.accumulate(((height - f32(cam_h)).reshape(w_px, k_n) / rk), axis=1)
    offset = (np.arange(w_px) * (4 * _LIM))[:, None]
    keys = (np.clip(skyline, -_LIM, _LIM).astype(np.float64) + offset).ravel()
    k_hit = (np.searchsorted(keys, (tangent[None, :] + offset).ravel(), side="left").reshape(w_px, h_px)
             - (np.arange(w_px) * k_n)[:, None]).ravel()              # pixel p = w * H + v; K: no hit
    n_pix = w_px * h_px
    t_pix = np.tile(tangent.astype(f32), w_px)
    w_pix = np.repeat(np.arange(w_px), h_px)

    colour = np.empty((n_pix, 3), dtype=f32)
    what = np.full(n_pix, SKY, dtype=np.uint8)
    depth = np.full(n_pix, np.inf, dtype=f32)

    hit = np.flatnonzero(k_hit < k_n)
    kk = k_hit[hit]
    wk = w_pix[hit] * k_n + kk
    t = t_pix[hit]
    hh = height[wk]
    r_hit = rk[kk]
    r_prev = np.where(kk > 0, rk[np.maximum(kk - 1, 0)], f32(0))
    is_top = f32(cam_h) + r_prev * t >= hh                             # the ray came down onto it

    # Top surfaces, looked up at the exact hit point when it lies on the same surface.
    p_top, wk_t, t_t, hh_t = hit[is_top], wk[is_top], t[is_top], hh[is_top]
    with np.errstate(divide="ignore", invalid="ignore"):
        r_top = np.where(t_t < 0, (f32(cam_h) - hh_t) / -t_t, r_hit[is_top])
    r_top = np.clip(r_top, r_prev[is_top], r_hit[is_top]).astype(f32)
    w_t = w_pix[p_top]
    tir = np.floor(f32(cam_row) + d_row[w_t] * r_top / f32(cell)).astype(np.intp)
    tic = np.floor(f32(cam_col) + d_col[w_t] * r_top / f32(cell)).astype(np.intp)
    t_in = (tir >= 0) & (tir < n) & (tic >= 0) & (tic < n)
    tflat = np.where(t_in, tir * n + tic, 0)
    same = t_in & (world.height.reshape(-1)[tflat] == hh_t)
    top_flat = np.where(same, tflat, flat[wk_t])
    rgb = world.top_rgb.reshape(-1, 3)[top_flat]
    rgb[~inside[wk_t]] = np.asarray(world.outside_rgb, f32)
    colour[p_top] = rgb
    what[p_top] = TOP
    depth[p_top] = r_top

    # Sides: facades with windows, car bodies with glass and wheels, trunks.
    is_side = ~is_top
    p_side, wk_s, t_s, hh_s = hit[is_side], wk[is_side], t[is_side], hh[is_side]
    r_s = r_hit[is_side]
    sflat = flat[wk_s]
    z = np.maximum(f32(cam_h) + r_s * t_s, f32(0))
    kind = world.kind.reshape(-1)[sflat]
    dim = f32(0.82) * (f32(0.8) + f32(0.2) * np.minimum(z / f32(3), f32(1)))  # darker toward the street
    rgb = world.side_rgb.reshape(-1, 3)[sflat] * dim[:, None]
    lot = world.lot.reshape(-1)[sflat]
    b = np.flatnonzero((kind == BUILDING) & (lot >= 0))
    if b.size:
        lb, zb = lot[b], z[b]
        spacing = world.win_spacing[lb]
        wall = (rows.ravel()[wk_s[b]] + cols.ravel()[wk_s[b]]) * f32(cell)  # runs along both wall directions
        floor_m = f32(world.floor_m)
        zf = np.mod(zb, floor_m) / floor_m
        along = np.mod(wall, spacing) / spacing
        first = np.where(world.win_shop[lb], floor_m, f32(0))        # shops take the ground floor
        upper = ((zb > first) & (zf > 0.3) & (zf < 0.78) & (along > 0.2) & (along < 0.75)
                 & (zb < hh_s[b] - 0.6))
        shop = (world.win_shop[lb] & (zb > 0.4) & (zb < 0.8 * floor_m)
                & (np.mod(wall, 2 * spacing) / (2 * spacing) > 0.12))
        win = upper | shop
        reflect = f32(1) + f32(0.6) * np.clip(t_s[b][win], 0, 1)
        rgb[b[win]] = world.win_rgb[lb[win]] * reflect[:, None]
    car_dark = (kind == CAR) & (((z > 1.0) & (z < 1.4)) | (z < 0.35))
    rgb[car_dark] = f32(0.06)
    colour[p_side] = rgb
    what[p_side] = SIDE
    depth[p_side] = r_s

    # Canopies: each canopy sample (w, k) covers the rows whose tangent lies in [lo, hi].
    ct = np.where(inside, world.canopy_top.reshape(-1)[flat], f32(0))
    wk_c = np.flatnonzero(ct > 0)
    if wk_c.size:
        k_c = wk_c % k_n
        cb = world.canopy_bot.reshape(-1)[flat[wk_c]]
        lo, hi = (cb - f32(cam_h)) / rk[k_c], (ct[wk_c] - f32(cam_h)) / rk[k_c]
        asc = tangent[::-1]
        v0 = h_px - np.searchsorted(asc, hi, side="right")
        v1 = h_px - np.searchsorted(asc, lo, side="left")
        # Rows that an earlier solid sample already hit cannot see this canopy: since the skyline
        # only rises, they are the rows at or below the skyline of sample k - 1.
        before = np.where(k_c > 0, skyline.ravel()[np.maximum(wk_c - 1, 0)], -np.inf)
        v1 = np.minimum(v1, h_px - np.searchsorted(asc, before, side="right"))
        length = np.maximum(v1 - v0, 0)
        total = int(length.sum())
        if total:
            k_can = np.full(n_pix, k_n, dtype=np.intp)
            rep = np.repeat(np.arange(length.size), length)
            within = np.arange(total) - np.repeat(np.cumsum(length) - length, length)
            pixel = (wk_c // k_n)[rep] * h_px + v0[rep] + within
            np.minimum.at(k_can, pixel, k_c[rep])
            p_can = np.flatnonzero((k_can < k_n) & (k_can <= k_hit))
            kc = k_can[p_can]
            cflat = flat[w_pix[p_can] * k_n + kc]
            zc = f32(cam_h) + rk[kc] * t_pix[p_can]
            cbot, ctop = world.canopy_bot.reshape(-1)[cflat], world.canopy_top.reshape(-1)[cflat]
            frac = np.clip((zc - cbot) / np.maximum(ctop - cbot, f32(1e-3)), 0, 1)
            leaf = f32(0.45) + f32(0.5) * frac                            # darker underside
            leaf *= f32(1) + f32(0.15) * rng.standard_normal(p_can.size, dtype=f32)
            colour[p_can] = world.canopy_rgb.reshape(-1, 3)[cflat] * leaf[:, None]
            what[p_can] = CANOPY
            depth[p_can] = rk[kc]

    empty = np.flatnonzero(what == SKY)
    far = empty[t_pix[empty] < 0]
    horizon = np.asarray(sky.horizon_rgb, f32)
    what[far] = FAR
    colour[far] = f32(0.5) * (np.asarray(world.outside_rgb, f32) + horizon)
    up = empty[t_pix[empty] >= 0]
    colour[up] = _sky(spec, sky, rng).reshape(-1, 3)[up]
    near = np.flatnonzero(np.isfinite(depth))
    haze = (f32(1) - np.exp(-depth[near] / f32(sky.haze_m)))[:, None]
    colour[near] = colour[near] * (f32(1) - haze) + horizon * haze
    return (np.ascontiguousarray(colour.reshape(w_px, h_px, 3).transpose(1, 0, 2)),
            np.ascontiguousarray(what.reshape(w_px, h_px).T),
            np.ascontiguousarray(depth.reshape(w_px, h_px).T))
