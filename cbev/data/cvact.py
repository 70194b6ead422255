"""CVACT: ACT_data.mat (ids, UTM positions, split indices) and the image folders of Val and Test."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.io

from cbev import geo
from cbev.data.index import DatasetIndex
from cbev.errors import DataError

ZOOM = 21
NATIVE_PX = 1200
UTM_ZONE = 55
UTM_SOUTH = True
MAT_FILE = "ACT_data.mat"
# (rows, struct, field, image folder); a row set feeds (split_val, split_test).
ROW_SETS = (
    ("train", "trainSet", "trainInd", "ANU_data_small", ("train", "train")),
    ("val", "valSet", "valInd", "ANU_data_small", ("test", "")),
    ("test", "valSetAll", "valInd", "ANU_data_test", ("", "test")),
)
PANO_DIR, AERIAL_DIR = "streetview", "satview_polish"


def pano_name(pano_id: str) -> str:
    return f"{pano_id}_grdView.jpg"


def aerial_name(pano_id: str) -> str:
    return f"{pano_id}_satView_polish.jpg"


def _unwrap(value: object) -> object:
    """Strip MATLAB's 1 x 1 cell / struct wrapping that scipy.io.loadmat keeps."""
    while isinstance(value, np.ndarray) and value.dtype == object and value.size == 1:
        value = value.reshape(-1)[0]
    return value


def mat_field(mat: dict, path: Path, struct: str, field: str) -> np.ndarray:
    """`struct.field` of a loaded .mat; also accepts a plain array under `struct` or a key `struct.field`."""
    for flat_key in (f"{struct}.{field}", f"{struct}_{field}"):
        if flat_key in mat:
            return np.asarray(_unwrap(mat[flat_key]))
    if struct not in mat:
        raise DataError(f"missing key {struct!r} (struct with field {field!r})", path=path, key=struct)
    value = _unwrap(mat[struct])
    names = value.dtype.names if isinstance(value, np.ndarray) else None
    if names:
        if field not in names:
            raise DataError(f"struct {struct} has no field {field} (fields: {list(names)})",
                            path=path, key=f"{struct}.{field}")
        value = value[field]
    return np.asarray(_unwrap(value))


def _indices(mat: dict, path: Path, struct: str, field: str, n: int) -> np.ndarray:
    """0-based row indices from a 1-based MATLAB index vector, checked against 1..n."""
    key = f"{struct}.{field}"
    raw = mat_field(mat, path, struct, field)
    if raw.dtype == object or not np.issubdtype(raw.dtype, np.number):
        raise DataError(f"indices must be numeric, got dtype {raw.dtype}", path=path, key=key)
    flat = raw.reshape(-1).astype(float)
    if not np.all(np.isfinite(flat) & (flat == np.round(flat))):
        raise DataError("indices must be whole numbers", path=path, key=key)
    flat = flat.astype(np.int64)
    bad = np.flatnonzero((flat < 1) | (flat > n))
    if bad.size:
        raise DataError(f"index {flat[bad[0]]} (entry {bad[0] + 1}) outside 1..{n} of panoIds",
                        path=path, key=key)
    return flat - 1


def _id_string(value: object) -> str:
    value = _unwrap(value)
    if isinstance(value, np.ndarray):  # a cell holding a char row
        value = "".join(value.reshape(-1).astype(str))
    return str(value).strip()


def _pano_ids(mat: dict, path: Path) -> np.ndarray:
    """Panorama ids: a char matrix loads as padded strings, a cell array as objects wrapping strings."""
    if "panoIds" not in mat:
        raise DataError("missing key 'panoIds'", path=path, key="panoIds")
    ids = np.array([_id_string(x) for x in np.asarray(mat["panoIds"]).reshape(-1)], dtype=object)
    empty = np.flatnonzero(ids == "")
    if empty.size:
        raise DataError(f"panoIds entry {empty[0] + 1} is empty", path=path, key="panoIds")
    unsafe = [i for i, v in enumerate(ids) if "/" in v or "\\" in v or v.startswith(".")]
    if unsafe:  # ids become file names under the root: none may name a folder or leave the root
        raise DataError(f"panoIds entry {unsafe[0] + 1} ({ids[unsafe[0]]!r}) is not a plain file name",
                        path=path, key="panoIds")
    return ids


def _utm_latlon(mat: dict, path: Path, n: int) -> tuple[np.ndarray, np.ndarray]:
    if "utm" not in mat:
        raise DataError("missing key 'utm'", path=path, key="utm")
    utm = np.asarray(mat["utm"], dtype=float)
    if utm.shape != (n, 2):
        raise DataError(f"expected shape ({n}, 2) to match panoIds, got {utm.shape}", path=path, key="utm")
    # Easting lies within 100..900 km of a zone and a southern northing far above that: the two
    # columns cannot be confused, so either order is accepted.
    is_easting = np.all((utm > 1e5) & (utm < 9e5), axis=0)
    if is_easting[0] and not is_easting[1]:
        easting, northing = utm[:, 0], utm[:, 1]
    elif is_easting[1] and not is_easting[0]:
        easting, northing = utm[:, 1], utm[:, 0]
    else:
        raise DataError("cannot tell easting from northing: expected one column within 100..900 km "
                        f"(UTM zone {UTM_ZONE} south)", path=path, key="utm")
    lat, lon = geo.utm_to_latlon(easting, northing, UTM_ZONE, UTM_SOUTH)
    return np.asarray(lat), np.asarray(lon)


def _listing(folder: Path) -> set[str]:
    """File names in a folder (empty if it is absent): one scan instead of one stat per id."""
    try:
        with os.scandir(folder) as it:
            return {e.name for e in it}
    except (FileNotFoundError, NotADirectoryError):
        return set()


def load_cvact(root: str | Path) -> DatasetIndex:
    """Index of CVACT under `root`: benchmarks 'val' (valSet) and 'test' (valSetAll, ANU_data_test)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError("CVACT root does not exist or is not a folder", path=root)
    mat_path = root / MAT_FILE
    if not mat_path.is_file():
        raise DataError("CVACT index file not found", path=mat_path)
    try:
        mat = scipy.io.loadmat(mat_path)
    except (ValueError, OSError, NotImplementedError, scipy.io.matlab.MatReadError) as exc:
        raise DataError(f"cannot read MATLAB file: {exc or type(exc).__name__}", path=mat_path) from None
    ids = _pano_ids(mat, mat_path)
    lat, lon = _utm_latlon(mat, mat_path, len(ids))

    parts, skipped = [], 0
    for _, struct, field, folder, (split_val, split_test) in ROW_SETS:
        rows = _indices(mat, mat_path, struct, field, len(ids))
        set_ids = ids[rows]
        panos = np.array([pano_name(i) for i in set_ids], dtype=object)
        aerials = np.array([aerial_name(i) for i in set_ids], dtype=object)
        have_p, have_a = _listing(root / folder / PANO_DIR), _listing(root / folder / AERIAL_DIR)
        keep = np.array([p in have_p and a in have_a for p, a in zip(panos, aerials)], dtype=bool)
        skipped += int((~keep).sum())
        rows, panos, aerials = rows[keep], panos[keep], aerials[keep]
        parts.append(pd.DataFrame({
            "pano": panos, "pano_path": [f"{folder}/{PANO_DIR}/{p}" for p in panos],
            "aerial": aerials, "aerial_path": [f"{folder}/{AERIAL_DIR}/{a}" for a in aerials],
            "lat": lat[rows], "lon": lon[rows], "split_val": split_val, "split_test": split_test,
        }))
    rows = pd.concat(parts, ignore_index=True)
    m_per_px = np.asarray(geo.metres_per_pixel(rows["lat"].to_numpy(), ZOOM))
    references = pd.DataFrame({
        "name": rows["aerial"], "path": rows["aerial_path"], "lat": rows["lat"], "lon": rows["lon"],
        "city": "", "zoom": ZOOM, "native_px": NATIVE_PX, "m_per_px": m_per_px,
        "side_m": NATIVE_PX * m_per_px,
        "train_val": rows["split_val"] == "train", "test_val": rows["split_val"] == "test",
        "train_test": rows["split_test"] == "train", "test_test": rows["split_test"] == "test",
    })
    queries = pd.DataFrame({
        "name": rows["pano"], "path": rows["pano_path"], "lat": rows["lat"], "lon": rows["lon"], "city": "",
        "pos": np.arange(len(rows), dtype=np.int64), "semi": "",
        "cam_row": NATIVE_PX / 2, "cam_col": NATIVE_PX / 2,  # the aerial is centred on the camera
        "split_val": rows["split_val"], "split_test": rows["split_test"],
    })
    return DatasetIndex(name="cvact", root=root, benchmarks=("val", "test"), queries=queries,
                        references=references, skipped=skipped)
