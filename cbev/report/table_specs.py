"""The layout of the paper's tables 1-7 as data: row groups, rows, columns, metrics.

A cell's key is the union of its row group's, row's and column's keys and names one row of
`results/published.csv` (without `table`) or one row of our results: method, dataset, split,
orientation, variant, metric. Rows and columns are listed in the paper's order.

Rows are either the paper's own method (`own=True`: baseline, cbev, and the dataset facts of
Table 5 under method 'data'), for which a rendering with our results shows the paper's row and our
measured row, or another work's published row. `ours_variants` lists the variants of our results
accepted for an own row, in order of preference: the default configuration ('') is stride 8, with
the stage-1 prior, k = 100 candidates and no minimum distance to negatives, so it also fills the
rows 'Stride 8', 'With', 'k=100' (Table 3) and '0m' (Table 7) when no run carries those names.

Table 6's cross-dataset columns name the benchmark of the target dataset as split:
CVUSA -> CVACT is tested on CVACT-Val ('val'), CVACT -> CVUSA on the CVUSA benchmark ('main').
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Literal

# Fields that name one cell of a table (with `table`, the key of a published.csv row).
CELL_FIELDS = ("method", "dataset", "split", "orientation", "variant", "metric")


@dataclass(frozen=True)
class Metric:
    name: str
    label: str                      # leaf column header
    unit: str                       # '%', 'm', 'deg'
    higher_is_better: bool | None   # None: no better value (dataset facts), never bold
    decimals: int


METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("r1", "R@1", "%", True, 2),
    Metric("r5", "R@5", "%", True, 2),
    Metric("r10", "R@10", "%", True, 2),
    Metric("r1p", "R@1%", "%", True, 2),
    Metric("hit_rate", "Hit rate", "%", True, 2),
    Metric("mean_m", "Mean (m)", "m", False, 2),
    Metric("median_m", "Median (m)", "m", False, 2),
    Metric("mean_deg", "Mean (°)", "deg", False, 2),
    Metric("median_deg", "Median (°)", "deg", False, 2),
    Metric("min_side_train_m", "Min.", "m", None, 1),
    Metric("max_side_train_m", "Max.", "m", None, 1),
    Metric("min_side_test_m", "Min.", "m", None, 1),
    Metric("max_side_test_m", "Max.", "m", None, 1),
)}


@dataclass(frozen=True)
class Column:
    groups: tuple[str, ...]         # header labels above the leaf, top level first
    key: dict[str, str]             # fields fixed by the column (always includes 'metric')

    @property
    def metric(self) -> Metric:
        return METRICS[self.key["metric"]]

    @property
    def header(self) -> tuple[str, ...]:
        """All header levels, top first, ending with the metric's label."""
        return self.groups + (self.metric.label,)


@dataclass(frozen=True)
class Row:
    label: str                      # the paper's label (unicode: † for polar, → for cross-dataset)
    key: dict[str, str]             # method, variant and, for Table 5, dataset and split
    own: bool = False
    ours_variants: tuple[str, ...] = ()   # accepted variants of our results; empty: the row's own variant
    block: int = 0                  # sub-block within the group (dashed rule in the paper)

    @property
    def accepted_variants(self) -> tuple[str, ...]:
        return self.ours_variants or (self.key["variant"],)


@dataclass(frozen=True)
class RowGroup:
    label: str                      # '' = no header row
    key: dict[str, str]
    rows: tuple[Row, ...]


@dataclass(frozen=True)
class TableSpec:
    number: int
    paper_label: str                # \label of the table in paper.tex
    title: str
    columns: tuple[Column, ...]
    groups: tuple[RowGroup, ...]
    bold_scope: Literal["group", "table", "none"]   # where the best value per column is looked for
    stub: str = ""                  # header of the label column

    def cells(self) -> Iterator[tuple[RowGroup, Row, Column, dict[str, str]]]:
        """Every cell in reading order with its key (the fields of CELL_FIELDS)."""
        for group in self.groups:
            for row in group.rows:
                for column in self.columns:
                    yield group, row, column, cell_key(group, row, column)


def cell_key(group: RowGroup, row: Row, column: Column) -> dict[str, str]:
    """Merge the three partial keys; a field fixed twice must agree."""
    key: dict[str, str] = {}
    for part in (group.key, row.key, column.key):
        for name, value in part.items():
            if name in key and key[name] != value:
                raise ValueError(f"conflicting {name}: {key[name]!r} vs {value!r}")
            key[name] = value
    missing = [name for name in CELL_FIELDS if name not in key]
    if missing:
        raise ValueError(f"cell key lacks {missing}")
    return {name: key[name] for name in CELL_FIELDS}


def _other(label: str, method: str, variant: str = "", block: int = 0) -> Row:
    return Row(label, {"method": method, "variant": variant}, own=False, block=block)


def _own(label: str, method: str, variant: str = "", fallback: tuple[str, ...] = (),
         block: int = 0, **key: str) -> Row:
    ours = (variant, *fallback) if fallback else ()
    return Row(label, {"method": method, "variant": variant, **key}, own=True,
               ours_variants=ours, block=block)


def _columns(areas: tuple[tuple[tuple[str, ...], dict[str, str]], ...],
             metrics: tuple[str, ...]) -> tuple[Column, ...]:
    return tuple(Column(groups, {**key, "metric": m}) for groups, key in areas for m in metrics)


RECALL = ("r1", "r5", "r10", "r1p")
POSE_KNOWN = ("mean_m", "median_m")
POSE_UNKNOWN = ("mean_m", "mean_deg", "median_m", "median_deg")

VIGOR_AREAS = (
    (("Same-area",), {"dataset": "vigor", "split": "same"}),
    (("Cross-area",), {"dataset": "vigor", "split": "cross"}),
)


def _pose_columns() -> tuple[Column, ...]:
    known = tuple(((("Known orientation",) + g), {**k, "orientation": "known"}) for g, k in VIGOR_AREAS)
    unknown = tuple(((("Unknown orientation",) + g), {**k, "orientation": "unknown"}) for g, k in VIGOR_AREAS)
    return _columns(known, POSE_KNOWN) + _columns(unknown, POSE_UNKNOWN)


KNOWN = {"orientation": "known"}
UNKNOWN = {"orientation": "unknown"}

TABLE1 = TableSpec(
    1, "tab:vigor-recall", "Top-k recall (%) on VIGOR.",
    columns=_columns(VIGOR_AREAS, RECALL),
    groups=(
        RowGroup("Known orientation", KNOWN, (
            _other("SAFA", "SAFA"), _other("TransGeo", "TransGeo"), _other("SAIG", "SAIG"),
            _other("Sample4Geo", "Sample4Geo"), _own("Baseline", "baseline"), _own("C-BEV", "cbev"))),
        RowGroup("Unknown orientation", UNKNOWN, (
            _other("TransGeo", "TransGeo"), _own("Baseline", "baseline"), _own("C-BEV", "cbev"))),
    ),
    bold_scope="group",
)

TABLE2 = TableSpec(
    2, "tab:cv-recall", "Top-k recall (%) on CVUSA and CVACT († = polar transform of the aerial).",
    columns=_columns((
        (("CVUSA",), {"dataset": "cvusa", "split": "main"}),
        (("CVACT-Val",), {"dataset": "cvact", "split": "val"}),
        (("CVACT-Test",), {"dataset": "cvact", "split": "test"}),
    ), RECALL),
    groups=(
        RowGroup("Known orientation", KNOWN, (
            _other("SAFA†", "SAFA", "polar"), _other("DSM", "DSM"), _other("LPN", "LPN"),
            _other("TransGeo", "TransGeo"), _other("GeoDTR", "GeoDTR"),
            _other("GeoDTR†", "GeoDTR", "polar"), _other("SAIG", "SAIG"),
            _other("SAIG†", "SAIG", "polar"), _other("Sample4Geo", "Sample4Geo"),
            _own("Baseline", "baseline"), _own("C-BEV", "cbev"))),
        RowGroup("Unknown orientation", UNKNOWN, (
            _other("DSM", "DSM"), _own("Baseline", "baseline"), _own("C-BEV", "cbev"))),
    ),
    bold_scope="group",
)

TABLE3 = TableSpec(
    3, "tab:ablation-retrieval", "Retrieval ablations (top-k recall, %) on VIGOR, known orientation.",
    columns=_columns(tuple((g, {**k, "orientation": "known"}) for g, k in VIGOR_AREAS), ("r1", "r5")),
    groups=(
        RowGroup("", {}, (_own("Baseline", "baseline"),)),
        RowGroup("BEV resolution", {}, (
            _own("Stride 4", "cbev", "stride4"), _own("Stride 8", "cbev", "stride8", ("",)),
            _own("Stride 16", "cbev", "stride16"))),
        RowGroup("First stage as prior", {}, (
            _own("With", "cbev", "prior", ("",)), _own("Without", "cbev", "noprior"))),
        RowGroup("Number of candidates", {}, (
            _own("k=10", "cbev", "k10"), _own("k=100", "cbev", "k100", ("",)),
            _own("k=1000", "cbev", "k1000"))),
    ),
    bold_scope="group",
)

TABLE4 = TableSpec(
    4, "tab:vigor-metric",
    "Mean and median translation (m) and orientation (°) error on matching pairs of VIGOR "
    "(* C-BEV is trained without metric supervision).",
    columns=_pose_columns(),
    groups=(
        RowGroup("Supervised", {}, (
            _other("CVR", "CVR"), _other("MCC", "MCC"), _other("SliceMatch", "SliceMatch"),
            _other("GGCVT", "GGCVT"))),
        RowGroup("Unsupervised*", {}, (_own("C-BEV", "cbev"),)),
    ),
    bold_scope="table",
)

_SIDES = (
    (("Training images",), {}, ("min_side_train_m", "max_side_train_m")),
    (("Testing images",), {}, ("min_side_test_m", "max_side_test_m")),
)

TABLE5 = TableSpec(
    5, "tab:datasets-metadata", "Side length (m) of the aerial images per train-test split.",
    columns=tuple(c for groups, key, metrics in _SIDES for c in _columns(((groups, key),), metrics)),
    groups=(
        RowGroup("", {"orientation": ""}, (
            _own("VIGOR same-area", "data", dataset="vigor", split="same"),
            _own("VIGOR cross-area", "data", dataset="vigor", split="cross"),
            _own("CVUSA", "data", dataset="cvusa", split="main"),
            _own("CVACT-Val", "data", dataset="cvact", split="val"),
            _own("CVACT-Test", "data", dataset="cvact", split="test"),
            _own("CVUSA → CVACT", "data", dataset="cvusa->cvact", split="val"),
            _own("CVACT → CVUSA", "data", dataset="cvact->cvusa", split="main"),
        )),
    ),
    bold_scope="none",
)

TABLE6 = TableSpec(
    6, "tab:cv-recall-crossdataset",
    "Cross-dataset top-k recall (%): trained on one dataset, tested on the other's validation split "
    "(† = polar transform; * = images resized to 19.0 cm/px).",
    columns=_columns((
        (("CVUSA → CVACT",), {"dataset": "cvusa->cvact", "split": "val"}),
        (("CVACT → CVUSA",), {"dataset": "cvact->cvusa", "split": "main"}),
    ), RECALL),
    groups=(
        RowGroup("Known orientation", KNOWN, (
            _other("L2LTR†", "L2LTR", "polar"), _other("GeoDTR†", "GeoDTR", "polar"),
            _other("Sample4Geo", "Sample4Geo"), _own("Baseline", "baseline"),
            _own("Baseline*", "baseline", "metric19", block=1),
            _own("C-BEV*", "cbev", "metric19", ("",), block=1))),
        RowGroup("Unknown orientation", UNKNOWN, (
            _own("Baseline", "baseline"),
            _own("Baseline*", "baseline", "metric19", block=1),
            _own("C-BEV*", "cbev", "metric19", ("",), block=1))),
    ),
    bold_scope="group",
)

TABLE7 = TableSpec(
    7, "tab:vigor-metric-ablation",
    "Pose error of C-BEV on matching pairs of VIGOR, trained with a minimum distance between "
    "queries and negative aerials of a batch.",
    columns=_pose_columns(),
    groups=(
        RowGroup("", {}, (
            _own("0m", "cbev", "mindist0", ("",)), _own("50m", "cbev", "mindist50"))),
    ),
    bold_scope="table",
    stub="Min. distance",
)

TABLES: dict[int, TableSpec] = {t.number: t for t in (TABLE1, TABLE2, TABLE3, TABLE4, TABLE5, TABLE6, TABLE7)}


def table_spec(number: int) -> TableSpec:
    """The spec of table `number` (1-7)."""
    try:
        return TABLES[number]
    except KeyError:
        raise KeyError(f"no table {number}; tables are {sorted(TABLES)}") from None
