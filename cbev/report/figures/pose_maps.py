"""Fig. 6: C-BEV's probability over camera positions in the search region of matching VIGOR pairs.

Each panel is a query's positive aerial as the stage-2 model sees it, with the probability of each
translation hypothesis (softmax over the score volume, summed over rotations) drawn over the
hypothesis grid: colour and opacity grow with the probability relative to the panel's maximum. The
white square bounds the hypothesis grid (the search region the model scores). A red cross with an
arrow marks the true camera and heading, a cyan circle with an arrow the expected pose.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from cbev.data.dataset import PreparedData
from cbev.report.figures.inference import PoseExamples, pose_examples
from cbev.report.figures.output import figure_style, new_figure

CMAP = "inferno"
TRUE, PRED = "#e8141c", "#22d3ee"


def probability_rgba(p: np.ndarray) -> np.ndarray:
    """(n_t, n_t) probabilities -> RGBA overlay: colour and opacity from p / max p."""
    rel = p / max(float(p.max()), 1e-300)
    rgba = colormaps[CMAP](rel)
    rgba[..., 3] = 0.85 * np.sqrt(rel)  # faint hypotheses stay see-through
    return rgba


def _arrow(ax, row: float, col: float, heading: float, length: float, colour: str) -> None:
    # Heading clockwise from north; image rows run south.
    t = np.deg2rad(heading)
    ax.annotate("", xy=(col + length * np.sin(t), row - length * np.cos(t)), xytext=(col, row),
                arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 1.6, "mutation_scale": 9,
                            "shrinkA": 0, "shrinkB": 0})


def draw_pose_maps(data: PreparedData, ex: PoseExamples, orientation: str, cols: int = 3) -> Figure:
    aerial = data.arrays["aerial_stage2"]
    n = len(ex.rows)
    cols = min(cols, n)
    rows = -(-n // cols)
    side = aerial.shape[1]
    half = ex.stride / 2.0
    lo, hi = ex.hypothesis_px[0] - half, ex.hypothesis_px[-1] + half
    unknown = orientation == "unknown" and ex.n_theta > 1
    with figure_style():
        fig = new_figure(2.35 * cols + 0.6, 2.45 * rows + 0.7)
        axes = fig.subplots(rows, cols, squeeze=False)
        for i, ax in enumerate(axes.flat):
            ax.set_xticks([])
            ax.set_yticks([])
            if i >= n:
                ax.set_axis_off()
                continue
            q = data.queries.iloc[int(ex.rows[i])]
            ref = data.references.iloc[int(ex.positives[i])]
            ax.imshow(np.asarray(aerial[int(ex.positives[i])]), extent=(0, side, side, 0))
            ax.imshow(probability_rgba(ex.probability[i]), extent=(lo, hi, hi, lo), interpolation="nearest")
            ax.add_patch(Rectangle((lo, lo), hi - lo, hi - lo, fill=False, edgecolor="white", linewidth=1.0))
            true_r, true_c = float(q["cam_row_stage2"]), float(q["cam_col_stage2"])
            pred_r = (float(ex.pose.row[i]) + 0.5) * ex.stride
            pred_c = (float(ex.pose.col[i]) + 0.5) * ex.stride
            length = 0.16 * side
            _arrow(ax, true_r, true_c, float(ex.headings[i]), length, TRUE)
            _arrow(ax, pred_r, pred_c, float(ex.pose.heading[i]) if unknown else 0.0, length, PRED)
            ax.plot([true_c], [true_r], marker="x", color=TRUE, markersize=7, markeredgewidth=2.0)
            ax.plot([pred_c], [pred_r], marker="o", color=PRED, markersize=5, markeredgecolor="black",
                    markeredgewidth=0.6)
            ax.set_xlim(0, side)
            ax.set_ylim(side, 0)
            error_m = float(np.hypot(pred_r - true_r, pred_c - true_c)) * float(ref["m_per_px_stage2"])
            title = f"{q['city'] or 'VIGOR'}: error {error_m:.1f} m"
            if unknown:
                d = abs((float(ex.pose.heading[i]) - float(ex.headings[i]) + 180.0) % 360.0 - 180.0)
                title += f", {d:.0f}\u00b0"
            ax.set_title(title, fontsize=7)
            for spine in ax.spines.values():
                spine.set_visible(False)
        fig.colorbar(ScalarMappable(Normalize(0, 1), colormaps[CMAP]), ax=axes, shrink=0.6, aspect=25,
                     label="probability / panel maximum")
        handles = [Line2D([], [], color=TRUE, marker="x", markeredgewidth=2.0, linestyle="none",
                          label="true camera (arrow: heading)"),
                   Line2D([], [], color=PRED, marker="o", markeredgecolor="black", linestyle="none",
                          label="expected pose (arrow: heading)" if unknown else "expected position"),
                   Rectangle((0, 0), 1, 1, fill=False, edgecolor="black", label="pose hypotheses")]
        fig.legend(handles=handles, loc="outside lower center", ncol=3, frameon=False)
        fig.suptitle(f"C-BEV pose probability on matching pairs, VIGOR, {orientation} orientation")
    return fig


def pose_figure(prepared: str | Path, stage2: str | Path, benchmark: str, orientation: str, config: dict,
                n: int = 6) -> Figure:
    """Run the stage-2 model on n test pairs of a prepared VIGOR folder and draw the figure."""
    data = PreparedData.open(prepared)
    return draw_pose_maps(data, pose_examples(data, stage2, benchmark, orientation, config, n), orientation)
