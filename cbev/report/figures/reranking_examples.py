"""Fig. 4: C-BEV reranking of VIGOR queries: each row shows a query panorama and its stage-1 top 5.

The aerials are the stage-1 images in stage-1 order. A red border marks the top-1 after the C-BEV
reranking (when it is among the five), a red cross the true camera position on the positive, and a
white square each image's search region (its central quarter). The panorama is the one the models
see: with unknown orientation, rolled to the query's fixed test heading.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from cbev.data.dataset import PreparedData, roll_heading
from cbev.report.figures.inference import Reranking, rerank_examples
from cbev.report.figures.output import figure_style, new_figure

TOP = 5
RED = "#e8141c"


def _position_after(r: Reranking, i: int) -> int | None:
    """0-based place of query i's positive after reranking, None when it is not among the candidates."""
    where = np.flatnonzero(r.candidates[i] == r.positives[i])
    if len(where) == 0:
        return None
    order = np.argsort(-r.final[i], kind="stable")
    return int(np.flatnonzero(order == where[0])[0])


def draw_reranking_examples(data: PreparedData, r: Reranking, orientation: str) -> Figure:
    """The figure for the queries of `r` (one row each)."""
    pano = data.arrays["pano"]
    aerial = data.arrays["aerial_stage1"]
    aspect = pano.shape[2] / pano.shape[1]
    top = min(TOP, r.candidates.shape[1])
    n = len(r.rows)
    with figure_style():
        fig = new_figure(1.45 * (aspect + top), 1.55 * n + 0.5)
        axes = fig.subplots(n, 1 + top, squeeze=False, gridspec_kw={"width_ratios": [aspect] + [1.0] * top})
        for i, ax_row in enumerate(axes):
            q = data.queries.iloc[int(r.rows[i])]
            image = np.asarray(pano[int(r.rows[i])])
            if orientation == "unknown":
                image = roll_heading(image, float(r.headings[i]))
            ax = ax_row[0]
            ax.imshow(image, extent=(0, image.shape[1], image.shape[0], 0))
            after = _position_after(r, i)
            k = r.candidates.shape[1]
            heading = f", heading {r.headings[i]:.0f}\u00b0" if orientation == "unknown" else ""
            ax.set_title(f"query ({q['city'] or 'VIGOR'}{heading})\npositive: stage 1 #{int(r.stage1_ranks[i]) + 1}"
                         f" \u2192 C-BEV #{after + 1 if after is not None else f'>{k}'}", fontsize=7)
            _bare(ax)
            best = int(r.cbev_top1[i])
            for j, ax in enumerate(ax_row[1:]):
                ref = int(r.candidates[i, j])
                img = np.asarray(aerial[ref])
                side = img.shape[0]
                ax.imshow(img, extent=(0, side, side, 0))
                ax.add_patch(Rectangle((side / 4, side / 4), side / 2, side / 2, fill=False, edgecolor="white",
                                       linewidth=1.0))
                if ref == r.positives[i]:
                    ax.plot([q["cam_col_stage1"]], [q["cam_row_stage1"]], marker="x", color=RED, markersize=7,
                            markeredgewidth=2.0)
                _bare(ax)
                if j == best:
                    for spine in ax.spines.values():
                        spine.set_visible(True)
                        spine.set_edgecolor(RED)
                        spine.set_linewidth(3.0)
                ax.set_title(f"stage 1 #{j + 1}" + (" \u00b7 C-BEV top-1" if j == best else ""), fontsize=7,
                             color=RED if j == best else "black")
                ax.set_xlim(0, side)
                ax.set_ylim(side, 0)
        o = "unknown" if orientation == "unknown" else "known"
        fig.suptitle(f"C-BEV reranking of the stage-1 top {top}, VIGOR, {o} orientation")
    return fig


def _bare(ax) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)


def reranking_figure(prepared: str | Path, stage1: str | Path, stage2: str | Path, benchmark: str,
                     orientation: str, config: dict, n: int = 4) -> Figure:
    """Run the models on n test queries of a prepared VIGOR folder and draw the figure."""
    data = PreparedData.open(prepared)
    return draw_reranking_examples(data, rerank_examples(data, stage1, stage2, benchmark, orientation, config, n),
                                   orientation)
