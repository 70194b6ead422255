"""The dataset index: what every loader returns and preprocessing consumes."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cbev.errors import DataError

QUERY_COLUMNS = ("name", "path", "lat", "lon", "city", "pos", "semi", "cam_row", "cam_col")
REFERENCE_COLUMNS = ("name", "path", "lat", "lon", "city", "zoom", "native_px", "m_per_px", "side_m")
SPLIT_VALUES = ("train", "test", "")


@dataclass
class DatasetIndex:
    """Queries (panoramas) and references (aerials) of one dataset, with the splits of each benchmark."""

    name: str                    # 'vigor' | 'cvusa' | 'cvact'
    root: Path
    benchmarks: tuple[str, ...]  # vigor: ('same', 'cross'); cvusa: ('main',); cvact: ('val', 'test')
    queries: pd.DataFrame        # one row per panorama
    references: pd.DataFrame     # one row per aerial image
    skipped: int = 0             # ids skipped because their files are missing (CVACT), reported by callers


def parse_semi(semi: pd.Series) -> list[np.ndarray]:
    """Reference row indices of each query's semi-positives (the space-separated `semi` column)."""
    return [np.array(s.split(), dtype=np.int64) for s in semi.fillna("").astype(str)]


def validate_index(index: DatasetIndex) -> None:
    """Check the columns of the contract exist and positives / semi-positives point at references."""
    q, r = index.queries, index.references
    need_q = list(QUERY_COLUMNS) + [f"split_{b}" for b in index.benchmarks]
    need_r = list(REFERENCE_COLUMNS) + [c for b in index.benchmarks for c in (f"train_{b}", f"test_{b}")]
    for table, frame, need in (("queries", q, need_q), ("references", r, need_r)):
        missing = [c for c in need if c not in frame.columns]
        if missing:
            raise DataError(f"{table} lack columns {missing}", path=index.root, key=f"{table}.{missing[0]}")
    n_ref = len(r)
    pos = q["pos"].to_numpy()
    if not np.issubdtype(pos.dtype, np.integer):
        raise DataError(f"queries.pos must be integer, got {pos.dtype}", path=index.root, key="queries.pos")
    bad = np.flatnonzero((pos < 0) | (pos >= n_ref))
    if bad.size:
        raise DataError(f"query row {bad[0]} ({q['name'].iloc[bad[0]]}) has positive {pos[bad[0]]} "
                        f"outside 0..{n_ref - 1}", path=index.root, key="queries.pos")
    semi = q["semi"].fillna("").astype(str)
    try:  # one vectorised parse of all rows; the offending row is searched only on failure
        flat = np.array(" ".join(semi).split(), dtype=np.int64)
    except ValueError as exc:
        raise DataError(f"queries.semi must hold space-separated integers: {exc}",
                        path=index.root, key="queries.semi") from None
    if flat.size and (flat.min() < 0 or flat.max() >= n_ref):
        row = next(i for i, s in enumerate(parse_semi(semi)) if s.size and (s.min() < 0 or s.max() >= n_ref))
        raise DataError(f"query row {row} ({q['name'].iloc[row]}) has a semi-positive outside "
                        f"0..{n_ref - 1}", path=index.root, key="queries.semi")
    for b in index.benchmarks:
        for col in (f"train_{b}", f"test_{b}"):
            if r[col].dtype != bool:
                raise DataError(f"references.{col} must be boolean, got {r[col].dtype}", path=index.root,
                                key=f"references.{col}")
        col = f"split_{b}"
        odd = sorted(set(q[col].astype(str).unique()) - set(SPLIT_VALUES))
        if odd:
            raise DataError(f"{col} holds {odd}, expected one of {SPLIT_VALUES}", path=index.root,
                            key=f"queries.{col}")


def read_text_lines(path: Path, what: str) -> list[str]:
    """The lines of a label or split file; a missing or unreadable file is a DataError naming it."""
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise DataError(f"{what} not found", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read {what}: {exc}", path=path) from None
