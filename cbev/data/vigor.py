"""VIGOR: label files, satellite lists and the dataset index (official and Sample4Geo layouts).

A label line has 13 space-separated tokens: the panorama `<panoid>,<lat>,<lon>,.jpg`, then four
times `satellite_<lat>_<lon>.png d0 d1`, the positive first and three semi-positives after it.
(d0, d1) place the camera in the 640 px aerial at zoom 20: row = 320 + d0, col = 320 - d1.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import pandas as pd

from cbev import geo
from cbev.data.index import DatasetIndex, read_text_lines
from cbev.errors import ConfigError, DataError

CITIES = ("Chicago", "NewYork", "SanFrancisco", "Seattle")
CROSS_TRAIN_CITIES = ("NewYork", "Seattle")
CROSS_TEST_CITIES = ("Chicago", "SanFrancisco")
ZOOM = 20
NATIVE_PX = 640
N_TOKENS = 13
N_AERIALS = 4
LABEL_SETS = ("corrected", "original")
SAME_AREA_FILES = {"train": "same_area_balanced_train", "test": "same_area_balanced_test"}
CROSS_AREA_FILE = "pano_label_balanced"


class AerialRef(NamedTuple):
    """One aerial of a label line: its file name, centre and the camera delta (d0, d1) in pixels."""

    name: str
    lat: float
    lon: float
    d0: float
    d1: float


class PanoramaLabel(NamedTuple):
    """One label line: the panorama, its GPS, and its four aerials (positive first)."""

    panorama: str
    lat: float
    lon: float
    aerials: tuple[AerialRef, ...]


@dataclass(frozen=True)
class LabelTable:
    """A label file as arrays (n lines): what the loader uses; `read_labels` wraps it in records."""

    path: Path
    line: np.ndarray        # (n,) 1-based line numbers in the file
    panorama: np.ndarray    # (n,) file names
    lat: np.ndarray         # (n,) panorama latitude
    lon: np.ndarray         # (n,)
    aerial: np.ndarray      # (n, 4) aerial file names, positive first
    aerial_lat: np.ndarray  # (n, 4)
    aerial_lon: np.ndarray  # (n, 4)
    d0: np.ndarray          # (n, 4) pixels
    d1: np.ndarray          # (n, 4) pixels

    def __len__(self) -> int:
        return len(self.panorama)


def _to_float(tokens: np.ndarray, path: Path, lines: np.ndarray, what: str) -> np.ndarray:
    """Parse a string array to floats; on failure name the first bad token's line."""
    try:
        values = tokens.astype(float)
    except ValueError:
        values = None
    if values is None or not np.isfinite(values).all():
        for idx in np.ndindex(tokens.shape):
            try:
                ok = np.isfinite(float(tokens[idx]))
            except ValueError:
                ok = False
            if not ok:
                raise DataError(f"{what} {str(tokens[idx])!r} is not a finite number", path=path,
                                line=int(lines[idx[0]]))
    return values


def _split_panorama_names(names: np.ndarray, path: Path | None,
                          lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) strings of `<panoid>,<lat>,<lon>,.jpg` names."""
    parts = [n.rsplit(",", 3) for n in names]
    for i, p in enumerate(parts):
        if len(p) != 4 or p[3] != ".jpg" or not p[0] or "/" in p[0] or "\\" in p[0] or p[0].startswith("."):
            raise DataError(f"panorama name {str(names[i])!r} is not '<panoid>,<lat>,<lon>,.jpg'",
                            path=path, line=int(lines[i]))
    arr = np.array([(p[1], p[2]) for p in parts], dtype=str).reshape(len(parts), 2)
    return arr[:, 0], arr[:, 1]


def _split_aerial_names(names: np.ndarray, path: Path | None,
                        lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) strings of `satellite_<lat>_<lon>.png` names (any shape; lines index axis 0)."""
    flat = names.reshape(-1)
    parts = [n[10:-4].split("_") if n.startswith("satellite_") and n.endswith(".png")
             and "/" not in n and "\\" not in n else () for n in flat]
    for i, p in enumerate(parts):
        if len(p) != 2:
            row = np.unravel_index(i, names.shape)[0]
            raise DataError(f"aerial name {str(flat[i])!r} is not 'satellite_<lat>_<lon>.png'",
                            path=path, line=int(lines[row]))
    arr = np.array(parts, dtype=str).reshape(names.shape + (2,))
    return arr[..., 0], arr[..., 1]


def parse_aerial_names(names: Sequence[str], path: Path | None = None,
                       lines: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centre (lat, lon) of each `satellite_<lat>_<lon>.png`; `path`/`lines` name errors."""
    names = np.asarray(names, dtype=object)
    lines = np.arange(1, names.shape[0] + 1) if lines is None else np.asarray(lines)
    lat_s, lon_s = _split_aerial_names(names, path, lines)
    return (_to_float(lat_s, path, lines, "aerial latitude"),
            _to_float(lon_s, path, lines, "aerial longitude"))


def parse_label_file(path: str | Path) -> LabelTable:
    """Read a VIGOR label file into arrays; a malformed line raises DataError(file, line)."""
    path = Path(path)
    raw = read_text_lines(path, "VIGOR label file")
    numbered = [(i, line.split()) for i, line in enumerate(raw, start=1) if line.strip()]
    for i, tokens in numbered:
        if len(tokens) != N_TOKENS:
            raise DataError(f"expected {N_TOKENS} space-separated tokens (panorama, then 4 x "
                            f"aerial d0 d1), got {len(tokens)}", path=path, line=i)
    lines = np.array([i for i, _ in numbered], dtype=np.int64)
    tok = np.array([t for _, t in numbered], dtype=object).reshape(len(numbered), N_TOKENS)
    panorama = tok[:, 0].astype(str)
    lat_s, lon_s = _split_panorama_names(panorama, path, lines)
    aerial = tok[:, 1::3].astype(str)
    alat_s, alon_s = _split_aerial_names(aerial, path, lines)
    return LabelTable(
        path=path, line=lines, panorama=panorama,
        lat=_to_float(lat_s, path, lines, "panorama latitude"),
        lon=_to_float(lon_s, path, lines, "panorama longitude"),
        aerial=aerial,
        aerial_lat=_to_float(alat_s, path, lines, "aerial latitude"),
        aerial_lon=_to_float(alon_s, path, lines, "aerial longitude"),
        d0=_to_float(tok[:, 2::3].astype(str), path, lines, "d0"),
        d1=_to_float(tok[:, 3::3].astype(str), path, lines, "d1"),
    )


def read_labels(path: str | Path) -> list[PanoramaLabel]:
    """One PanoramaLabel per line of a VIGOR label file, aerials positive first."""
    t = parse_label_file(path)
    cols = [t.aerial.tolist(), t.aerial_lat.tolist(), t.aerial_lon.tolist(), t.d0.tolist(), t.d1.tolist()]
    return [PanoramaLabel(p, la, lo, tuple(AerialRef(*a) for a in zip(*(c[i] for c in cols))))
            for i, (p, la, lo) in enumerate(zip(t.panorama.tolist(), t.lat.tolist(), t.lon.tolist()))]


def read_satellite_list(path: str | Path) -> list[str]:
    """Aerial file names of a city's satellite_list.txt, in file order (blank lines ignored)."""
    path = Path(path)
    names = [line.strip() for line in read_text_lines(path, "VIGOR satellite list")]
    return [n for n in names if n]


def _satellite_list_with_lines(path: Path) -> tuple[np.ndarray, np.ndarray]:
    raw = read_text_lines(path, "VIGOR satellite list")
    pairs = [(i, s.strip()) for i, s in enumerate(raw, start=1) if s.strip()]
    return (np.array([n for _, n in pairs], dtype=str),
            np.array([i for i, _ in pairs], dtype=np.int64))


def camera_pixel(d0: np.ndarray | float, d1: np.ndarray | float,
                 native_px: int = NATIVE_PX) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Camera (row, col) in the native aerial frame from a label's (d0, d1)."""
    c = native_px / 2
    row, col = c + np.asarray(d0, dtype=float), c - np.asarray(d1, dtype=float)
    return (float(row), float(col)) if row.ndim == 0 and col.ndim == 0 else (row, col)


def side_lengths_m(satellite_names: Sequence[str]) -> np.ndarray:
    """Side length in metres of each named aerial (640 px at zoom 20, resolution from its latitude)."""
    lat, _ = parse_aerial_names(satellite_names)
    return NATIVE_PX * np.asarray(geo.metres_per_pixel(lat, ZOOM))


def tile_side_m(lat: np.ndarray | float) -> np.ndarray | float:
    """Ground side of a VIGOR aerial centred at latitude `lat`: 640 native pixels at zoom 20."""
    return NATIVE_PX * np.asarray(geo.metres_per_pixel(lat, ZOOM))


def detect_layout(root: str | Path) -> str:
    """'official' ({City}/panorama, {City}/satellite) or 'sample4geo' (ground/{City}, satellite/{City})."""
    root = Path(root)
    if any((root / c / "panorama").is_dir() or (root / c / "satellite").is_dir() for c in CITIES):
        return "official"
    if (root / "ground").is_dir() and (root / "satellite").is_dir():
        return "sample4geo"
    raise DataError("not a VIGOR root: expected {City}/panorama and {City}/satellite (official) or "
                    "ground/{City} and satellite/{City} (Sample4Geo)", path=root)


def _image_dirs(layout: str, city: str) -> tuple[str, str]:
    """(panorama folder, aerial folder) of a city, relative to the root."""
    if layout == "official":
        return f"{city}/panorama", f"{city}/satellite"
    return f"ground/{city}", f"satellite/{city}"


def label_path(root: Path, city: str, stem: str, labels: str) -> Path:
    """Path of a label file (`stem` without suffix) in the original or corrected label set."""
    if labels == "corrected":
        return root / "splits__corrected" / city / f"{stem}__corrected.txt"
    return root / "splits" / city / f"{stem}.txt"


def satellite_list_path(root: Path, city: str, labels: str) -> Path:
    """The city's satellite_list.txt: beside the chosen labels, else in the original splits."""
    own = root / ("splits__corrected" if labels == "corrected" else "splits") / city / "satellite_list.txt"
    fallback = root / "splits" / city / "satellite_list.txt"
    return own if own.exists() or not fallback.exists() else fallback


def _first_duplicate(names: np.ndarray) -> int | None:
    dup = pd.Index(names).duplicated()
    return int(np.argmax(dup)) if dup.any() else None


def load_vigor(root: str | Path, labels: str = "corrected") -> DatasetIndex:
    """Index of VIGOR under `root` with benchmarks 'same' (all cities) and 'cross' (NY+SEA -> CHI+SF)."""
    root = Path(root)
    if labels not in LABEL_SETS:
        raise ConfigError(f"labels must be one of {LABEL_SETS}, got {labels!r}", key="datasets.vigor.labels")
    if not root.is_dir():
        raise DataError("VIGOR root does not exist or is not a folder", path=root)
    layout = detect_layout(root)

    ref_parts, query_parts = [], []
    offset = 0
    for city in CITIES:
        pano_dir, sat_dir = _image_dirs(layout, city)
        sat_path = satellite_list_path(root, city, labels)
        sat_names, sat_lines = _satellite_list_with_lines(sat_path)
        dup = _first_duplicate(sat_names)
        if dup is not None:
            raise DataError(f"aerial {sat_names[dup]} listed twice", path=sat_path, line=int(sat_lines[dup]))
        lat, lon = parse_aerial_names(sat_names, sat_path, sat_lines)
        m_per_px = np.asarray(geo.metres_per_pixel(lat, ZOOM))
        ref_parts.append(pd.DataFrame({
            "name": sat_names, "path": [f"{sat_dir}/{n}" for n in sat_names], "lat": lat, "lon": lon,
            "city": city, "zoom": ZOOM, "native_px": NATIVE_PX, "m_per_px": m_per_px,
            "side_m": tile_side_m(lat),
            "train_same": True, "test_same": True,
            "train_cross": city in CROSS_TRAIN_CITIES, "test_cross": city in CROSS_TEST_CITIES,
        }))
        query_parts.append(_city_queries(root, city, labels, pano_dir, pd.Index(sat_names), sat_path, offset))
        offset += len(sat_names)

    references = pd.concat(ref_parts, ignore_index=True)
    queries = pd.concat(query_parts, ignore_index=True)
    return DatasetIndex(name="vigor", root=root, benchmarks=("same", "cross"),
                        queries=queries, references=references)


def _city_queries(root: Path, city: str, labels: str, pano_dir: str, sat_index: pd.Index,
                  sat_path: Path, offset: int) -> pd.DataFrame:
    """Query rows of one city: all panoramas of pano_label_balanced, split by the same-area files."""
    table = parse_label_file(label_path(root, city, CROSS_AREA_FILE, labels))
    dup = _first_duplicate(table.panorama)
    if dup is not None:
        raise DataError(f"panorama {table.panorama[dup]} labelled twice", path=table.path,
                        line=int(table.line[dup]))
    ref = sat_index.get_indexer(table.aerial.reshape(-1)).reshape(table.aerial.shape)
    if (ref < 0).any():
        i, j = np.argwhere(ref < 0)[0]
        raise DataError(f"aerial {table.aerial[i, j]} is not in {sat_path}", path=table.path,
                        line=int(table.line[i]))
    ref = ref + offset

    split_same = np.full(len(table), "", dtype=object)
    pano_index = pd.Index(table.panorama)
    for split, stem in SAME_AREA_FILES.items():
        same = parse_label_file(label_path(root, city, stem, labels))
        rows = pano_index.get_indexer(same.panorama)
        bad = np.flatnonzero(rows < 0)
        if bad.size:
            raise DataError(f"panorama {same.panorama[bad[0]]} is not in {table.path}", path=same.path,
                            line=int(same.line[bad[0]]))
        bad = np.flatnonzero(split_same[rows] != "")
        if bad.size:
            raise DataError(f"panorama {same.panorama[bad[0]]} is in both same-area splits (or twice)",
                            path=same.path, line=int(same.line[bad[0]]))
        bad = np.flatnonzero(same.aerial[:, 0] != table.aerial[rows, 0])
        if bad.size:
            raise DataError(f"positive {same.aerial[bad[0], 0]} differs from "
                            f"{table.aerial[rows[bad[0]], 0]} in {table.path}", path=same.path,
                            line=int(same.line[bad[0]]))
        split_same[rows] = split

    cam_row, cam_col = camera_pixel(table.d0[:, 0], table.d1[:, 0])
    semi = [" ".join(map(str, r)) for r in ref[:, 1:].tolist()]
    cross = "train" if city in CROSS_TRAIN_CITIES else "test"
    return pd.DataFrame({
        "name": table.panorama, "path": [f"{pano_dir}/{n}" for n in table.panorama],
        "lat": table.lat, "lon": table.lon, "city": city,
        "pos": ref[:, 0].astype(np.int64), "semi": semi, "cam_row": cam_row, "cam_col": cam_col,
        "split_same": split_same, "split_cross": cross,
    }).astype({"path": str, "semi": str, "split_same": str})
