"""Appendix figure: where the images of each dataset lie (VIGOR per city, CVUSA, CVACT).

Grey squares are aerial images (their centres), dots are panoramas coloured by their split in the
prepared data (train, the validation part carved out of training, test). Axes are longitude and
latitude at true aspect (one degree of longitude is cos(latitude) times shorter). No map background:
nothing is downloaded.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from cbev.errors import DataError
from cbev.report.figures.output import figure_style, new_figure

TITLES = {"vigor": "VIGOR", "cvusa": "CVUSA", "cvact": "CVACT"}
ROLE_COLOURS = {"train": "#3b75af", "val": "#f2a93b", "test": "#d1472c", "test (CVACT-Val)": "#d1472c",
                "test (CVACT-Test)": "#7b3fa0"}
AERIAL = "#9a9a9a"


def read_locations(folder: str | Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """queries.csv and references.csv of a prepared folder (as strings where empty means none)."""
    folder = Path(folder)
    out = []
    for name in ("queries.csv", "references.csv"):
        path = folder / name
        try:
            frame = pd.read_csv(path, keep_default_na=False)
        except FileNotFoundError:
            raise DataError("prepared index missing (run `snakemake prepare`)", path=path) from None
        for col in ("lat", "lon", "city"):
            if col not in frame:
                raise DataError(f"no column {col!r}", path=path, line=1, key=col)
        out.append(frame)
    return out[0], out[1]


def query_roles(dataset: str, queries: pd.DataFrame) -> np.ndarray:
    """The split each panorama is drawn in: VIGOR same-area, CVUSA main, CVACT val and test benchmarks."""
    if dataset == "cvact" and {"split_val", "split_test"} <= set(queries.columns):
        val, test = queries["split_val"].to_numpy(), queries["split_test"].to_numpy()
        return np.where(test == "test", "test (CVACT-Test)",
                        np.where(val == "test", "test (CVACT-Val)", np.where(val == "", test, val)))
    col = {"vigor": "split_same", "cvusa": "split_main"}.get(dataset)
    cols = [col] if col in queries else [c for c in queries.columns if c.startswith("split_")]
    if not cols:
        raise DataError("no split_<benchmark> column", key="split")
    return queries[cols[0]].astype(str).to_numpy()


def _cross_area(queries: pd.DataFrame) -> str:
    """A VIGOR city's role in the cross-area benchmark ('train' or 'test')."""
    if "split_cross" not in queries:
        return ""
    values = set(queries["split_cross"]) - {""}
    return "test" if "test" in values else ("train" if values else "")


def _marker_size(n: int) -> float:
    return float(np.clip(1500.0 / max(n, 1), 0.2, 10.0))


def _panel(ax, refs: pd.DataFrame, queries: pd.DataFrame, roles: np.ndarray, title: str) -> set[str]:
    ax.scatter(refs["lon"], refs["lat"], s=2.2 * _marker_size(len(refs)), marker="s", facecolor="none",
               edgecolor=AERIAL, linewidth=0.5, rasterized=True)
    present = set()
    for role, colour in ROLE_COLOURS.items():
        sel = roles == role
        if sel.any():
            present.add(role)
            ax.scatter(queries["lon"][sel], queries["lat"][sel], s=_marker_size(len(queries)), color=colour,
                       linewidth=0, rasterized=True)
    lat = np.concatenate([refs["lat"].to_numpy(float), queries["lat"].to_numpy(float)])
    ax.set_aspect(1.0 / np.cos(np.deg2rad(np.nanmean(lat))), adjustable="datalim")
    ax.set_title(title)
    ax.set_xlabel("longitude (\u00b0)")
    ax.set_ylabel("latitude (\u00b0)")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.xaxis.set_major_locator(MaxNLocator(4))
    ax.yaxis.set_major_locator(MaxNLocator(5))
    ax.tick_params(axis="x", labelrotation=30)
    return present


def draw_dataset_maps(prepared: Mapping[str, str | Path]) -> Figure:
    """prepared: dataset name ('vigor', 'cvusa', 'cvact') -> prepared folder; one row for VIGOR's cities,
    one for the other datasets."""
    unknown = set(prepared) - set(TITLES)
    if unknown:
        raise DataError(f"unknown dataset(s) {', '.join(sorted(unknown))}", key="--prepared")
    panels: list[list[tuple]] = [[], []]
    for name in [n for n in TITLES if n in prepared]:
        queries, refs = read_locations(prepared[name])
        roles = query_roles(name, queries)
        if name == "vigor":
            for city in sorted(set(refs["city"]) | set(queries["city"])):
                qs, rs = queries["city"] == city, refs["city"] == city
                cross = _cross_area(queries[qs])
                title = f"VIGOR {city}" + (f" (cross-area: {cross})" if cross else "") + \
                    f"\n{int(rs.sum())} aerials, {int(qs.sum())} panoramas"
                panels[0].append((refs[rs], queries[qs].reset_index(drop=True), roles[qs.to_numpy()], title))
        else:
            panels[1].append((refs, queries, roles, f"{TITLES[name]}: {len(refs)} aerials, {len(queries)} panoramas"))
    panels = [p for p in panels if p]
    if not panels:
        raise DataError("no dataset to draw", key="--prepared")
    with figure_style():
        fig = new_figure(11.0, 3.3 * len(panels) + 0.6)
        grid = fig.add_gridspec(len(panels), 1)
        present: set[str] = set()
        for r, row in enumerate(panels):
            sub = grid[r, 0].subgridspec(1, len(row))
            for c, (refs, queries, roles, title) in enumerate(row):
                present |= _panel(fig.add_subplot(sub[0, c]), refs, queries, roles, title)
        handles = [Line2D([], [], marker="s", markerfacecolor="none", markeredgecolor=AERIAL, linestyle="none",
                          label="aerial image")]
        seen_colours = set()
        for role, colour in ROLE_COLOURS.items():
            if role in present and (role, colour) not in seen_colours:
                seen_colours.add((role, colour))
                handles.append(Line2D([], [], marker="o", color=colour, linestyle="none", label=f"panorama: {role}"))
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
        fig.suptitle("Image locations per dataset")
    return fig
