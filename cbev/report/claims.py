"""The paper's claims, checked against our result rows: HOLDS, FAILS or N/A for each.

A claim is data (`Claim`): an id, the paper's table behind it, its text, the cells it compares and
the kind of comparison. A cell is one number of our results, named as the table renderer names it
(`table_specs`): a paper table whose own row (method, variant) gives the variants of our results
accepted for it, in order of preference (the default run '' also fills the rows stride 8, with
prior, k = 100 and 0 m where no run carries those names; evaluation names the default run's rows
after the configured stride, k and distance too). One evaluator serves every claim: a new claim is
one more entry of `CLAIMS`.

Each kind of comparison reduces the cells' values to one statistic and a margin that is positive
where the claim holds:

- above / at_least: a - b, > 0 / >= 0;
- gain_above: (a1 - b1) - (a2 - b2) > 0 (one gain larger than another);
- below_fraction: a / b < t (t a config threshold);
- below: a < t;
- relative_change_below: |a - b| / b < t.

With one seed the plain comparison decides. With several, the statistic is computed per seed
(pairing the cells' values by seed) and the claim holds only where the mean margin exceeds
`sd_factor` times the statistic's standard deviation over the seeds (at least that many for
at_least). A claim lacking any cell, or whose cells were measured on different seeds, is N/A,
never HOLDS. Rows aggregated over seeds (`results/data/tableN.csv` of a several-seed run: seed
'0,1,2') cannot be paired: such a cell is N/A unless the per-seed rows (`results/eval/...`) are given
too, which the workflow does.

The thresholds are config `claims` (position_fraction_of_centre, heading_deg,
mindist_relative_change, sd_factor).
"""
from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import pandas as pd
from tabulate import tabulate

from cbev.errors import ConfigError, DataError
from cbev.io import write_csv, write_text
from cbev.report.compare import read_result_files
from cbev.report.table_specs import METRICS, TABLES
from cbev.results import KEY_COLUMNS

STATUSES = ("HOLDS", "FAILS", "N/A")
KEY = KEY_COLUMNS
MAX_CELLS = 4
CSV_COLUMNS = (("id", "table", "status", "text", "numbers", "statistic", "value", "sd", "holds_if",
                "threshold", "n_seeds", "seeds", "note")
               + tuple(f"cell{i}_{f}" for i in range(1, MAX_CELLS + 1) for f in ("key", "value", "sd")))
THRESHOLDS = ("position_fraction_of_centre", "heading_deg", "mindist_relative_change")
# Float noise of differences of 4-decimal numbers (31.1 - 30.1 = 1.0000000000000036) decides nothing.
_SLACK = 1e-9


@dataclass(frozen=True)
class Cell:
    """One number of our results; `table` and (method, variant) name the paper's row whose accepted
    variants are looked up (a method without a row, the centre guess, takes `variant` alone)."""
    table: int
    method: str
    variant: str
    dataset: str
    split: str
    orientation: str
    metric: str

    def variants(self) -> tuple[str, ...]:
        for group in TABLES[self.table].groups:
            for row in group.rows:
                if row.own and row.key.get("method") == self.method and row.key.get("variant") == self.variant:
                    return row.accepted_variants
        return (self.variant,)

    def key(self, variant: str) -> tuple[str, ...]:
        return (self.dataset, self.split, self.orientation, self.method, variant, self.metric)


@dataclass(frozen=True)
class Kind:
    """A kind of comparison: the statistic of the cells' values (one seed), the margin (> 0 where the
    claim holds), whether a zero margin holds, and how the statistic and rule read."""
    n_cells: int
    statistic: Callable[[list[float]], float]
    margin: Callable[[float, float | None], float]
    strict: bool
    name: str                                     # the statistic, in words
    holds_if: Callable[[float | None], str]       # the rule, e.g. '> 0', '< 0.333'


def _ratio(a: float, b: float) -> float:
    return a / b if b else math.inf


KINDS: dict[str, Kind] = {
    "above": Kind(2, lambda v: v[0] - v[1], lambda s, t: s, True, "difference", lambda t: "> 0"),
    "at_least": Kind(2, lambda v: v[0] - v[1], lambda s, t: s, False, "difference", lambda t: ">= 0"),
    "gain_above": Kind(4, lambda v: (v[0] - v[1]) - (v[2] - v[3]), lambda s, t: s, True,
                       "difference of gains", lambda t: "> 0"),
    "below_fraction": Kind(2, lambda v: _ratio(v[0], v[1]), lambda s, t: t - s, True, "ratio",
                           lambda t: f"< {t:g}"),
    "below": Kind(1, lambda v: v[0], lambda s, t: t - s, True, "value", lambda t: f"< {t:g}"),
    "relative_change_below": Kind(2, lambda v: _ratio(abs(v[0] - v[1]), abs(v[1])), lambda s, t: t - s,
                                  True, "relative change", lambda t: f"< {t:g}"),
}


@dataclass(frozen=True)
class Claim:
    """One claim of the paper. `text` may name the threshold as {t}; `labels` name the compared
    sides in the numbers column (one per cell, or per gain for gain_above)."""
    id: str
    table: int
    text: str
    kind: str
    cells: tuple[Cell, ...]
    labels: tuple[str, ...]
    threshold: str | None = None      # key of config `claims`

    def __post_init__(self) -> None:
        kind = KINDS[self.kind]
        if len(self.cells) != kind.n_cells:
            raise ValueError(f"claim {self.id}: {self.kind} compares {kind.n_cells} cells, got {len(self.cells)}")
        if (self.threshold is None) != (self.kind in ("above", "at_least", "gain_above")):
            raise ValueError(f"claim {self.id}: a threshold is needed exactly for the threshold kinds")


# ---------------------------------------------------------------- the claims of the paper

AREAS = (("same", "same-area"), ("cross", "cross-area"))
ORIENTATIONS = (("known", "known orientation"), ("unknown", "unknown orientation"))
CV_DATASETS = (("cvusa", "main", "CVUSA"), ("cvact", "val", "CVACT-Val"), ("cvact", "test", "CVACT-Test"))
CROSS = (("cvusa->cvact", "val", "CVUSA → CVACT", "cvusa_cvact"),
         ("cvact->cvusa", "main", "CVACT → CVUSA", "cvact_cvusa"))


def _r1(table: int, method: str, dataset: str, split: str, orientation: str, variant: str = "") -> Cell:
    return Cell(table, method, variant, dataset, split, orientation, "r1")


def _gains(table: int, left: tuple[str, str, str], right: tuple[str, str, str]) -> tuple[Cell, ...]:
    """The cells of 'C-BEV's R@1 gain over the baseline larger at `left` than at `right`'
    ((dataset, split, orientation) each)."""
    return tuple(_r1(table, m, *side) for side in (left, right) for m in ("cbev", "baseline"))


def _table1() -> list[Claim]:
    out = []
    for split, area in AREAS:
        for o, orient in ORIENTATIONS:
            out.append(Claim(f"t1_cbev_above_baseline_{split}_{o}", 1,
                             f"C-BEV's R@1 above the baseline's (VIGOR {area}, {orient})", "above",
                             (_r1(1, "cbev", "vigor", split, o), _r1(1, "baseline", "vigor", split, o)),
                             ("C-BEV", "baseline")))
    for o, orient in ORIENTATIONS:
        out.append(Claim(f"t1_gain_cross_above_same_{o}", 1,
                         f"R@1 gain of C-BEV over the baseline larger cross-area than same-area ({orient})",
                         "gain_above", _gains(1, ("vigor", "cross", o), ("vigor", "same", o)),
                         ("cross-area", "same-area")))
    for split, area in AREAS:
        out.append(Claim(f"t1_gain_unknown_above_known_{split}", 1,
                         f"R@1 gain of C-BEV over the baseline larger with unknown than with known "
                         f"orientation (VIGOR {area})", "gain_above",
                         _gains(1, ("vigor", split, "unknown"), ("vigor", split, "known")),
                         ("unknown", "known")))
    return out


def _table2() -> list[Claim]:
    out = []
    for dataset, split, name in CV_DATASETS:
        for o, orient in ORIENTATIONS:
            out.append(Claim(f"t2_cbev_at_least_baseline_{dataset}_{split}_{o}", 2,
                             f"C-BEV's R@1 at least the baseline's ({name}, {orient})", "at_least",
                             (_r1(2, "cbev", dataset, split, o), _r1(2, "baseline", dataset, split, o)),
                             ("C-BEV", "baseline")))
    for dataset, split, name in CV_DATASETS:
        out.append(Claim(f"t2_gain_unknown_above_known_{dataset}_{split}", 2,
                         f"R@1 gain of C-BEV over the baseline larger with unknown than with known "
                         f"orientation ({name})", "gain_above",
                         _gains(2, (dataset, split, "unknown"), (dataset, split, "known")),
                         ("unknown", "known")))
    return out


def _table3() -> list[Claim]:
    out = []
    for split, area in AREAS:
        base = _r1(3, "baseline", "vigor", split, "known")
        for stride in (4, 8, 16):
            out.append(Claim(f"t3_stride{stride}_above_baseline_{split}", 3,
                             f"C-BEV's R@1 at stride {stride} above the baseline's (VIGOR {area}, known orientation)",
                             "above", (_r1(3, "cbev", "vigor", split, "known", f"stride{stride}"), base),
                             (f"C-BEV stride {stride}", "baseline")))
        out.append(Claim(f"t3_prior_raises_r1_{split}", 3,
                         f"the stage-1 prior raises C-BEV's R@1 (VIGOR {area}, known orientation)", "above",
                         (_r1(3, "cbev", "vigor", split, "known", "prior"),
                          _r1(3, "cbev", "vigor", split, "known", "noprior")),
                         ("with prior", "without")))
        for low, high in ((10, 100), (100, 1000)):
            out.append(Claim(f"t3_k{low}_to_k{high}_{split}", 3,
                             f"C-BEV's R@1 does not fall from k = {low} to k = {high} "
                             f"(VIGOR {area}, known orientation)",
                             "at_least", (_r1(3, "cbev", "vigor", split, "known", f"k{high}"),
                                          _r1(3, "cbev", "vigor", split, "known", f"k{low}")),
                             (f"k = {high}", f"k = {low}")))
    return out


def _table4() -> list[Claim]:
    out = []
    for split, area in AREAS:
        for o, orient in ORIENTATIONS:
            out.append(Claim(f"t4_position_below_centre_{split}_{o}", 4,
                             "C-BEV's median position error below {t} x the centre guess's "
                             f"(VIGOR {area}, {orient})", "below_fraction",
                             (Cell(4, "cbev", "", "vigor", split, o, "median_m"),
                              Cell(4, "centre_guess", "", "vigor", split, o, "median_m")),
                             ("C-BEV", "centre guess"), "position_fraction_of_centre"))
    for split, area in AREAS:
        out.append(Claim(f"t4_heading_below_{split}", 4,
                         "C-BEV's median heading error below {t} deg " f"(VIGOR {area}, unknown orientation)",
                         "below", (Cell(4, "cbev", "", "vigor", split, "unknown", "median_deg"),),
                         ("C-BEV",), "heading_deg"))
    return out


def _table6() -> list[Claim]:
    out = []
    for dataset, split, name, tag in CROSS:
        for o, orient in ORIENTATIONS:
            out.append(Claim(f"t6_cbev_star_above_baseline_star_{tag}_{o}", 6,
                             f"C-BEV*'s R@1 above baseline*'s ({name}, {orient})", "above",
                             (_r1(6, "cbev", dataset, split, o, "metric19"),
                              _r1(6, "baseline", dataset, split, o, "metric19")),
                             ("C-BEV*", "baseline*")))
    for dataset, split, name, tag in CROSS:
        for o, orient in ORIENTATIONS:
            out.append(Claim(f"t6_baseline_star_above_baseline_{tag}_{o}", 6,
                             f"baseline*'s R@1 above the baseline's: a common metric pixel size helps "
                             f"({name}, {orient})", "above",
                             (_r1(6, "baseline", dataset, split, o, "metric19"),
                              _r1(6, "baseline", dataset, split, o)),
                             ("baseline*", "baseline")))
    return out


def _table7() -> list[Claim]:
    return [Claim(f"t7_mindist50_median_{split}_{o}", 7,
                  "a 50 m minimum distance changes C-BEV's median position error by less than {t} x "
                  f"its value at 0 m (VIGOR {area}, {orient})", "relative_change_below",
                  (Cell(7, "cbev", "mindist50", "vigor", split, o, "median_m"),
                   Cell(7, "cbev", "mindist0", "vigor", split, o, "median_m")),
                  ("50 m", "0 m"), "mindist_relative_change")
            for split, area in AREAS for o, orient in ORIENTATIONS]


CLAIMS: tuple[Claim, ...] = tuple(_table1() + _table2() + _table3() + _table4() + _table6() + _table7())


# ---------------------------------------------------------------- evaluation

@dataclass
class _Values:
    """A cell's numbers: per seed, or (aggregated rows only) the seeds they were averaged over."""
    variant: str
    per_seed: dict[str, float]
    aggregated: str = ""


def _index(rows: pd.DataFrame) -> tuple[dict, dict]:
    """(per-seed values, aggregated seed lists) by cell key; one cell and seed with two different
    values (two protocols, flavours or runs) is an error naming the cell."""
    missing = [c for c in (*KEY, "value", "seed") if c not in rows.columns]
    if missing:
        raise DataError(f"result rows lack column(s) {', '.join(missing)}", key=missing[0])
    rows = rows.copy()
    for col in (*KEY, "seed"):
        rows[col] = rows[col].astype(object).where(rows[col].notna(), "").astype(str)
    rows["value"] = pd.to_numeric(rows["value"], errors="coerce")
    rows = rows[rows["value"].notna()]
    per_seed: dict[tuple, dict[str, float]] = {}
    aggregated: dict[tuple, str] = {}
    for record in rows.to_dict("records"):
        key = tuple(record[c] for c in KEY)
        seed, value = record["seed"], float(record["value"])
        if "," in seed:
            aggregated[key] = seed
            continue
        seeds = per_seed.setdefault(key, {})
        if seed in seeds and seeds[seed] != value:
            where = record.get("source")
            raise DataError(f"two different results for one cell and seed {seed} ({seeds[seed]:g} and "
                            f"{value:g}); give the rows of one run", path=where,
                            key="/".join(v or "-" for v in key))
        seeds[seed] = value
    return per_seed, aggregated


def _lookup(cell: Cell, per_seed: dict, aggregated: dict) -> _Values | None:
    """The first accepted variant with any rows (per-seed rows before means over seeds)."""
    for variant in cell.variants():
        key = cell.key(variant)
        if key in per_seed:
            return _Values(variant, per_seed[key])
        if key in aggregated:
            return _Values(variant, {}, aggregated[key])
    return None


def _cell_text(cell: Cell, variant: str) -> str:
    return "/".join(v or "-" for v in cell.key(variant))


def _mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value; NaN where a value is not finite, e.g.
    a ratio to zero, so that such a claim fails)."""
    if not values:
        return math.nan, math.nan
    if not all(math.isfinite(v) for v in values):
        return statistics.fmean(values), math.nan
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def _decides(kind: Kind, margins: list[float], stat_sd: float, sd_factor: float) -> bool:
    """One seed: the margin's sign. Several: the mean margin beyond sd_factor sd of the statistic."""
    if not all(math.isfinite(m) for m in margins):
        return False
    mean = statistics.fmean(margins)
    bound = sd_factor * stat_sd if len(margins) > 1 else 0.0
    return mean > bound + _SLACK if kind.strict else mean >= bound - _SLACK


def _seed_order(seeds: Iterable[str]) -> list[str]:
    return sorted(seeds, key=lambda s: (not s.isdigit(), int(s) if s.isdigit() else 0, s))


def evaluate_claim(claim: Claim, per_seed: dict, aggregated: dict, settings: dict) -> dict:
    """One record of CSV_COLUMNS for `claim`."""
    kind = KINDS[claim.kind]
    threshold = None if claim.threshold is None else float(settings[claim.threshold])
    text = claim.text.replace("{t}", f"{threshold:g}" if threshold is not None else "")
    record = {c: "" for c in CSV_COLUMNS}
    record.update(id=claim.id, table=claim.table, text=text, statistic=kind.name,
                  holds_if=kind.holds_if(threshold), threshold=math.nan if threshold is None else threshold,
                  value=math.nan, sd=math.nan, n_seeds=0, status="N/A")
    found = [_lookup(c, per_seed, aggregated) for c in claim.cells]
    for i, (cell, values) in enumerate(zip(claim.cells, found), start=1):
        record[f"cell{i}_key"] = _cell_text(cell, values.variant if values else cell.variant)
        record[f"cell{i}_value"], record[f"cell{i}_sd"] = _mean_sd(list(values.per_seed.values()) if values else [])
    for i in range(len(claim.cells) + 1, MAX_CELLS + 1):
        record[f"cell{i}_value"] = record[f"cell{i}_sd"] = math.nan
    absent = [_cell_text(c, c.variant) for c, v in zip(claim.cells, found) if v is None]
    if absent:
        record["note"] = "no result for " + ", ".join(absent)
        record["numbers"] = "-"
        return record
    pooled = [v for v in found if not v.per_seed]
    if pooled:
        record["note"] = (f"only means over seeds {pooled[0].aggregated} (not pairable): give the per-seed "
                          "results (results/eval/.../seedN.csv) too")
        record["numbers"] = "-"
        return record
    seed_sets = [frozenset(v.per_seed) for v in found]
    if len(set(seed_sets)) > 1:
        record["note"] = "the cells were measured on different seeds: " + "; ".join(
            ",".join(_seed_order(s)) for s in seed_sets)
        record["numbers"] = "-"
        return record
    seeds = _seed_order(seed_sets[0])
    stats = [kind.statistic([v.per_seed[s] for v in found]) for s in seeds]
    margins = [kind.margin(s, threshold) for s in stats]
    mean, sd = _mean_sd(stats)
    factor = float(settings["sd_factor"])
    record.update(value=mean, sd=sd, n_seeds=len(seeds), seeds=",".join(seeds),
                  status="HOLDS" if _decides(kind, margins, sd, factor) else "FAILS",
                  numbers=_numbers(claim, kind, found, seeds, threshold))
    if len(seeds) > 1:
        record["note"] = f"holds only where the mean margin exceeds {factor:g} sd over {len(seeds)} seeds"
    return record


def _fmt(values: list[float], decimals: int, unit: str = "", sign: bool = False) -> str:
    mean, sd = _mean_sd(values)
    text = f"{mean:{'+' if sign else ''}.{decimals}f}"
    if len(values) > 1:
        text += f" ± {sd:.{decimals}f}"
    return text + unit


def _numbers(claim: Claim, kind: Kind, found: list[_Values], seeds: list[str], threshold: float | None) -> str:
    """The cells' values (mean ± sd over seeds) and the statistic, e.g. 'C-BEV 31.20 vs baseline 12.00 (+19.20)'."""
    metric = METRICS[claim.cells[0].metric]
    places = metric.decimals
    unit = {"%": "", "m": " m", "deg": "°"}[metric.unit]
    vals = [[v.per_seed[s] for s in seeds] for v in found]
    stat = [kind.statistic([v[i] for v in vals]) for i in range(len(seeds))]
    n = f", {len(seeds)} seeds" if len(seeds) > 1 else ""
    if claim.kind in ("above", "at_least"):
        return (f"{claim.labels[0]} {_fmt(vals[0], places, unit)} vs {claim.labels[1]} "
                f"{_fmt(vals[1], places, unit)} ({_fmt(stat, places, sign=True)}{n})")
    if claim.kind == "gain_above":
        gains = [[a - b for a, b in zip(vals[j], vals[j + 1])] for j in (0, 2)]
        return (f"gain {claim.labels[0]} {_fmt(gains[0], places, sign=True)} "
                f"({_fmt(vals[0], places)} - {_fmt(vals[1], places)}) vs {claim.labels[1]} "
                f"{_fmt(gains[1], places, sign=True)} ({_fmt(vals[2], places)} - {_fmt(vals[3], places)}) "
                f"({_fmt(stat, places, sign=True)}{n})")
    if claim.kind == "below_fraction":
        return (f"{claim.labels[0]} {_fmt(vals[0], places, unit)} vs {claim.labels[1]} "
                f"{_fmt(vals[1], places, unit)}: {_fmt(stat, 3)} of it (threshold {threshold:g}{n})")
    if claim.kind == "below":
        return f"{claim.labels[0]} {_fmt(vals[0], places, unit)} (threshold {threshold:g}{unit}{n})"
    if claim.kind == "relative_change_below":
        return (f"{claim.labels[0]} {_fmt(vals[0], places, unit)} vs {claim.labels[1]} "
                f"{_fmt(vals[1], places, unit)}: relative change {_fmt(stat, 3)} (threshold {threshold:g}{n})")
    raise ValueError(f"no numbers format for kind {claim.kind!r}")


def check_settings(settings: dict) -> dict:
    """config `claims`, checked for the keys the claims use."""
    for key in (*THRESHOLDS, "sd_factor"):
        if key not in settings:
            raise ConfigError("missing threshold", key=f"claims.{key}")
    return settings


def evaluate_claims(rows: pd.DataFrame, settings: dict, claims: Iterable[Claim] = CLAIMS) -> pd.DataFrame:
    """One row per claim (CSV_COLUMNS), in the order of `claims`."""
    settings = check_settings(settings)
    per_seed, aggregated = _index(rows)
    records = [evaluate_claim(c, per_seed, aggregated, settings) for c in claims]
    frame = pd.DataFrame.from_records(records, columns=list(CSV_COLUMNS))
    frame["table"] = frame["table"].astype(int)
    frame["n_seeds"] = frame["n_seeds"].astype(int)
    return frame


def status_counts(frame: pd.DataFrame) -> dict[str, int]:
    counts = frame["status"].value_counts()
    return {s: int(counts.get(s, 0)) for s in STATUSES}


def summary_line(frame: pd.DataFrame) -> str:
    """'claims: 20 HOLDS, 10 FAILS, 17 N/A (47 claims)'."""
    counts = ", ".join(f"{n} {s}" for s, n in status_counts(frame).items())
    return f"claims: {counts} ({len(frame)} claims)"


def _md(text: str) -> str:
    return str(text).replace("|", r"\|").replace("*", r"\*")


def _provenance(rows: pd.DataFrame | None) -> str:
    if rows is None or "data_source" not in rows:
        return ""
    sources = sorted(set(rows["data_source"].astype(str)) - {""})
    flavours = sorted(set(rows["flavour"].astype(str)) - {""}) if "flavour" in rows else []
    where = f" (config flavour {', '.join(flavours)})" if flavours else ""
    if "synthetic" in sources:
        return (f"Our numbers were measured on the embedded synthetic world{where}, not on the real "
                "datasets the paper's claims are about.\n\n")
    return f"Our numbers were measured on {', '.join(sources) or 'unlabelled'} data{where}.\n\n" if sources else ""


def render_markdown(frame: pd.DataFrame, settings: dict, rows: pd.DataFrame | None = None) -> str:
    """Summary line, what decides, then one row per claim."""
    body = [[r.id, str(r.table), _md(r.text), _md(r.numbers) + (f" ({_md(r.note)})" if r.status == "N/A" else ""),
             r.status] for r in frame.itertuples(index=False)]
    table = tabulate(body, headers=["claim", "table", "claim of the paper", "numbers (ours)", "status"],
                     tablefmt="github", disable_numparse=True)
    rule = (f"With one seed the plain comparison decides; with several, the statistic is computed per seed "
            f"(paired by seed) and a claim holds only where its mean margin exceeds "
            f"{float(settings['sd_factor']):g} standard deviations over the seeds. N/A: a number it needs "
            "is missing. Recall in %, errors in m and degrees; 'gain' = C-BEV's R@1 minus the baseline's.")
    return f"**{summary_line(frame)}**\n\n{_provenance(rows)}{rule}\n\n{table}\n"


def read_claim_inputs(paths: Iterable[str | Path]) -> pd.DataFrame:
    """Our result rows from result CSVs, each once (tables share rows); a missing column, or one row
    given two values by two files, is an error naming the file."""
    return read_result_files(paths)


def write_claims(rows: pd.DataFrame, settings: dict, out_md: str | Path, out_csv: str | Path) -> pd.DataFrame:
    """Evaluate every claim on `rows`; write the Markdown and CSV reports (each complete or absent)."""
    frame = evaluate_claims(rows, settings)
    write_text(out_md, render_markdown(frame, settings, rows))
    write_csv(frame, out_csv, float_format="%.6g")
    return frame
