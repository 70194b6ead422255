"""The paper's published numbers (tables 1-7 of paper.tex), one row per numeric cell.

`results/published.csv` has the columns table,method,dataset,split,orientation,variant,metric,value;
every column but `value` together is unique. Cells shown as '-' in the paper are absent.
Controlled vocabulary:

- table: 1 VIGOR recall, 2 CVUSA/CVACT recall, 3 retrieval ablations, 4 VIGOR pose error,
  5 aerial side lengths, 6 cross-dataset recall, 7 minimum-distance (search boundary) ablation.
- method: the paper's own rows are `baseline` (its stage 1, trained like Sample4Geo), `cbev`
  (C-BEV) and `data` (Table 5, facts of the datasets); other works: SAFA, TransGeo, SAIG,
  Sample4Geo, DSM, LPN, GeoDTR, L2LTR (recall), CVR, MCC, SliceMatch, GGCVT (pose error).
- dataset: vigor, cvusa, cvact, cvusa->cvact, cvact->cvusa (train -> test).
- split (the benchmark): vigor same / cross; cvusa main; cvact val / test; for the cross-dataset
  rows the benchmark of the test dataset: cvusa->cvact val (CVACT-Val), cvact->cvusa main.
- orientation: known, unknown; '' for Table 5.
- variant: '' (the method as published); polar (the paper's dagger: polar transform of the aerial);
  stride4 / stride8 / stride16 (BEV stride, Table 3); prior / noprior (stage-1 prior in the
  reranking); k10 / k100 / k1000 (candidates reranked); mindist0 / mindist50 (minimum distance in
  metres between queries and a batch's negative aerials, Table 7); metric19 (the starred rows of
  Table 6: images resized to 19.0 cm/px).
- metric: r1, r5, r10, r1p (top-k recall and top-1% recall, percent); mean_m, median_m
  (translation error, metres); mean_deg, median_deg (orientation error, degrees);
  min_side_train_m, max_side_train_m, min_side_test_m, max_side_test_m (aerial side length, metres).
"""
from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from cbev.config import checkout_path
from cbev.errors import DataError

COLUMNS = ("table", "method", "dataset", "split", "orientation", "variant", "metric", "value")
KEY = COLUMNS[:-1]

VOCABULARY: dict[str, frozenset[str]] = {
    "table": frozenset(str(n) for n in range(1, 8)),
    "method": frozenset({
        "baseline", "cbev", "data", "SAFA", "TransGeo", "SAIG", "Sample4Geo", "DSM", "LPN",
        "GeoDTR", "L2LTR", "CVR", "MCC", "SliceMatch", "GGCVT"}),
    "dataset": frozenset({"vigor", "cvusa", "cvact", "cvusa->cvact", "cvact->cvusa"}),
    "split": frozenset({"same", "cross", "main", "val", "test"}),
    "orientation": frozenset({"known", "unknown", ""}),
    "variant": frozenset({
        "", "polar", "stride4", "stride8", "stride16", "prior", "noprior", "k10", "k100",
        "k1000", "mindist0", "mindist50", "metric19"}),
    "metric": frozenset({
        "r1", "r5", "r10", "r1p", "mean_m", "median_m", "mean_deg", "median_deg",
        "min_side_train_m", "max_side_train_m", "min_side_test_m", "max_side_test_m"}),
}
PERCENT_METRICS = frozenset({"r1", "r5", "r10", "r1p"})

DEFAULT_PATH = checkout_path("results/published.csv")


def load_published(path: str | Path = DEFAULT_PATH) -> pd.DataFrame:
    """Read and validate published.csv; `table` as int, `value` as float, keys as str ('' kept)."""
    path = Path(path)
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False)
    except FileNotFoundError:
        raise DataError("published numbers not found", path=path) from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"unreadable CSV: {exc}", path=path) from None
    return validate_published(raw, path=path)


def validate_published(raw: pd.DataFrame, path: str | Path | None = None) -> pd.DataFrame:
    """Check columns, vocabulary, numbers and key uniqueness; return the typed frame."""
    if tuple(raw.columns) != COLUMNS:
        raise DataError(f"columns must be exactly {','.join(COLUMNS)}, got {','.join(map(str, raw.columns))}",
                        path=path, line=1)
    raw = raw.astype(str)
    values: list[float] = []
    seen: dict[tuple[str, ...], int] = {}
    for index, record in enumerate(raw.itertuples(index=False)):
        line = index + 2  # 1-based, after the header line
        row = dict(zip(COLUMNS, record))
        for name, allowed in VOCABULARY.items():
            if row[name] not in allowed:
                raise DataError(f"unknown {name} {row[name]!r}", path=path, line=line, key=name)
        if (row["table"] == "5") != (row["orientation"] == ""):
            raise DataError("orientation is '' exactly for table 5", path=path, line=line, key="orientation")
        try:
            value = float(row["value"])
        except ValueError:
            raise DataError(f"value {row['value']!r} is not a number", path=path, line=line, key="value") from None
        if not math.isfinite(value) or value < 0:
            raise DataError(f"value {row['value']!r} must be finite and >= 0", path=path, line=line, key="value")
        if row["metric"] in PERCENT_METRICS and value > 100:
            raise DataError(f"recall {value} exceeds 100 %", path=path, line=line, key="value")
        key = tuple(row[name] for name in KEY)
        if key in seen:
            raise DataError(f"duplicate key {','.join(key)} (first on line {seen[key]})",
                            path=path, line=line, key=",".join(key))
        seen[key] = line
        values.append(value)
    frame = raw.loc[:, list(KEY)].copy()
    frame["table"] = frame["table"].astype(int)
    frame["value"] = pd.Series(values, index=raw.index, dtype=float)
    return frame.reset_index(drop=True)
