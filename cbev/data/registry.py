"""The datasets the suite reads: one entry each, the one place that names them.

An entry says how to read a copy of the dataset (its loader), how to recognise one (marker files),
which test benchmarks its index carries, and how to write its synthetic stand-in. Preprocessing, the
layout checks, `doctor`, the sample figure, the command line's choices and the workflow's dataset
wildcard all read this table. Adding a dataset: a loader module returning a `DatasetIndex`, a synthetic
writer, one entry below, and the dataset's keys in the config schema's per-dataset maps (a test names
every map that lacks it). Loaders and writers are imported on first use, so reading the table is cheap.
"""
from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import TYPE_CHECKING

from cbev.errors import DataError

if TYPE_CHECKING:  # the command line reads the table at start-up: no pandas import for it
    from cbev.data.index import DatasetIndex


@dataclass(frozen=True)
class DatasetEntry:
    name: str
    title: str                   # how reports name it
    benchmarks: tuple[str, ...]  # the benchmarks its index carries (split_<b> columns)
    markers: tuple[str, ...]     # files or folders every real copy has, relative to its root (any one)
    loader: str                  # "module:function" taking (root, **options) -> DatasetIndex
    writer: str                  # "module:function" taking (out_dir, synthetic_cfg, seed) -> folder written
    options: tuple[str, ...] = ()  # keys of config datasets.<name> the loader takes besides the root
    pano_aspect: float | None = None  # width / height every panorama must have, if the format fixes it

    def load(self, root: str | Path, section: dict | None = None) -> "DatasetIndex":
        """Read the copy under `root`; `section` is the config's datasets.<name> (its loader options)."""
        section = section or {}
        options = {k: section[k] for k in self.options if section.get(k) is not None}
        return _function(self.loader)(Path(root), **options)

    def write_synthetic(self, out_dir: str | Path, cfg: dict, seed: int) -> Path:
        """Write the synthetic stand-in into out_dir/<name> (`cfg`: the config's `synthetic` section)."""
        return _function(self.writer)(out_dir, cfg, seed)

    def found_marker(self, root: str | Path) -> str | None:
        """The first of the markers present under `root`, if any."""
        return next((m for m in self.markers if (Path(root) / m).exists()), None)


def _function(target: str):
    module, name = target.split(":")
    return getattr(import_module(module), name)


REGISTRY: dict[str, DatasetEntry] = {e.name: e for e in (
    DatasetEntry("vigor", "VIGOR", ("same", "cross"), ("splits", "splits__corrected"),
                 "cbev.data.vigor:load_vigor", "cbev.data.synthetic.vigor_writer:write_vigor", ("labels",), 2.0),
    DatasetEntry("cvusa", "CVUSA", ("main",), ("splits/train-19zl.csv",),
                 "cbev.data.cvusa:load_cvusa", "cbev.data.synthetic.cvusa_writer:write_cvusa"),
    DatasetEntry("cvact", "CVACT", ("val", "test"), ("ACT_data.mat",),
                 "cbev.data.cvact:load_cvact", "cbev.data.synthetic.cvact_writer:write_cvact"),
)}


def names() -> tuple[str, ...]:
    """The registered datasets, in table order."""
    return tuple(REGISTRY)


def entry(name: str) -> DatasetEntry:
    """The registry entry of `name`; an unknown name is a DataError listing the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise DataError(f"unknown dataset {name!r} (expected one of {', '.join(REGISTRY)})") from None


def recognise(root: str | Path) -> DatasetEntry:
    """The dataset whose markers `root` holds; where several match, the most specific (longest) marker wins
    (a CVUSA root has a `splits` folder too, as VIGOR's does)."""
    found = [(len(m), e) for e in REGISTRY.values() if (m := e.found_marker(root))]
    if not found:
        markers = ", ".join(m for e in REGISTRY.values() for m in e.markers)
        raise DataError(f"not a {' / '.join(e.title for e in REGISTRY.values())} root (none of {markers})",
                        path=root)
    return max(found, key=lambda pair: pair[0])[1]
