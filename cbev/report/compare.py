"""Our result rows against a reference: the paper's numbers or the committed expected numbers.

Two references, picked by the header of the reference file:

- the paper's numbers (`results/published.csv`, the default of flavour 'paper'): every cell of the
  paper's own rows (methods baseline, cbev, data) in tables 1-7, matched as the table renderer
  matches them (`compare_frame`), with the loose tolerances of config `compare.paper` per kind of
  metric. Only rows measured on real data are compared; a cell we measured on synthetic data only
  is a FAIL ("measured on synthetic data"), never a pass.
- expected numbers (`tests/expected/<flavour>.csv`, result columns): every result row, matched on
  KEY and PROTOCOL, with the tight absolute tolerance `compare.expected` (runs are deterministic on
  one CPU; CPUs differ in the last bits of float arithmetic). A row whose KEY matches but whose
  PROTOCOL differs is a FAIL naming the difference.

Status per cell, diff = ours - reference: PASS (|diff| within tolerance), FAIL (worse beyond it:
lower recall, higher error; for metrics without a better direction, the Table 5 side lengths, any
difference beyond it), IMPROVED (better beyond it), MISSING (in the reference, not in ours), NEW
(ours, not in the reference). All but PASS fail the comparison, so that the expected file is
updated on purpose (`snakemake update_expected`), with two exceptions: NEW against the paper (a
cell the paper leaves '-'), which is reported only, since the paper cannot be updated, and SPREAD.
A comparison of no cell at all fails too: it proves nothing.

SPREAD (only with `compare.spread_sd` = k): a FAIL or IMPROVED cell against the expected numbers that
lies within k standard deviations of its mean over the seeds of a seeds file (`spread_reference`:
tests/expected/<flavour>_seeds.csv). Another kind of CPU rounds differently, and over a full training
that is enough to train other models: their numbers then differ from the expected ones by about as
much as another seed's, which the exact comparison cannot tell from a regression.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Literal

import pandas as pd
from tabulate import tabulate

from cbev.config import checkout_path
from cbev.errors import ConfigError, DataError
from cbev.io import write_csv, write_text
from cbev.report.published import DEFAULT_PATH as PUBLISHED_PATH, load_published
from cbev.results import KEY_COLUMNS, RESULT_COLUMNS, read_results
from cbev.report.table_specs import CELL_FIELDS, METRICS, TABLES
from cbev.report.tables import compare_frame

KEY = KEY_COLUMNS
# Facts a number is only comparable under; config_hash is left out on purpose: a config change
# that moves no number (workers, checkpoint interval) must not fail the comparison.
PROTOCOL = ("r1p_convention", "labels", "seed", "data_source", "flavour")

STATUSES = ("FAIL", "MISSING", "IMPROVED", "NEW", "SPREAD", "PASS")   # report order: worst first
REPORT_COLUMNS = ("key", "ours", "reference", "diff", "tolerance", "status", "note")
CSV_COLUMNS = REPORT_COLUMNS + ("fails", "table") + KEY

# Kind of each metric: which tolerance of compare.paper applies (which direction is better: table_specs.METRICS).
METRIC_KINDS: dict[str, str] = {
    **{m: "recall" for m in ("r1", "r5", "r10", "r1p", "hit_rate")},
    **{m: "position_m" for m in ("mean_m", "median_m")},
    **{m: "orientation_deg" for m in ("mean_deg", "median_deg")},
    **{f"{e}_side_{s}_m": "side_m" for e in ("min", "max") for s in ("train", "test")},
}
# Float noise of a difference of two decimals (31.1 - 30.1 = 1.0000000000000036) is not a miss.
_SLACK = 1e-9

ReferenceKind = Literal["paper", "expected"]
EXPECTED_DIR = checkout_path("tests/expected")


@dataclass
class Comparison:
    """The outcome: one row per compared cell (CSV_COLUMNS), worst status first."""
    frame: pd.DataFrame
    reference: str
    kind: ReferenceKind

    @property
    def counts(self) -> dict[str, int]:
        return status_counts(self.frame)

    @property
    def failed(self) -> bool:
        return report_failed(self.frame)

    def summary(self) -> str:
        return f"{summary_line(self.frame)} against {self.reference}"


def higher_is_better(metric: str) -> bool | None:
    """True for recall, False for errors, None (no better value) for side lengths and unknowns."""
    known = METRICS.get(metric)
    return known.higher_is_better if known is not None else None


def status_of(diff: float, tolerance: float, better: bool | None) -> str:
    """PASS within tolerance, else IMPROVED in the good direction, else FAIL."""
    if abs(diff) <= tolerance + _SLACK * max(1.0, tolerance):
        return "PASS"
    if better is None:
        return "FAIL"
    return "IMPROVED" if (diff > 0) == better else "FAIL"


def read_result_files(paths: Iterable[str | Path]) -> pd.DataFrame:
    """Our rows from result CSVs, each row once (tables share rows); a row given two different
    values by two files is an error naming both."""
    frames = []
    for path in paths:
        frame = read_results(path)
        frame["source"] = str(path)
        frames.append(frame)
    if not frames:
        raise DataError("no result files given", key="--results")
    rows = _normalise(pd.concat(frames, ignore_index=True))
    rows = rows.drop_duplicates(list(KEY + PROTOCOL) + ["value"]).reset_index(drop=True)
    clash = rows.duplicated(list(KEY + PROTOCOL), keep=False)
    if clash.any():
        first = rows[clash].iloc[0]
        same = rows[clash & (rows[list(KEY + PROTOCOL)] == first[list(KEY + PROTOCOL)]).all(axis=1)]
        where = ", ".join(f"{v:g} in {s}" for v, s in zip(same["value"], same["source"]))
        raise DataError(f"one result row has different values: {where}", path=same["source"].iloc[-1],
                        key=_key_text(first))
    return rows


def _normalise(frame: pd.DataFrame) -> pd.DataFrame:
    """Key and protocol columns as str (seed 0 and '0' are one seed), value as float."""
    frame = frame.copy()
    for col in KEY + PROTOCOL:
        frame[col] = frame[col].astype(object).where(frame[col].notna(), "").astype(str)
    frame["value"] = frame["value"].astype(float)
    return frame


def _key_text(row) -> str:
    return "/".join(str(row[c]) or "-" for c in KEY)


def _record(key: str, ours: float, reference: float, tolerance: float, status: str, note: str,
            fails: bool, table: int | None, fields: dict) -> dict:
    diff = ours - reference if not (math.isnan(ours) or math.isnan(reference)) else math.nan
    return {"key": key, "ours": ours, "reference": reference, "diff": diff, "tolerance": tolerance,
            "status": status, "note": note, "fails": fails, "table": table,
            **{c: fields[c] for c in KEY}}


def _finish(records: list[dict]) -> pd.DataFrame:
    frame = pd.DataFrame.from_records(records, columns=list(CSV_COLUMNS))
    frame["table"] = frame["table"].astype("Int64")
    frame["fails"] = frame["fails"].astype(bool)
    rank = frame["status"].map({s: i for i, s in enumerate(STATUSES)})
    order = rank.sort_values(kind="stable").index   # stable: the natural order within a status
    return frame.loc[order].reset_index(drop=True)


def _shown(value: str) -> str:
    return value if value else "''"


def compare_expected(ours: pd.DataFrame, expected: pd.DataFrame, tolerance: float) -> pd.DataFrame:
    """Every row of either side, matched on KEY + PROTOCOL; sorted by key within a status."""
    on = list(KEY + PROTOCOL)
    ours = _normalise(ours)[on + ["value"]].rename(columns={"value": "ours"})
    ref = _normalise(expected)[on + ["value"]].rename(columns={"value": "reference"})
    merged = ours.merge(ref, on=on, how="outer", indicator=True)
    records = []
    for row in merged[merged["_merge"] == "both"].to_dict("records"):
        status = status_of(row["ours"] - row["reference"], tolerance, higher_is_better(row["metric"]))
        records.append(_record(_key_text(row), row["ours"], row["reference"], tolerance, status, "",
                               status != "PASS", None, row))
    # Unmatched rows whose KEY matches a row of the other side differ in protocol: pair them.
    numbered = {}
    for side, value in (("left_only", "ours"), ("right_only", "reference")):
        lone = merged.loc[merged["_merge"] == side, on + [value]]
        numbered[value] = lone.assign(_n=lone.groupby(list(KEY)).cumcount())
    pairs = numbered["ours"].merge(numbered["reference"], on=list(KEY) + ["_n"], how="outer",
                                   suffixes=("", "_ref"), indicator="_side")
    for row in pairs.to_dict("records"):
        if row["_side"] == "both":
            differs = [f"{c} {_shown(row[c])} (ours) vs {_shown(row[c + '_ref'])} (reference)"
                       for c in PROTOCOL if row[c] != row[c + "_ref"]]
            status, note = "FAIL", "protocol differs: " + "; ".join(differs)
        elif row["_side"] == "left_only":
            status, note = "NEW", "not in the reference"
        else:
            status, note = "MISSING", "not in our results"
        records.append(_record(_key_text(row), row["ours"], row["reference"], tolerance, status, note,
                               True, None, row))
    records.sort(key=lambda r: tuple(r[c] for c in KEY))
    return _finish(records)


def paper_tolerance(metric: str, tolerances: dict[str, float]) -> float:
    kind = METRIC_KINDS.get(metric)
    if kind not in tolerances:
        raise ConfigError(f"no tolerance for metric {metric!r} (kind {kind})", key="compare.paper")
    return float(tolerances[kind])


def compare_paper(ours: pd.DataFrame, published: pd.DataFrame, tolerances: dict[str, float]) -> pd.DataFrame:
    """Every cell of the paper's own rows in tables 1-7, in the paper's order within a status."""
    ours = _normalise(ours)
    real = ours[ours["data_source"] == "real"]
    other = ours[ours["data_source"] != "real"]
    records = []
    cell = ["table", *CELL_FIELDS]
    for number in sorted(TABLES):
        frame = compare_frame(number, real, published)
        if len(other):
            # A cell measured only on other (synthetic) data is shown and failed, not compared.
            elsewhere = compare_frame(number, other, published)[cell + ["ours"]]
            frame = frame.merge(elsewhere.rename(columns={"ours": "elsewhere"}), on=cell, how="left")
        else:
            frame["elsewhere"] = math.nan
        for row in frame.to_dict("records"):
            key = f"table {number}: {row['row']}; {row['column']}"
            tol = paper_tolerance(row["metric"], tolerances)
            ours_v, paper_v = float(row["ours"]), float(row["paper"])
            if math.isnan(paper_v):
                status, note, fails = "NEW", "the paper has no number here", False
            elif math.isnan(ours_v) and not math.isnan(row["elsewhere"]):
                sources = ", ".join(sorted(set(other["data_source"]) - {""}) or ["unlabelled"])
                ours_v, status, fails = float(row["elsewhere"]), "FAIL", True
                note = f"measured on {sources} data; the paper's numbers are for the real datasets"
            elif math.isnan(ours_v):
                status, note, fails = "MISSING", "not in our results", True
            else:
                status = status_of(ours_v - paper_v, tol, higher_is_better(row["metric"]))
                note, fails = "", status != "PASS"
            records.append(_record(key, ours_v, paper_v, tol, status, note, fails, number, row))
    return _finish(records)


def default_reference(flavour: str) -> Path:
    """The paper's numbers for flavour 'paper', else the committed tests/expected/<flavour>.csv."""
    return PUBLISHED_PATH if flavour == "paper" else EXPECTED_DIR / f"{flavour}.csv"


def reference_kind(path: str | Path) -> ReferenceKind:
    """'paper' for a file with the columns of published.csv, else 'expected' (result columns)."""
    path = Path(path)
    if not path.is_file():
        raise DataError("reference numbers not found (expected numbers are written by "
                        "`snakemake update_expected`)", path=path)
    try:
        columns = pd.read_csv(path, nrows=0).columns
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"unreadable CSV: {exc}", path=path) from None
    return "paper" if "table" in columns else "expected"


def spread_reference(flavour: str) -> Path:
    """The seeds file whose spread `compare.spread_sd` uses: tests/expected/<flavour>_seeds.csv (a seeds
    flavour's own file)."""
    name = flavour if flavour.endswith("_seeds") else f"{flavour}_seeds"
    return EXPECTED_DIR / f"{name}.csv"


def seed_spread(rows: pd.DataFrame, path: str | Path = "") -> pd.DataFrame:
    """Per KEY: mean, sd and number of seeds n, from a seeds run's aggregated rows (value = the mean,
    value_std, n_seeds: what `update_expected` writes for a run of several seeds)."""
    if "value_std" not in rows or "n_seeds" not in rows:
        raise DataError("holds no spread over seeds (columns value_std, n_seeds): expected numbers of a "
                        "seeds run written by `snakemake update_expected` have them", path=path, key="value_std")
    rows = _normalise(rows).drop_duplicates(list(KEY))
    sd = pd.to_numeric(rows["value_std"], errors="coerce")
    n = pd.to_numeric(rows["n_seeds"], errors="coerce").fillna(1)
    return pd.DataFrame({**{c: rows[c] for c in KEY}, "mean": rows["value"], "sd": sd, "n": n})


def apply_spread(frame: pd.DataFrame, spread: pd.DataFrame, sd_factor: float) -> pd.DataFrame:
    """FAIL / IMPROVED cells within sd_factor sd of their mean over at least two seeds become SPREAD
    (not a failure); cells whose seeds agree exactly (sd 0) keep the exact comparison."""
    merged = frame.merge(spread, on=list(KEY), how="left")
    near = (merged["status"].isin(["FAIL", "IMPROVED"]) & (merged["note"] == "") & (merged["n"] >= 2)
            & (merged["sd"] > 0) & ((merged["ours"] - merged["mean"]).abs() <= sd_factor * merged["sd"]))
    out = frame.copy()
    out.loc[near.to_numpy(), "status"] = "SPREAD"
    out.loc[near.to_numpy(), "fails"] = False
    out.loc[near.to_numpy(), "note"] = [
        f"within {sd_factor:g} sd of the mean over {int(n)} seeds, {m:.6g} +- {sd:.3g}"
        for m, sd, n in merged.loc[near, ["mean", "sd", "n"]].itertuples(index=False)]
    return _finish(out.to_dict("records"))


def compare_results(ours: pd.DataFrame, reference: str | Path, settings: dict,
                    spread: str | Path | None = None) -> Comparison:
    """Compare `ours` with the reference file; `settings` is config['compare']; `spread`, the seeds file
    that `settings['spread_sd']` applies to (against expected numbers only)."""
    kind = reference_kind(reference)
    if kind == "paper":
        frame = compare_paper(ours, load_published(reference), settings["paper"])
    else:
        frame = compare_expected(ours, read_results(reference), float(settings["expected"]))
        sd_factor = settings.get("spread_sd")
        if sd_factor is not None:
            if spread is None:
                raise ConfigError("needs a seeds file to take the spread from (--spread)", key="compare.spread_sd")
            if not Path(spread).is_file():
                raise DataError("seeds file for compare.spread_sd not found (a seeds run's "
                                "`snakemake update_expected` writes it)", path=spread)
            frame = apply_spread(frame, seed_spread(read_results(spread), spread), float(sd_factor))
    return Comparison(frame, str(reference), kind)


def status_counts(frame: pd.DataFrame) -> dict[str, int]:
    counts = frame["status"].value_counts()
    return {s: int(counts.get(s, 0)) for s in STATUSES}


def report_failed(frame: pd.DataFrame) -> bool:
    """Any failing cell, or no cell at all (an empty comparison proves nothing)."""
    return bool(frame["fails"].any()) or frame.empty


def summary_line(frame: pd.DataFrame) -> str:
    """'compare FAIL: 1 FAIL, 0 MISSING, ...' (PASS when nothing fails)."""
    verdict = "FAIL" if report_failed(frame) else "PASS"
    counts = ", ".join(f"{n} {s}" for s, n in status_counts(frame).items())
    return f"compare {verdict}: {counts}"


def _number(value: float, signed: bool = False) -> str:
    if pd.isna(value):
        return "-"
    return f"{value:+.6g}" if signed else f"{value:.10g}"


def _md(text: str) -> str:
    return str(text).replace("|", r"\|").replace("*", r"\*")


def render_markdown(comparison: Comparison) -> str:
    """Summary line, then one table row per cell: non-PASS first."""
    frame = comparison.frame
    what = ("the paper's numbers (real data)" if comparison.kind == "paper"
            else "the expected numbers (update them on purpose: `snakemake update_expected`)")
    failing = "FAIL, MISSING and IMPROVED fail" + (
        "; NEW (a cell the paper leaves '-') is reported only" if comparison.kind == "paper"
        else ", and so does NEW; SPREAD (within the seeds' spread, compare.spread_sd) is reported only")
    body = [[_md(r.key), _number(r.ours), _number(r.reference), _number(r.diff, signed=True),
             f"{r.tolerance:g}", r.status, _md(r.note)] for r in frame.itertuples(index=False)]
    table = tabulate(body, headers=list(REPORT_COLUMNS), tablefmt="github", disable_numparse=True,
                     colalign=("left", "right", "right", "right", "right", "left", "left"))
    return (f"**{comparison.summary()}**\n\n"
            f"Reference: {what}. diff = ours - reference; {failing}.\n\n{table}\n")


def write_report(comparison: Comparison, out_md: str | Path, out_csv: str | Path) -> None:
    """The Markdown and CSV report, each complete or absent."""
    write_text(out_md, render_markdown(comparison))
    write_csv(comparison.frame, out_csv, float_format="%.10g")


def read_report(path: str | Path) -> pd.DataFrame:
    """A compare.csv written by write_report."""
    try:
        frame = pd.read_csv(path, keep_default_na=False, dtype={"status": str, "fails": str})
    except FileNotFoundError:
        raise DataError("comparison report not found", path=path) from None
    for col in ("status", "fails"):
        if col not in frame.columns:
            raise DataError(f"comparison report lacks column {col}", path=path, key=col)
    frame["fails"] = frame["fails"].map({"True": True, "False": False})
    if frame["fails"].isna().any():
        raise DataError("column fails must be True or False", path=path, key="fails")
    return frame


def expected_rows(ours: pd.DataFrame, flavour: str) -> pd.DataFrame:
    """Our rows as an expected file: result columns (and, from a run of several seeds, value_std and
    n_seeds: the spread `compare.spread_sd` uses), one row per result, sorted by key."""
    if flavour == "paper":
        raise ConfigError("the paper's numbers are not updated from runs (results/published.csv "
                          "is transcribed from the paper)", key="flavour")
    ours = _normalise(ours)
    wrong = ours[ours["flavour"] != flavour]
    if len(wrong):
        first = wrong.iloc[0]
        raise DataError(f"rows of flavour {first['flavour']!r}, not {flavour!r}: expected numbers "
                        "come from a run of their own flavour", path=first.get("source"), key="flavour")
    rows = ours.drop_duplicates(list(KEY + PROTOCOL))
    spread = [c for c in ("value_std", "n_seeds")
              if c in rows and pd.to_numeric(rows[c], errors="coerce").notna().any()]
    return rows.sort_values(list(KEY + PROTOCOL), kind="stable")[RESULT_COLUMNS + spread].reset_index(drop=True)


def write_expected(ours: pd.DataFrame, flavour: str, path: str | Path) -> pd.DataFrame:
    """Rewrite an expected file from our rows; return the rows written."""
    rows = expected_rows(ours, flavour)
    write_csv(rows, path, float_format="%.10g")
    return rows
