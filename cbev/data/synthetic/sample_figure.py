"""A figure of sample (aerial, panorama) pairs of a dataset, the camera marked on each aerial.

Works for any dataset the loaders read (synthetic or real): the aerial is the query's positive,
the red dot is the labelled camera pixel, the arrow points north (the panorama's centre column),
and the panorama's columns are labelled with their azimuths.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from cbev.data.index import DatasetIndex
from cbev.data.registry import recognise
from cbev.errors import DataError
from cbev.io import atomic_path


def load_any(root: str | Path) -> DatasetIndex:
    """Index of the dataset under `root`, its format recognised from its marker files (VIGOR: the
    corrected labels where the copy has them)."""
    root = Path(root)
    found = recognise(root)
    return found.load(root, {"labels": "corrected" if (root / "splits__corrected").is_dir() else "original"})


def write_sample_figure(source: DatasetIndex | str | Path, out_png: str | Path, n: int = 4,
                        seed: int = 0) -> Path:
    """Draw `n` seeded random pairs of a dataset (an index or a dataset root) into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    index = source if isinstance(source, DatasetIndex) else load_any(source)
    q, r = index.queries, index.references
    if len(q) == 0:
        raise DataError("the dataset has no panoramas", path=index.root)
    rows = np.sort(np.random.default_rng(seed).choice(len(q), size=min(n, len(q)), replace=False))
    pano0 = Image.open(index.root / q["path"].iloc[rows[0]])
    aspect = pano0.width / pano0.height
    fig, axes = plt.subplots(len(rows), 2, figsize=(2.4 + 2.4 * aspect, 2.5 * len(rows)), squeeze=False,
                             gridspec_kw={"width_ratios": [1.0, aspect]})
    for ax_row, i in zip(axes, rows):
        query = q.iloc[i]
        ref = r.iloc[int(query["pos"])]
        aerial = Image.open(index.root / ref["path"]).convert("RGB")
        pano = Image.open(index.root / query["path"]).convert("RGB")
        scale = aerial.width / float(ref["native_px"])
        cy, cx = float(query["cam_row"]) * scale, float(query["cam_col"]) * scale
        ax = ax_row[0]
        ax.imshow(aerial, extent=(0, aerial.width, aerial.height, 0))
        ax.plot([cx], [cy], "o", color="red", markersize=5, markeredgecolor="white")
        ax.annotate("", xy=(cx, cy - 0.15 * aerial.height), xytext=(cx, cy),
                    arrowprops={"arrowstyle": "->", "color": "red", "lw": 1.5})
        ax.set_title(f"{ref['city'] or index.name}: {float(ref['side_m']):.1f} m", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        ax = ax_row[1]
        ax.imshow(pano)
        ticks = np.array([-180, -90, 0, 90, 180])
        ax.set_xticks((ticks / 360.0 + 0.5) * pano.width - 0.5, ["S", "W", "N", "E", "S"], fontsize=7)
        ax.set_yticks([])
        name = str(query["name"])
        ax.set_title(name if len(name) <= 60 else name[:57] + "...", fontsize=7)
    fig.tight_layout()
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return out_png
