"""A seeded 2.5D city: height field, top and facade colours, tree canopies and parked cars.

The world is a square raster of n x n cells of `cell_m` metres, north up (rows run south, columns
east), cell (i, j) covering [i, i + 1) x [j, j + 1) in continuous cell coordinates. It holds
- a solid height field (ground 0, buildings, tree trunks; cars are added per view, see `view`),
- the albedo of each solid top surface (roads, sidewalks, lawns, roofs) and of its sides (facades),
- floating tree canopies (an ellipsoid per tree between a bottom and a top height, so a camera at
  street level sees under them while an aerial sees them hiding the road),
- per-lot facade attributes (window spacing and colour) that the panorama renderer draws windows from.
Cars are parking slots along the kerbs whose occupancy and colour are drawn separately for the
aerial and the ground view (they were taken at different times), half of them shared.
Everything is generated with whole-array numpy operations; Python loops run over roads and noise
octaves only.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from cbev.data.synthetic.styles import Style, car_palette

GROUND, ROAD, SIDEWALK, BUILDING, PAVED, TRUNK, CAR = range(7)
KIND_NAMES = ("ground", "road", "sidewalk", "building", "paved", "trunk", "car")
STREET_KINDS = (ROAD, SIDEWALK)  # where a street-view camera may stand
LOTS_MAX = 8                     # lots per block side
MIN_CANOPY_BOTTOM_M = 3.2        # above any camera (2.5 m): cameras are never inside a canopy
TRUNK_RGB = (0.22, 0.16, 0.11)


@dataclass(frozen=True)
class Cars:
    """Parking slots rasterised once; `present` / `rgb` say which car stands there in each view."""

    cell: np.ndarray      # (M,) flat cell index of each car cell
    slot: np.ndarray      # (M,) slot of each car cell
    height: np.ndarray    # (M,) metres
    glass: np.ndarray     # (M,) bool: windscreen seen from above
    present: np.ndarray   # (S, 2) bool: slot occupied in the (aerial, ground) view
    rgb: np.ndarray       # (S, 2, 3) body colour per view


@dataclass(frozen=True)
class World:
    """One city raster (see the module docstring); arrays are (n, n) or (n, n, 3) float32."""

    style: str
    cell_m: float
    kind: np.ndarray          # uint8 kinds (GROUND ... CAR)
    height: np.ndarray        # solid top height, metres
    top_rgb: np.ndarray       # albedo of the solid top surface
    side_rgb: np.ndarray      # albedo of the solid's sides (facades, trunks, cars)
    lot: np.ndarray           # int32 lot of a building cell, -1 elsewhere
    win_spacing: np.ndarray   # (n_lots,) window spacing along a facade, metres (0: no windows)
    win_rgb: np.ndarray       # (n_lots, 3)
    win_shop: np.ndarray      # (n_lots,) bool: shop windows on the ground floor
    floor_m: float            # storey height
    canopy_bot: np.ndarray    # canopy bottom height (0 where no canopy)
    canopy_top: np.ndarray    # canopy top height (0 where no canopy)
    canopy_rgb: np.ndarray
    outside_rgb: tuple[float, float, float]  # ground colour beyond the raster
    cars: Cars | None = None

    @property
    def n(self) -> int:
        return self.kind.shape[0]

    def view(self, which: str) -> "World":
        """The world with the cars of the 'aerial' or the 'ground' view standing in it."""
        if self.cars is None:
            return self
        v = {"aerial": 0, "ground": 1}[which]
        c = self.cars
        keep = c.present[c.slot, v]
        cell, slot, h, glass = c.cell[keep], c.slot[keep], c.height[keep], c.glass[keep]
        kind, height = self.kind.copy(), self.height.copy()
        top, side = self.top_rgb.copy(), self.side_rgb.copy()
        rgb = c.rgb[slot, v]
        kind.flat[cell] = CAR
        height.flat[cell] = h
        top.reshape(-1, 3)[cell] = np.where(glass[:, None], np.float32(0.06), rgb)
        side.reshape(-1, 3)[cell] = rgb
        return replace(self, kind=kind, height=height, top_rgb=top, side_rgb=side, cars=None)


def fbm(rng: np.random.Generator, n: int, cell_m: float, scales_m: tuple[float, ...],
        amps: tuple[float, ...]) -> np.ndarray:
    """Sum of bilinearly upsampled white-noise grids (one per scale): smooth texture, about N(0, sum a^2)."""
    out = np.zeros((n, n), dtype=np.float32)
    for scale, amp in zip(scales_m, amps):
        factor = max(scale / cell_m, 1.0)
        g = int(np.ceil(n / factor)) + 2
        coarse = rng.standard_normal((g, g)).astype(np.float32)
        out += amp * ndimage.zoom(coarse, factor, order=1, prefilter=False)[:n, :n]
    return out


def _road_lines(rng: np.random.Generator, extent: float, road_m: tuple[float, float],
                block_m: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Road start positions, road widths and the block lengths after them, covering [-extent, extent]."""
    starts, widths, blocks = [], [], []
    pos = -extent - rng.uniform(0.0, road_m[1] + block_m[1])
    while pos < extent:
        w, b = rng.uniform(*road_m), rng.uniform(*block_m)
        starts.append(pos)
        widths.append(w)
        blocks.append(b)
        pos += w + b
    return (np.array(starts, dtype=np.float32), np.array(widths, dtype=np.float32),
            np.array(blocks, dtype=np.float32))


def _locate(starts: np.ndarray, widths: np.ndarray,
            coord: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(line index, offset from the road start, on-road mask) of each coordinate."""
    k = np.clip(np.searchsorted(starts, coord, side="right") - 1, 0, len(starts) - 1)
    local = coord - starts[k]
    return k, local, local < widths[k]


def _palette_pick(rng: np.random.Generator, palette: tuple, count: int, jitter: float) -> np.ndarray:
    pal = np.asarray(palette, dtype=np.float32)
    rgb = pal[rng.integers(0, len(pal), count)]
    return np.clip(rgb * rng.uniform(1 - jitter, 1 + jitter, (count, 3)).astype(np.float32), 0.02, 0.98)


def _disc_stencil(radius_cells: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-radius_cells, radius_cells + 1)
    dr, dc = np.meshgrid(r, r, indexing="ij")
    return dr.ravel(), dc.ravel()


def generate_world(style: Style, n: int, cell_m: float, seed: int | tuple[int, ...]) -> World:
    """Generate an n x n cell city of `style` (metres per cell `cell_m`) from `seed`."""
    rng = np.random.default_rng(seed)
    half = n * cell_m / 2
    centre = (np.arange(n, dtype=np.float32) + 0.5) * np.float32(cell_m) - np.float32(half)
    y, x = np.meshgrid(centre, centre, indexing="ij")  # y south, x east (metres from the centre)
    th = np.radians(style.grid_angle_deg)
    # v runs along the avenues (azimuth theta), u across them; u-roads are lines of constant u.
    u = (x * np.cos(th) + y * np.sin(th)).astype(np.float32)
    v = (x * np.sin(th) - y * np.cos(th)).astype(np.float32)
    extent = n * cell_m * 0.75
    su, wu, bu = _road_lines(rng, extent, style.road_m, style.block_u_m)
    sv, wv, bv = _road_lines(rng, extent, style.road_m, style.block_v_m)
    ku, loc_u, road_u = _locate(su, wu, u)
    kv, loc_v, road_v = _locate(sv, wv, v)
    lu, lv = loc_u - wu[ku], loc_v - wv[kv]          # position inside the block
    blen_u, blen_v = bu[ku], bv[kv]
    sw = np.float32(style.sidewalk_m)
    road = road_u | road_v
    sidewalk = ~road & ((lu < sw) | (lu >= blen_u - sw) | (lv < sw) | (lv >= blen_v - sw))
    iu, iv = lu - sw, lv - sw                         # position inside the block's lot area
    span_u, span_v = blen_u - 2 * sw, blen_v - 2 * sw
    alley = np.zeros_like(road)
    if style.alley_m > 0:
        alley = ~road & ~sidewalk & (np.abs(iu - span_u / 2) < style.alley_m / 2)

    # Lots: each block's lot area is cut into n_lu x n_lv equal lots (2 across when there is an alley).
    n_ku, n_kv = len(su), len(sv)
    lot_u = rng.uniform(*style.lot_m, (n_ku, n_kv)).astype(np.float32)
    lot_v = rng.uniform(*style.lot_m, (n_ku, n_kv)).astype(np.float32)
    n_lu = np.clip(np.round((bu[:, None] - 2 * sw) / lot_u), 1, LOTS_MAX).astype(np.int32)
    n_lv = np.clip(np.round((bv[None, :] - 2 * sw) / lot_v), 1, LOTS_MAX).astype(np.int32)
    if style.alley_m > 0:
        n_lu[:] = 2
    cells_nlu, cells_nlv = n_lu[ku, kv], n_lv[ku, kv]
    len_u, len_v = span_u / cells_nlu, span_v / cells_nlv
    ju = np.clip(np.floor(iu / len_u), 0, cells_nlu - 1).astype(np.int32)
    jv = np.clip(np.floor(iv / len_v), 0, cells_nlv - 1).astype(np.int32)
    lx, ly = iu - ju * len_u, iv - jv * len_v        # position inside the lot
    lot_id = ((ku * n_kv + kv) * LOTS_MAX + ju) * LOTS_MAX + jv
    n_lots = n_ku * n_kv * LOTS_MAX * LOTS_MAX

    # Per-lot attributes, drawn for every possible lot in one fixed order.
    is_open = rng.random(n_lots) < style.open_lot_frac
    open_paved = rng.random(n_lots) < 0.4
    margins = rng.uniform(*style.setback_m, (4, n_lots)).astype(np.float32)
    if style.alley_m > 0:  # buildings front the street and leave a back yard to the alley
        margins[1] = margins[1] + 4.0
    h1 = np.clip(style.height_median_m * np.exp(style.height_sigma * rng.standard_normal(n_lots)),
                 *style.height_range_m).astype(np.float32)
    tower = rng.random(n_lots) < style.tower_frac
    split_axis = rng.random(n_lots) < 0.5
    split_at = rng.uniform(0.3, 0.7, n_lots).astype(np.float32)
    h2 = np.clip(h1 * rng.uniform(0.45, 1.8, n_lots), *style.height_range_m).astype(np.float32)
    pitched = ~tower & (rng.random(n_lots) < style.pitched_frac)
    slope = rng.uniform(0.45, 0.8, n_lots).astype(np.float32)
    box = ~pitched & (rng.random(n_lots) < style.rooftop_frac)
    box_size = rng.uniform(2.0, 5.0, n_lots).astype(np.float32)
    box_h = rng.uniform(1.5, 3.5, n_lots).astype(np.float32)
    box_pos = rng.random((2, n_lots)).astype(np.float32)
    roof_rgb = _palette_pick(rng, style.roof_palette, n_lots, 0.12)
    facade_rgb = _palette_pick(rng, style.facade_palette, n_lots, 0.12)  # independent of the roof
    win_spacing = rng.uniform(*style.window_spacing_m, n_lots).astype(np.float32)
    win_rgb = np.clip(np.asarray(style.window_rgb, np.float32) * rng.uniform(0.6, 1.6, (n_lots, 1)),
                      0, 1).astype(np.float32)
    yard_grass = rng.random(n_lots) < style.yard_grass_frac
    win_shop = rng.random(n_lots) < style.shop_frac

    # Lot geometry on the lot cells only (about half the raster), as flat arrays.
    lot_area = ~road & ~sidewalk & ~alley
    sel = np.flatnonzero(lot_area)
    lid = lot_id.reshape(-1)[sel]
    lx_s, ly_s = lx.reshape(-1)[sel], ly.reshape(-1)[sel]
    len_us, len_vs = len_u.reshape(-1)[sel], len_v.reshape(-1)[sel]
    m0, m1, m2, m3 = margins[:, lid]
    foot_u, foot_v = len_us - m0 - m1, len_vs - m2 - m3
    fx, fy = (lx_s - m0) / np.maximum(foot_u, 1e-3), (ly_s - m2) / np.maximum(foot_v, 1e-3)
    inb = (~is_open[lid] & (foot_u >= 3.0) & (foot_v >= 3.0) & (fx >= 0) & (fx < 1) & (fy >= 0) & (fy < 1))
    bcell, lid_b = sel[inb], lid[inb]
    fx, fy, foot_u, foot_v = fx[inb], fy[inb], foot_u[inb], foot_v[inb]
    lx_b, ly_b, m0, m1, m2, m3 = lx_s[inb], ly_s[inb], m0[inb], m1[inb], m2[inb], m3[inb]
    len_ub, len_vb = len_us[inb], len_vs[inb]

    # Heights: a second wing for towers, a ridge across the short side for pitched roofs,
    # a parapet and sometimes a rooftop box for flat roofs.
    second = tower[lid_b] & (np.where(split_axis[lid_b], fx, fy) > split_at[lid_b])
    h = np.where(second, h2[lid_b], h1[lid_b])
    across = np.where(foot_u >= foot_v, fy, fx)
    rise = np.minimum(slope[lid_b] * np.minimum(foot_u, foot_v) / 2, 4.5) * (1 - np.abs(2 * across - 1))
    is_pitched = pitched[lid_b]
    h = h + np.where(is_pitched, rise, 0)
    edge = np.minimum(np.minimum(lx_b - m0, len_ub - m1 - lx_b), np.minimum(ly_b - m2, len_vb - m3 - ly_b))
    parapet = ~is_pitched & (edge < 0.6)
    h = h + np.where(parapet, 0.6, 0)
    bs = box_size[lid_b]
    bx0 = m0 + 1.0 + box_pos[0][lid_b] * np.maximum(foot_u - bs - 2.0, 0)
    by0 = m2 + 1.0 + box_pos[1][lid_b] * np.maximum(foot_v - bs - 2.0, 0)
    on_box = (box[lid_b] & (foot_u > bs + 2) & (foot_v > bs + 2) & (lx_b >= bx0) & (lx_b < bx0 + bs)
              & (ly_b >= by0) & (ly_b < by0 + bs))
    h = h + np.where(on_box, box_h[lid_b], 0)

    kind = np.full(n * n, GROUND, dtype=np.uint8)
    open_s = ~inb
    paved_s = np.where(is_open[lid[open_s]], open_paved[lid[open_s]], ~yard_grass[lid[open_s]])
    kind[sel[open_s][paved_s]] = PAVED
    kind[(road | alley).reshape(-1)] = ROAD
    kind[sidewalk.reshape(-1)] = SIDEWALK
    kind[bcell] = BUILDING
    height = np.zeros(n * n, dtype=np.float32)
    height[bcell] = h
    kind, height = kind.reshape(n, n), height.reshape(n, n)

    # Colours of the top surfaces, with texture.
    tex = fbm(rng, n, cell_m, (30.0, 8.0, 2.0), (0.10, 0.07, 0.05))
    fine = (rng.standard_normal((n, n)) * 0.04).astype(np.float32)
    grass_tex = fbm(rng, n, cell_m, (20.0, 5.0), (0.18, 0.10))
    table = np.zeros((7, 3), dtype=np.float32)
    table[[GROUND, ROAD, SIDEWALK, PAVED]] = [style.grass_rgb, style.road_rgb, style.sidewalk_rgb,
                                              style.paved_rgb]
    grass = kind == GROUND
    shade = np.where(grass, 1 + grass_tex + fine, 1 + tex + fine).reshape(-1)
    top = table[kind.reshape(-1)] * shade[:, None]
    soil = (grass & (grass_tex > 0.28)).reshape(-1)   # worn patches of soil in lawns
    top[soil] = (0.36, 0.30, 0.22)
    al = np.flatnonzero(alley)
    top[al] = np.asarray(style.sidewalk_rgb, np.float32) * 0.8 * shade[al, None]
    roof = roof_rgb[lid_b] * np.where(parapet, 1.15, 1.0)[:, None]
    roof = np.where(on_box[:, None], np.clip(roof_rgb[lid_b] * 1.3 + 0.05, 0, 1), roof)
    top[bcell] = roof * shade[bcell, None]
    top = top.reshape(n, n, 3)

    # Road markings: dashed centre lines and zebra crossings next to intersections.
    mark = np.zeros((n, n), dtype=np.float32)
    only_u, only_v = road_u & ~road_v, road_v & ~road_u
    half_cell = cell_m / 2
    if style.centre_line:
        for only, local, w, along in ((only_u, loc_u, wu[ku], v), (only_v, loc_v, wv[kv], u)):
            cover = np.clip((0.12 + half_cell - np.abs(local - w / 2)) / cell_m, 0, 1)
            dashed = np.mod(along, 9.0) < 4.5
            mark = np.maximum(mark, np.where(only & (w >= 9.0) & dashed, cover, 0))
    top += mark[..., None] * (np.asarray(style.marking_rgb, np.float32) - top)
    zebra = np.zeros((n, n), dtype=bool)
    for only, local, other, other_len in ((only_u, loc_u, lv, blen_v), (only_v, loc_v, lu, blen_u)):
        near = ((other > 0.5) & (other < 3.5)) | ((other > other_len - 3.5) & (other < other_len - 0.5))
        zebra |= only & near & (np.mod(local, 1.2) < 0.6)
    top[zebra] = np.float32(0.9) * (1 + tex[zebra, None] * np.float32(0.3))

    side = top.copy()
    side.reshape(-1, 3)[bcell] = facade_rgb[lid_b]
    lot = np.full(n * n, -1, dtype=np.int32)
    lot[bcell] = lid_b
    lot = lot.reshape(n, n)

    world = World(style=style.name, cell_m=float(cell_m), kind=kind, height=height,
                  top_rgb=np.clip(top, 0, 1), side_rgb=side, lot=lot,
                  win_spacing=win_spacing, win_rgb=win_rgb, win_shop=win_shop, floor_m=float(style.floor_m),
                  canopy_bot=np.zeros((n, n), np.float32), canopy_top=np.zeros((n, n), np.float32),
                  canopy_rgb=np.zeros((n, n, 3), np.float32), outside_rgb=tuple(style.grass_rgb))
    geom = dict(th=th, extent=extent, su=su, wu=wu, sv=sv, wv=wv)
    world = _add_trees(world, style, rng, geom)
    return replace(world, cars=_car_slots(world, style, rng, geom))


def _uv_to_cells(u: np.ndarray, v: np.ndarray, th: float, n: int,
                 cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) continuous cell coordinates of grid coordinates (u, v)."""
    x = u * np.cos(th) + v * np.sin(th)
    y = u * np.sin(th) - v * np.cos(th)
    return y / cell_m + n / 2, x / cell_m + n / 2


def _street_points(rng: np.random.Generator, geom: dict, kerb_offset: float, spacing: float,
                   jitter: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points along both kerbs of every road, every `spacing` metres (jittered).

    `kerb_offset` > 0 lies inside the carriageway, < 0 in the sidewalk. Returns (u, v, on_u_road):
    on_u_road marks points beside a u-road (a road of constant u, running along v).
    """
    out_u, out_v, on_u_road = [], [], []
    e = geom["extent"]
    for starts, widths, is_u in ((geom["su"], geom["wu"], True), (geom["sv"], geom["wv"], False)):
        cross = np.concatenate([starts + kerb_offset, starts + widths - kerb_offset])
        pos = np.arange(-e, e, spacing, dtype=np.float32)
        cc, pp = np.meshgrid(cross, pos, indexing="ij")
        pp = pp + rng.uniform(-jitter, jitter, pp.shape).astype(np.float32)
        pp += np.float32(rng.uniform(0, spacing))
        out_u.append((cc if is_u else pp).ravel())
        out_v.append((pp if is_u else cc).ravel())
        on_u_road.append(np.full(cc.size, is_u))
    return np.concatenate(out_u), np.concatenate(out_v), np.concatenate(on_u_road)


def _add_trees(world: World, style: Style, rng: np.random.Generator, geom: dict) -> World:
    n, cell = world.n, world.cell_m
    # Street trees stand in the sidewalk, 40 % of its width from the kerb, so canopies overhang the road.
    su, sv, _ = _street_points(rng, geom, -0.4 * style.sidewalk_m, style.street_tree_spacing_m, 1.0)
    r_st, c_st = _uv_to_cells(su, sv, geom["th"], n, cell)
    keep = rng.random(r_st.size) < style.street_tree_prob
    r_st, c_st = r_st[keep], c_st[keep]
    area = (n * cell) ** 2
    count = rng.poisson(style.park_tree_per_100m2 * area / 100.0)
    r_pk, c_pk = rng.uniform(0, n, count), rng.uniform(0, n, count)
    rows = np.concatenate([r_st, r_pk])
    cols = np.concatenate([c_st, c_pk])
    inside = (rows >= 1) & (rows < n - 1) & (cols >= 1) & (cols < n - 1)
    rows, cols = rows[inside], cols[inside]
    street = np.arange(rows.size) < int(np.count_nonzero(inside[:r_st.size]))
    ir, ic = rows.astype(np.int64), cols.astype(np.int64)
    k = world.kind[ir, ic]
    ok = np.where(street, k == SIDEWALK, k == GROUND)
    clear = 1.5 / cell  # park trees keep their trunk 1.5 m from any building
    for dr, dc in ((clear, 0), (-clear, 0), (0, clear), (0, -clear)):
        rr = np.clip((rows + dr).astype(np.int64), 0, n - 1)
        cc = np.clip((cols + dc).astype(np.int64), 0, n - 1)
        ok &= world.kind[rr, cc] != BUILDING
    rows, cols = rows[ok], cols[ok]
    t = rows.size
    if t == 0:
        return world
    radius = rng.uniform(*style.canopy_radius_m, t).astype(np.float32)
    top_h = rng.uniform(*style.canopy_top_m, t).astype(np.float32)
    bot_h = np.maximum(MIN_CANOPY_BOTTOM_M, top_h * rng.uniform(0.3, 0.5, t)).astype(np.float32)
    top_h = np.maximum(top_h, bot_h + 2.0)
    green = np.stack([rng.uniform(0.10, 0.20, t), rng.uniform(0.22, 0.34, t), rng.uniform(0.06, 0.12, t)],
                     axis=1).astype(np.float32)
    lobes, phase = rng.integers(3, 7, t), rng.uniform(0, 2 * np.pi, t)

    s = int(np.ceil(style.canopy_radius_m[1] * 1.15 / cell)) + 1
    dr, dc = _disc_stencil(s)
    disc = dr * dr + dc * dc <= s * s
    dr, dc = dr[disc], dc[disc]
    rows32, cols32 = rows.astype(np.float32), cols.astype(np.float32)
    cr = np.floor(rows32).astype(np.int32)[:, None] + dr[None, :].astype(np.int32)
    cc = np.floor(cols32).astype(np.int32)[:, None] + dc[None, :].astype(np.int32)
    dy = (cr + np.float32(0.5) - rows32[:, None]) * np.float32(cell)
    dx = (cc + np.float32(0.5) - cols32[:, None]) * np.float32(cell)
    d = np.hypot(dx, dy)
    lobe = np.sin(lobes[:, None] * np.arctan2(dy, dx) + phase[:, None])     # irregular crowns
    r_eff = radius[:, None] * (1 + np.float32(0.15) * lobe)
    inside = (d < r_eff) & (cr >= 0) & (cr < n) & (cc >= 0) & (cc < n)
    tree = np.broadcast_to(np.arange(t, dtype=np.int32)[:, None], d.shape)[inside]
    # An ellipsoid per tree; its rim keeps a quarter of the full thickness (no paper-thin slivers).
    shape = np.maximum(np.sqrt(np.clip(1 - (d[inside] / r_eff[inside]) ** 2, 0, 1)), 0.25)
    cells = cr[inside].astype(np.int64) * n + cc[inside]
    mid = (top_h + bot_h)[tree] / 2
    ctop = (mid + (top_h[tree] - mid) * shape).astype(np.float32)  # the dtype of the raster compared with
    cbot = (mid - (mid - bot_h[tree]) * shape).astype(np.float32)
    # Per cell, the tallest canopy wins (its bottom and colour with it).
    canopy_top = world.canopy_top.copy().reshape(-1)
    np.maximum.at(canopy_top, cells, ctop)
    win = ctop >= canopy_top[cells]
    canopy_bot = world.canopy_bot.copy().reshape(-1)
    canopy_rgb = world.canopy_rgb.copy().reshape(-1, 3)
    canopy_bot[cells[win]] = cbot[win]
    leaf = 1 + 0.25 * shape[win] + 0.12 * rng.standard_normal(int(win.sum())).astype(np.float32)
    canopy_rgb[cells[win]] = np.clip(green[tree[win]] * leaf[:, None], 0, 1)
    canopy_top, canopy_bot = canopy_top.reshape(n, n), canopy_bot.reshape(n, n)
    canopy_rgb = canopy_rgb.reshape(n, n, 3)

    kind, height = world.kind.copy(), world.height.copy()
    side, top = world.side_rgb.copy(), world.top_rgb.copy()
    tr, tc = rows.astype(np.int64), cols.astype(np.int64)
    kind[tr, tc] = TRUNK
    height[tr, tc] = bot_h
    side[tr, tc] = TRUNK_RGB
    top[tr, tc] = TRUNK_RGB
    return replace(world, kind=kind, height=height, side_rgb=side, top_rgb=top, canopy_top=canopy_top,
                   canopy_bot=canopy_bot, canopy_rgb=canopy_rgb)


def _on_roads(starts: np.ndarray, widths: np.ndarray, coord: np.ndarray) -> np.ndarray:
    return _locate(starts, widths, coord.astype(np.float32))[2]


def _car_slots(world: World, style: Style, rng: np.random.Generator, geom: dict) -> Cars:
    """Parking slots 1.2 m from the kerb; a slot is kept only clear of intersections and crossings."""
    n, cell = world.n, world.cell_m
    su_, sv_, along_v = _street_points(rng, geom, 1.2, 6.2, 0.4)
    # along_v: the slot lies on a u-road and the car points along v (and vice versa).
    ok = np.ones(su_.size, dtype=bool)
    for step in (-3.8, 0.0, 3.8):
        pu = su_ + np.where(along_v, 0.0, step)
        pv = sv_ + np.where(along_v, step, 0.0)
        on_u, on_v = _on_roads(geom["su"], geom["wu"], pu), _on_roads(geom["sv"], geom["wv"], pv)
        ok &= np.where(along_v, on_u & ~on_v, on_v & ~on_u)
    wide = np.where(along_v, geom["wu"][_locate(geom["su"], geom["wu"], su_)[0]],
                    geom["wv"][_locate(geom["sv"], geom["wv"], sv_)[0]]) >= 8.0
    ok &= wide
    rows, cols = _uv_to_cells(su_, sv_, geom["th"], n, cell)
    ok &= (rows >= 4) & (rows < n - 4) & (cols >= 4) & (cols < n - 4)
    rows, cols, along_v = rows[ok], cols[ok], along_v[ok]
    s_count = rows.size
    th = geom["th"]
    # Car axis in (x east, y south): along v is (sin th, -cos th), along u is (cos th, sin th).
    ax = np.where(along_v, np.sin(th), np.cos(th)).astype(np.float32)
    ay = np.where(along_v, -np.cos(th), np.sin(th)).astype(np.float32)
    pal = car_palette()
    present_a = rng.random(s_count) < style.car_prob
    same = rng.random(s_count) < 0.5
    present_g = np.where(same, present_a, rng.random(s_count) < style.car_prob)
    rgb_a = pal[rng.integers(0, len(pal), s_count)]
    rgb_g = np.where(same[:, None], rgb_a, pal[rng.integers(0, len(pal), s_count)])
    s = int(np.ceil(2.4 / cell)) + 1
    dr, dc = _disc_stencil(s)
    cr = np.floor(rows)[:, None].astype(np.int64) + dr[None, :]
    cc = np.floor(cols)[:, None].astype(np.int64) + dc[None, :]
    dy = (cr + 0.5 - rows[:, None]) * cell
    dx = (cc + 0.5 - cols[:, None]) * cell
    along = dx * ax[:, None] + dy * ay[:, None]
    across = -dx * ay[:, None] + dy * ax[:, None]
    inside = (np.abs(along) < 2.2) & (np.abs(across) < 0.9) & (cr >= 0) & (cr < n) & (cc >= 0) & (cc < n)
    kind_here = world.kind[np.clip(cr, 0, n - 1), np.clip(cc, 0, n - 1)]
    inside &= kind_here == ROAD
    h = np.where(np.abs(along) < 1.0, 1.45, 1.0).astype(np.float32)
    glass = (np.abs(along) >= 0.9) & (np.abs(along) < 1.3)
    slot = np.broadcast_to(np.arange(s_count)[:, None], inside.shape)
    return Cars(cell=(cr * n + cc)[inside], slot=slot[inside], height=h[inside], glass=glass[inside],
                present=np.stack([present_a, present_g], axis=1),
                rgb=np.stack([rgb_a, rgb_g], axis=1).astype(np.float32))
