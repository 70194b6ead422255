"""`cbev localize`'s picture: the panorama, then the best aerials with the pose probability drawn over each
(the pose-map figure's style: colour and opacity from the probability relative to the panel's maximum, a
cyan circle and arrow at the expected pose)."""
from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from cbev.localize import Localization
from cbev.report.figures.output import figure_style, new_figure
from cbev.report.figures.pose_maps import CMAP, PRED, _arrow, probability_rgba


def draw_localization(pano: np.ndarray, results: list[Localization], top: int = 3) -> Figure:
    """The panorama above the `top` best aerials (best first), each titled with its probability and pose."""
    shown = results[:top]
    cols = len(shown)
    with figure_style():
        fig = new_figure(2.35 * cols + 0.6, 2.45 + 1.2 * cols / 2 + 0.4)
        grid = fig.add_gridspec(2, cols, height_ratios=[0.5 * cols / 2 + 0.1, 1.0])
        ax = fig.add_subplot(grid[0, :])
        ax.imshow(pano)
        ax.set_axis_off()
        ax.set_title("panorama")
        for i, r in enumerate(shown):
            ax = fig.add_subplot(grid[1, i])
            side = r.image.shape[0]
            step = float(r.hypothesis_px[1] - r.hypothesis_px[0]) if len(r.hypothesis_px) > 1 else side
            lo, hi = r.hypothesis_px[0] - step / 2, r.hypothesis_px[-1] + step / 2
            ax.imshow(r.image, extent=(0, side, side, 0))
            ax.imshow(probability_rgba(r.pose_map), extent=(lo, hi, hi, lo), interpolation="nearest")
            ax.add_patch(Rectangle((lo, lo), hi - lo, hi - lo, fill=False, edgecolor="white", linewidth=1.0))
            row, col = r.camera_px
            _arrow(ax, row, col, r.heading_deg, 0.16 * side, PRED)
            ax.plot([col], [row], marker="o", color=PRED, markersize=5, markeredgecolor="black",
                    markeredgewidth=0.6)
            ax.set_xlim(0, side)
            ax.set_ylim(side, 0)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{r.aerial.path.name[:28]}\np {r.probability:.2f}: {r.lat:.6f}, {r.lon:.6f}, "
                         f"{r.heading_deg:.0f}\u00b0", fontsize=6.5)
        fig.colorbar(ScalarMappable(Normalize(0, 1), colormaps[CMAP]), ax=fig.axes[1:], shrink=0.7, aspect=20,
                     label="probability / panel maximum")
        fig.suptitle("C-BEV localisation: expected pose on the best aerials")
    return fig
