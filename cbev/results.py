"""The tidy result row: one measured number with the protocol facts needed to compare it."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from cbev.errors import DataError

# What identifies a measured number (one cell of a table, per seed); every module keys rows by these.
KEY_COLUMNS = ("dataset", "split", "orientation", "method", "variant", "metric")
RESULT_COLUMNS = [*KEY_COLUMNS, "value",
                  "r1p_convention", "labels", "seed", "config_hash", "data_source", "flavour", "device"]
# Where a number was measured (cbev.device.describe, and the matching path): recorded, never compared. Result
# files written before it was recorded read with it empty.
OPTIONAL_COLUMNS = ("device",)


def data_source(config: dict, *datasets: str) -> str:
    """'synthetic' when any of the datasets is the generated stand-in (root null), else 'real'."""
    return "synthetic" if any(config["datasets"][d]["root"] is None for d in datasets) else "real"


def result_frame(rows: list[dict], **protocol) -> pd.DataFrame:
    """Rows (dicts with at least dataset..value) completed with the protocol columns, fixed order."""
    frame = pd.DataFrame(rows)
    for key, value in protocol.items():
        frame[key] = value
    for col in RESULT_COLUMNS:
        if col not in frame:
            frame[col] = ""
    return frame[RESULT_COLUMNS]


def read_results(path: str | Path) -> pd.DataFrame:
    """Read a result CSV; a missing column is an error naming the file and the column."""
    try:
        frame = pd.read_csv(path, keep_default_na=False, dtype={"variant": str, "split": str})
    except FileNotFoundError:
        raise DataError("result file not found", path=path) from None
    for col in OPTIONAL_COLUMNS:
        if col not in frame.columns:
            frame[col] = ""
    missing = [c for c in RESULT_COLUMNS if c not in frame.columns]
    if missing:
        raise DataError(f"result CSV lacks column(s) {', '.join(missing)}", path=path, key=missing[0])
    bad = pd.to_numeric(frame["value"], errors="coerce").isna()
    if bad.any():
        line = int(bad.to_numpy().argmax()) + 2  # header is line 1
        raise DataError(f"value {frame['value'][bad].iloc[0]!r} is not a number", path=path, line=line,
                        key="value")
    frame["value"] = frame["value"].astype(float)
    return frame



def aggregate_seeds(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per cell: runs of several seeds become their mean, with `value_std` (sample standard
    deviation) and `n_seeds`; a single-seed frame is returned unchanged."""
    if frame["seed"].astype(str).nunique() <= 1:
        return frame
    protocol = [c for c in RESULT_COLUMNS if c not in (*KEY_COLUMNS, "value", "seed", "config_hash", "device")]
    groups = frame.groupby([*KEY_COLUMNS, *protocol], sort=False, dropna=False)
    out = groups.agg(value=("value", "mean"), value_std=("value", "std"), n_seeds=("value", "size"),
                     seed=("seed", lambda s: ",".join(str(v) for v in sorted(set(s)))),
                     config_hash=("config_hash", "first"),
                     device=("device", lambda s: " | ".join(dict.fromkeys(str(v) for v in s)))).reset_index()
    out["value"] = out["value"].round(4)
    out["value_std"] = out["value_std"].round(4)
    return out[RESULT_COLUMNS + ["value_std", "n_seeds"]]


def metrics_markdown(frame: pd.DataFrame) -> str:
    """Result rows as one Markdown table: a row per (dataset, split, orientation, method, variant), a column
    per metric (mean ± std where the rows hold several seeds)."""
    from tabulate import tabulate

    cell = frame["value"].map(lambda v: f"{v:.2f}")
    if "value_std" in frame and frame["value_std"].notna().any():
        cell = cell + frame["value_std"].map(lambda s: f" ± {s:.2f}" if pd.notna(s) else "")
    keys = [c for c in KEY_COLUMNS if c != "metric"]
    table = frame.assign(cell=cell).pivot_table(index=keys, columns="metric", values="cell", aggfunc="first",
                                                sort=False).reset_index()
    return tabulate(table.fillna(""), headers="keys", tablefmt="github", showindex=False) + "\n"
