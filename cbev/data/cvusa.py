"""CVUSA: the 19zl split files and the GPS table, one aerial centred on each panorama."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cbev import geo
from cbev.data.index import DatasetIndex, read_text_lines
from cbev.errors import DataError

ZOOM = 19
NATIVE_PX = 750
SPLIT_FILES = {"train": "splits/train-19zl.csv", "test": "splits/val-19zl.csv"}
LOCATIONS_FILE = "split_locations/all.csv"
N_SPLIT_COLUMNS = 3  # aerial, panorama, annotation


def _image_id(rel_path: str, path: Path, line: int) -> int:
    stem = rel_path.rsplit("/", 1)[-1].rsplit(".", 1)[0]
    if not stem.isdigit():
        raise DataError(f"{rel_path!r} is not named by a numeric image id", path=path, line=line)
    return int(stem)


def read_split(path: str | Path) -> pd.DataFrame:
    """Rows of a split CSV: aerial, panorama (paths relative to the root), id, line (1-based)."""
    path = Path(path)
    rows = []
    for line, text in enumerate(read_text_lines(path, "CVUSA split file"), start=1):
        if not text.strip():
            continue
        cols = [c.strip() for c in text.split(",")]
        if len(cols) != N_SPLIT_COLUMNS:
            raise DataError(f"expected {N_SPLIT_COLUMNS} comma-separated columns (aerial, panorama, "
                            f"annotation), got {len(cols)}", path=path, line=line)
        for rel in cols[:2]:
            if rel.startswith(("/", "\\")) or ".." in rel.replace("\\", "/").split("/"):
                raise DataError(f"image path {rel!r} leaves the dataset root (absolute or '..')", path=path,
                                line=line)
        aerial_id, pano_id = _image_id(cols[0], path, line), _image_id(cols[1], path, line)
        if aerial_id != pano_id:
            raise DataError(f"aerial id {aerial_id} and panorama id {pano_id} differ", path=path, line=line)
        rows.append((cols[0], cols[1], aerial_id, line))
    return pd.DataFrame(rows, columns=["aerial", "panorama", "id", "line"]).astype(
        {"id": np.int64, "line": np.int64})


def read_locations(path: str | Path) -> np.ndarray:
    """(N, 4) array of sat_lat, sat_lon, ground_lat, ground_lon; row id - 1 holds image id."""
    path = Path(path)
    if not path.is_file():
        raise DataError("CVUSA GPS table not found", path=path)
    try:
        table = pd.read_csv(path, header=None, dtype=str, keep_default_na=False, skip_blank_lines=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot parse CVUSA GPS table: {exc}", path=path) from None
    if table.shape[1] < 4:
        raise DataError(f"expected at least 4 columns (sat_lat, sat_lon, ground_lat, ground_lon), "
                        f"got {table.shape[1]}", path=path, line=1)
    values = table.iloc[:, :4].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
    if bad.size:
        # Blank lines are skipped by the reader, so map the row back to its line in the file.
        lines = [i for i, t in enumerate(read_text_lines(path, "CVUSA GPS table"), start=1) if t.strip()]
        raise DataError(f"GPS row {table.iloc[bad[0], :4].tolist()} is not four numbers", path=path,
                        line=lines[bad[0]])
    return values


def load_cvusa(root: str | Path) -> DatasetIndex:
    """Index of CVUSA under `root`: benchmark 'main' (train-19zl / val-19zl), one aerial per panorama."""
    root = Path(root)
    if not root.is_dir():
        raise DataError("CVUSA root does not exist or is not a folder", path=root)
    gps_path = root / LOCATIONS_FILE
    gps = read_locations(gps_path)
    parts = []
    for split, rel in SPLIT_FILES.items():
        rows = read_split(root / rel)
        bad = np.flatnonzero((rows["id"] < 1) | (rows["id"] > len(gps))).tolist()
        if bad:
            raise DataError(f"image id {rows['id'].iloc[bad[0]]} outside 1..{len(gps)} of {gps_path}",
                            path=root / rel, line=int(rows["line"].iloc[bad[0]]))
        parts.append(rows.assign(split=split))
    rows = pd.concat(parts, ignore_index=True)
    loc = gps[rows["id"].to_numpy() - 1]
    m_per_px = np.asarray(geo.metres_per_pixel(loc[:, 0], ZOOM))
    split = rows["split"].to_numpy()
    references = pd.DataFrame({
        "name": [p.rsplit("/", 1)[-1] for p in rows["aerial"]], "path": rows["aerial"],
        "lat": loc[:, 0], "lon": loc[:, 1], "city": "", "zoom": ZOOM, "native_px": NATIVE_PX,
        "m_per_px": m_per_px, "side_m": NATIVE_PX * m_per_px,
        "train_main": split == "train", "test_main": split == "test",
    })
    queries = pd.DataFrame({
        "name": [p.rsplit("/", 1)[-1] for p in rows["panorama"]], "path": rows["panorama"],
        "lat": loc[:, 2], "lon": loc[:, 3], "city": "",
        "pos": np.arange(len(rows), dtype=np.int64), "semi": "",
        "cam_row": NATIVE_PX / 2, "cam_col": NATIVE_PX / 2,  # the aerial is centred on the camera
        "split_main": split,
    })
    return DatasetIndex(name="cvusa", root=root, benchmarks=("main",), queries=queries, references=references)
