"""Cities made of districts of different street structure, for a pretraining world of many layouts.

A city's districts are the Voronoi cells of seeded points about `size_m` apart; each district takes one
of a few structural styles (`styles.district_style`), whose worlds are generated on the whole raster and
cut together by the district map. Roads end at district borders, as they do where real street grids meet.
"""
from __future__ import annotations

import numpy as np
from scipy import spatial

from cbev.data.synthetic.world import Cars, World


def district_map(n: int, cell_m: float, size_m: float, n_styles: int, rng: np.random.Generator) -> np.ndarray:
    """(n, n) int array: the style index of each cell's district (Voronoi cells of jittered grid points)."""
    per_side = max(1, int(round(n * cell_m / size_m)))
    step = n / per_side
    g = (np.arange(per_side) + 0.5) * step
    pr, pc = np.meshgrid(g, g, indexing="ij")
    points = np.stack([pr.ravel(), pc.ravel()], axis=1) + rng.uniform(-0.35, 0.35, (per_side ** 2, 2)) * step
    # Every style gets districts: a shuffled cycle over the styles.
    owner_of_point = rng.permutation(np.arange(points.shape[0]) % n_styles)
    centres = np.arange(n, dtype=np.float32) + 0.5
    rr, cc = np.meshgrid(centres, centres, indexing="ij")
    _, nearest = spatial.cKDTree(points).query(np.stack([rr.ravel(), cc.ravel()], axis=1))
    return owner_of_point[nearest].reshape(n, n).astype(np.int32)


def composite(worlds: list[World], owner: np.ndarray) -> World:
    """One world whose cell (i, j) is that of worlds[owner[i, j]] (lots and parking slots renumbered)."""
    first = worlds[0]
    pick = [owner == k for k in range(len(worlds))]

    def cut(field: str) -> np.ndarray:
        out = getattr(first, field).copy()
        for k, w in enumerate(worlds[1:], start=1):
            out[pick[k]] = getattr(w, field)[pick[k]]
        return out

    lot = np.full(owner.shape, -1, dtype=np.int32)
    lot_offset, cars, slot_offset = 0, [], 0
    for k, w in enumerate(worlds):
        mine = pick[k] & (w.lot >= 0)
        lot[mine] = w.lot[mine] + lot_offset
        lot_offset += w.win_spacing.size
        if w.cars is not None:
            keep = pick[k].reshape(-1)[w.cars.cell]
            c = w.cars
            cars.append(Cars(cell=c.cell[keep], slot=c.slot[keep] + slot_offset, height=c.height[keep],
                             glass=c.glass[keep], present=c.present, rgb=c.rgb))
            slot_offset += c.present.shape[0]
    merged = None
    if cars:
        merged = Cars(*(np.concatenate([getattr(c, f) for c in cars])
                        for f in ("cell", "slot", "height", "glass", "present", "rgb")))
    return World(style="+".join(w.style for w in worlds), cell_m=first.cell_m, kind=cut("kind"),
                 height=cut("height"), top_rgb=cut("top_rgb"), side_rgb=cut("side_rgb"), lot=lot,
                 win_spacing=np.concatenate([w.win_spacing for w in worlds]),
                 win_rgb=np.concatenate([w.win_rgb for w in worlds]),
                 win_shop=np.concatenate([w.win_shop for w in worlds]), floor_m=first.floor_m,
                 canopy_bot=cut("canopy_bot"), canopy_top=cut("canopy_top"), canopy_rgb=cut("canopy_rgb"),
                 outside_rgb=first.outside_rgb, cars=merged)
