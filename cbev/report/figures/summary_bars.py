"""Fig. 5: top-1 recall of prior work, the paper's baseline and C-BEV, and our measured runs, per setting.

One panel per benchmark and orientation. Within a panel: prior works (published numbers, in
increasing order), Sample4Geo (whose training the paper's baseline follows), the paper's Baseline and
C-BEV, then our measured Baseline and C-BEV (hatched) when result rows are given. A prior work
published with and without the polar transform of the aerial (the paper's dagger) is shown once, with
its better number; the dagger marks the polar one.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, NamedTuple

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from cbev.errors import DataError
from cbev.report.figures.output import figure_style, new_figure


class Setting(NamedTuple):
    dataset: str
    split: str
    label: str


SETTINGS = (Setting("vigor", "same", "VIGOR same-area"), Setting("vigor", "cross", "VIGOR cross-area"),
            Setting("cvusa", "main", "CVUSA"), Setting("cvact", "val", "CVACT-Val"),
            Setting("cvact", "test", "CVACT-Test"))
ORIENTATIONS = (("known", "known orientation"), ("unknown", "unknown orientation"))
OWN = {"baseline": "Baseline", "cbev": "C-BEV"}
COLOURS = {"prior": "#c9c9c9", "Sample4Geo": "#8c8c8c", "baseline": "#3b75af", "cbev": "#d1472c"}


def published_r1(published: pd.DataFrame, dataset: str, split: str, orientation: str) -> pd.DataFrame:
    """Published top-1 recall of one setting: rows method, label, value, kind ('prior', 'Sample4Geo',
    'baseline', 'cbev'), prior works first in increasing order, then Sample4Geo, Baseline, C-BEV."""
    sel = published[(published["table"].isin([1, 2])) & (published["metric"] == "r1")
                    & (published["dataset"] == dataset) & (published["split"] == split)
                    & (published["orientation"] == orientation) & published["variant"].isin(["", "polar"])]
    # The better of a method's published variants (ties: the one without the polar transform).
    best = (sel.assign(polar=sel["variant"] == "polar")
            .sort_values(["method", "value", "polar"], ascending=[True, False, True])
            .drop_duplicates("method"))
    best = best[~((best["method"].isin(list(OWN))) & best["polar"])]
    rows = []
    for rec in best.itertuples():
        kind = rec.method if rec.method in OWN or rec.method == "Sample4Geo" else "prior"
        label = OWN.get(rec.method, rec.method) + ("\u2020" if rec.polar else "")
        rows.append({"method": rec.method, "label": label, "value": float(rec.value), "kind": kind})
    frame = pd.DataFrame(rows, columns=["method", "label", "value", "kind"])
    order = {"prior": 0, "Sample4Geo": 1, "baseline": 2, "cbev": 3}
    frame["order"] = frame["kind"].map(order)
    return frame.sort_values(["order", "value", "method"]).drop(columns="order").reset_index(drop=True)


def ours_label(source: str) -> str:
    return "ours, synthetic data" if source == "synthetic" else "ours"


def measured_r1(results: pd.DataFrame | None, dataset: str, split: str, orientation: str) -> pd.DataFrame:
    """Our measured top-1 recall of one setting (default variant; the mean over runs of several seeds):
    rows method, label, value, kind, source."""
    cols = ["method", "label", "value", "kind", "source"]
    if results is None or len(results) == 0:
        return pd.DataFrame(columns=cols)
    sel = results[(results["metric"] == "r1") & (results["variant"] == "") & results["method"].isin(list(OWN))
                  & (results["dataset"] == dataset) & (results["split"] == split)
                  & (results["orientation"] == orientation)]
    if sel.empty:
        return pd.DataFrame(columns=cols)
    agg = sel.groupby(["method", "data_source"], sort=True)["value"].mean().reset_index()
    agg["order"] = agg["method"].map({"baseline": 0, "cbev": 1})
    agg = agg.sort_values(["order", "data_source"])
    # The legend names the data source; a tick says only that the bar is ours.
    return pd.DataFrame({"method": agg["method"], "label": [f"ours: {OWN[m]}" for m in agg["method"]],
                         "value": agg["value"].astype(float), "kind": agg["method"],
                         "source": agg["data_source"]}).reset_index(drop=True)


def read_result_tables(paths: Iterable[str | Path]) -> pd.DataFrame | None:
    """Our result rows from the given CSVs (missing files are skipped: the figure then shows the paper alone)."""
    from cbev.results import read_results

    frames = [read_results(p) for p in paths if Path(p).is_file()]
    if not frames:
        return None
    frame = pd.concat(frames, ignore_index=True)
    frame["value"] = pd.to_numeric(frame["value"], errors="raise")
    return frame


def draw_summary_bars(published: pd.DataFrame, results: pd.DataFrame | None = None) -> Figure:
    """The figure: 2 rows (orientation) x 5 columns (benchmark) of bar panels, a shared legend below."""
    with figure_style():
        bars = {}
        for orientation, o_label in ORIENTATIONS:
            for setting in SETTINGS:
                paper = published_r1(published, setting.dataset, setting.split, orientation)
                ours = measured_r1(results, setting.dataset, setting.split, orientation)
                if paper.empty and ours.empty:
                    raise DataError(f"no top-1 recall for {setting.label}, {o_label}", key="r1")
                bars[orientation, setting] = paper, ours
        # Column widths follow the number of bars, so that every bar has the same width.
        widths = [max(len(p) + len(o) + 1.0 for (_, s), (p, o) in bars.items() if s == setting)
                  for setting in SETTINGS]
        fig = new_figure(11.0, 5.4)
        axes = fig.subplots(len(ORIENTATIONS), len(SETTINGS), sharey=True, squeeze=False,
                            gridspec_kw={"width_ratios": widths})
        sources: set[str] = set()
        for (orientation, o_label), ax_row in zip(ORIENTATIONS, axes):
            for setting, ax, width in zip(SETTINGS, ax_row, widths):
                paper, ours = bars[orientation, setting]
                sources.update(ours["source"])
                _panel(ax, paper, ours, width)
                ax.set_title(f"{setting.label}\n{o_label}", fontsize=8)
            ax_row[0].set_ylabel("top-1 recall (%)")
        handles = [Patch(facecolor=COLOURS["prior"], label="prior work (published)"),
                   Patch(facecolor=COLOURS["Sample4Geo"], label="Sample4Geo (published)"),
                   Patch(facecolor=COLOURS["baseline"], label="Baseline (paper)"),
                   Patch(facecolor=COLOURS["cbev"], label="C-BEV (paper)")]
        for source in sorted(sources):
            for method in OWN:
                handles.append(Patch(facecolor="white", edgecolor=COLOURS[method], hatch="////",
                                     label=f"{OWN[method]} ({ours_label(source)})"))
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
        fig.suptitle("Top-1 recall: prior work, the paper's Baseline and C-BEV"
                     + (" and our runs" if sources else ""))
    return fig


def _panel(ax, paper: pd.DataFrame, ours: pd.DataFrame, width: float) -> None:
    x_paper = np.arange(len(paper), dtype=float)
    x_ours = len(paper) + 0.6 + np.arange(len(ours), dtype=float)  # a gap before our bars
    x = np.concatenate([x_paper, x_ours])
    ax.bar(x_paper, paper["value"], width=0.8, color=[COLOURS[k] for k in paper["kind"]], edgecolor="none")
    if len(ours):
        ax.bar(x_ours, ours["value"], width=0.8, color="white", hatch="////", linewidth=1.0,
               edgecolor=[COLOURS[k] for k in ours["kind"]])
    values = np.concatenate([paper["value"].to_numpy(float), ours["value"].to_numpy(float)])
    for xi, v in zip(x, values):
        ax.text(xi, v + 1.0, f"{v:.1f}", ha="center", va="bottom", fontsize=5.5, rotation=90)
    ax.set_xticks(x, list(paper["label"]) + list(ours["label"]), rotation=90, fontsize=6)
    ax.tick_params(axis="x", length=0)
    ax.set_ylim(0, 112)
    ax.set_yticks(range(0, 101, 20))
    ax.set_xlim(-0.7, width - 0.7)
    ax.grid(axis="y", color="#e6e6e6", linewidth=0.6)
    ax.set_axisbelow(True)
