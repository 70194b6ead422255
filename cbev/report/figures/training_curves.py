"""Training curves: loss and validation metrics per epoch of every training of a run (not in the paper).

Small multiples: one column per training setting (vigor-same, vigor-cross, cvusa-main, cvact-val), one
row per stage and quantity (stage 1: loss, validation R@1 and median rank; stage 2: loss, validation R@1, validation
median position error). Within a panel one line per training job: the colour is the variant, the line
style the orientation (solid known, dashed unknown); several seeds draw one line each in the job's style.
The logs are the `log.csv` files the trainings write (cbev.train.trainer, columns of
cbev.train.validation), found at the workflow's paths
results/models/<setting>/<orientation>/<stage>/<variant>/seed<N>/log.csv.
"""
from __future__ import annotations

import pandas as pd
from matplotlib.figure import Figure

from cbev.experiments import MAIN_TRAIN
from cbev.report.figures.output import figure_style, new_figure

ROWS = (("stage1", "loss", "stage 1\nloss"), ("stage1", "val_r1", "stage 1\nvalidation R@1 (%)"),
        ("stage1", "val_median_rank_pct", "stage 1\nvalidation median\nrank (% of aerials)"),
        ("stage2", "loss", "stage 2\nloss"), ("stage2", "val_r1", "stage 2\nvalidation R@1 (%)"),
        ("stage2", "val_median_m", "stage 2\nvalidation median error (m)"))
STYLES = {"known": "-", "unknown": "--"}
COLOURS = ("#3b75af", "#d1472c", "#519e3e", "#8d69b8", "#ef8636", "#84584e", "#7f7f7f")


def _settings(logs: pd.DataFrame) -> list[str]:
    present = set(logs["train"])
    return [t for t in MAIN_TRAIN if t in present] + sorted(present - set(MAIN_TRAIN))


def draw_training_curves(logs: pd.DataFrame) -> Figure:
    """The small multiples of `logs` (as read_training_logs returns them)."""
    settings = _settings(logs)
    variants = sorted(set(logs["variant"]), key=lambda v: (v != "default", v))
    colour = {v: COLOURS[i % len(COLOURS)] for i, v in enumerate(variants)}
    rows = [r for r in ROWS if (logs["stage"] == r[0]).any()]
    with figure_style():
        fig = new_figure(max(6.0, 2.3 * len(settings) + 0.8), 1.55 * len(rows) + 0.9)
        axes = fig.subplots(len(rows), len(settings), squeeze=False, sharex="col")
        shown: dict[tuple[str, str], object] = {}
        for i, (stage, column, label) in enumerate(rows):
            for j, setting in enumerate(settings):
                ax = axes[i, j]
                jobs = logs[(logs["stage"] == stage) & (logs["train"] == setting)]
                drawn = False
                for (variant, orientation, seed), job in jobs.groupby(["variant", "orientation", "seed"],
                                                                     sort=True):
                    job = job.sort_values("epoch")
                    if job[column].notna().any():
                        (line,) = ax.plot(job["epoch"], job[column], color=colour[variant],
                                          linestyle=STYLES.get(orientation, ":"), linewidth=1.0,
                                          marker="." if len(job) < 3 else None)
                        shown.setdefault((variant, orientation), line)
                        drawn = True
                if not drawn:
                    ax.text(0.5, 0.5, "not trained" if jobs.empty else "not logged", ha="center",
                            va="center", transform=ax.transAxes, color="#7f7f7f")
                if i == 0:
                    ax.set_title(setting)
                if j == 0:
                    ax.set_ylabel(label)
                if i == len(rows) - 1:
                    ax.set_xlabel("epoch")
        keys = sorted(shown, key=lambda k: (variants.index(k[0]), k[1]))
        fig.legend([shown[k] for k in keys], [f"{v}, {o} orientation" for v, o in keys], loc="outside lower center",
                   ncols=min(len(settings) + 1, 4, max(1, len(keys))), frameon=False)
        fig.suptitle("Training curves: loss and held-out validation per epoch")
    return fig
