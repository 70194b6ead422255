"""One style for every figure and byte-stable PNG + PDF output.

Figures are built on `matplotlib.figure.Figure` (no pyplot, no global backend): savefig picks the Agg
or PDF canvas from the format. The bytes depend only on the drawing: the PNG's Software tag and the
PDF's Creator, Producer and CreationDate entries (matplotlib's version, the clock) are left out.
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Iterator

import matplotlib
from matplotlib.figure import Figure

from cbev.io import atomic_path

STYLE = {
    "font.family": "DejaVu Sans",  # shipped with matplotlib: the same glyphs on every machine
    "font.size": 8.0,
    "axes.titlesize": 8.0,
    "axes.labelsize": 7.5,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "legend.fontsize": 7.0,
    "figure.titlesize": 10.0,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "image.interpolation": "antialiased",
    "svg.hashsalt": "cbev",
    "pdf.fonttype": 42,
    "path.simplify": True,
}
PNG_METADATA = {"Software": None}
PDF_METADATA = {"Creator": None, "Producer": None, "CreationDate": None}
DPI = 150


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """The suite's rc settings on top of matplotlib's defaults (a user's matplotlibrc does not leak in)."""
    with matplotlib.rc_context():
        matplotlib.rcdefaults()
        matplotlib.rcParams.update(STYLE)
        yield


def new_figure(width: float, height: float) -> Figure:
    """An empty figure of width x height inches with constrained layout."""
    return Figure(figsize=(width, height), layout="constrained")


def save_figure(fig: Figure, out_png: str | Path, dpi: int = DPI) -> tuple[Path, Path]:
    """Write `fig` to out_png and to the PDF beside it (same stem), each atomically; returns both paths."""
    png = Path(out_png)
    if png.suffix.lower() != ".png":
        raise ValueError(f"figure output must end in .png, got {png}")
    pdf = png.with_suffix(".pdf")
    with figure_style():
        with atomic_path(pdf) as tmp:
            fig.savefig(tmp, format="pdf", metadata=PDF_METADATA)
        with atomic_path(png) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi, metadata=PNG_METADATA)
    return png, pdf
