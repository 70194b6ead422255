"""The experiment grid behind tables 1-7: every training and evaluation job as one row of a table.

The workflow expands these tables into the wildcards of its rules; nothing here runs anything.

A *training setting* is "<dataset>-<benchmark>" (vigor-same, vigor-cross, cvusa-main, cvact-val;
CVACT-Test shares CVACT-Val's training split, so it is evaluated with the cvact-val models).
Variants are config overlays (see `variant_overlay`): strideN (Table 3), mindist50 (Table 7),
metric19 (Table 6's baseline* and C-BEV*: aerials at the cross-dataset metric pixel size).
"""
from __future__ import annotations

import itertools

import pandas as pd

from cbev.config import METRIC_SIZE_DATASETS, stage2_aerial_px, stage_epochs

ORIENTATIONS = ("known", "unknown")
MAIN_TRAIN = ("vigor-same", "vigor-cross", "cvusa-main", "cvact-val")
DEFAULT = "default"


def metric_size_settings() -> list[str]:
    """The training settings of Table 6's cross-dataset pairs (METRIC_SIZE_DATASETS), in MAIN_TRAIN's order."""
    return [t for t in MAIN_TRAIN if split_setting(t)[0] in METRIC_SIZE_DATASETS]


def stride_variants(config: dict) -> list[str]:
    """Table 3's strides that differ from the configured default (which the default runs cover)."""
    return [f"stride{s}" for s in sorted(int(k) for k in config["model"]["stage2"]["channels"])
            if int(s) != config["model"]["stage2"]["stride"] and s in (4, 8, 16)]


def training_jobs(config: dict) -> pd.DataFrame:
    """Rows: train (setting), orientation, stage, variant."""
    rows = []
    for train in MAIN_TRAIN:
        for o in ORIENTATIONS:
            rows += [(train, o, "stage1", DEFAULT), (train, o, "stage2", DEFAULT)]
    for train in ("vigor-same", "vigor-cross"):
        rows += [(train, "known", "stage2", v) for v in stride_variants(config)]
        rows += [(train, o, "stage2", "mindist50") for o in ORIENTATIONS]
    for train in metric_size_settings():
        rows += [(train, o, stage, "metric19") for o in ORIENTATIONS for stage in ("stage1", "stage2")]
    return pd.DataFrame(rows, columns=["train", "orientation", "stage", "variant"])


def _waits_for(config: dict, job: tuple[str, str, str, str], rows: set) -> list[tuple[str, str, str, str]]:
    """The trainings among `rows` that start from `job` (train, orientation, stage, variant): stage 2 mines
    with its stage-1 model, an unknown-orientation training starts from its known-orientation twin."""
    train, orientation, stage, variant = job
    after = []
    if orientation == "known" and config["train"]["init_unknown_from_known"]:
        after.append((train, "unknown", stage, variant))
    if stage == "stage1":
        after += [r for r in rows if r[0] == train and r[1] == orientation and r[2] == "stage2"
                  and (r[3] == "metric19") == (variant == "metric19")]
    return [r for r in after if r in rows]


def chain_epochs(config: dict, train: str, orientation: str, stage: str, variant: str) -> int:
    """Epochs of the longest chain of trainings that this one heads (itself included). The workflow starts
    the heads of the longest chains first, so that no long chain is left to run alone at the end."""
    rows = set(training_jobs(config).itertuples(index=False, name=None))

    def longest(job: tuple[str, str, str, str]) -> int:
        from_known = job[1] == "unknown" and bool(config["train"]["init_unknown_from_known"])
        dataset, benchmark = split_setting(job[0])
        own = stage_epochs(config["train"][job[2]], dataset, from_known, benchmark)
        return own + max((longest(nxt) for nxt in _waits_for(config, job, rows)), default=0)

    return longest((train, orientation, stage, variant))


def evaluation_jobs(config: dict) -> pd.DataFrame:
    """Rows: table, train, test (setting), orientation, variant, stage2 (whether C-BEV is evaluated)."""
    rows = []
    for train, tests in (("vigor-same", ["vigor-same"]), ("vigor-cross", ["vigor-cross"]),
                         ("cvusa-main", ["cvusa-main"]), ("cvact-val", ["cvact-val", "cvact-test"])):
        for test in tests:
            for o in ORIENTATIONS:
                rows.append((1 if train.startswith("vigor") else 2, train, test, o, DEFAULT, True))
    for train in ("vigor-same", "vigor-cross"):
        rows += [(3, train, train, "known", v, True) for v in stride_variants(config)]
        rows += [(7, train, train, o, "mindist50", True) for o in ORIENTATIONS]
    for train, test in itertools.permutations(metric_size_settings(), 2):
        for o in ORIENTATIONS:
            rows += [(6, train, test, o, DEFAULT, False), (6, train, test, o, "metric19", True)]
    return pd.DataFrame(rows, columns=["table", "train", "test", "orientation", "variant", "stage2"])


def split_setting(setting: str) -> tuple[str, str]:
    """'vigor-same' -> ('vigor', 'same')."""
    dataset, benchmark = setting.split("-", 1)
    return dataset, benchmark


def variant_overlay(config: dict, variant: str, stage: str) -> dict:
    """The config overlay that a variant applies to the training / evaluation of `stage`."""
    if variant == DEFAULT:
        return {}
    if variant.startswith("stride"):
        stride = int(variant[len("stride"):])
        s2 = config["model"]["stage2"]
        scale = s2["stride"] / stride
        # Same metric extents as the default: BEV side and search region scale with the cell size.
        l_b = {d: max(2, int(round(v * scale))) | 1 if v > 1 else v for d, v in s2["l_B"].items()}
        n_t = {d: max(1, int(round(v * scale))) if v > 1 else 1 for d, v in s2["n_t"].items()}
        for d, sizes in config["prepare"]["sizes"].items():
            l_a = stage2_aerial_px(sizes) // stride
            if s2["n_t"][d] == 1:  # one-to-one datasets: the BEV covers the whole aerial
                l_b[d] = l_a
            l_b[d] = min(l_b[d], l_a)
            n_t[d] = min(n_t[d], l_a - l_b[d] + 1)
        return {"model": {"stage2": {"stride": stride, "l_B": l_b, "n_t": n_t}}}
    if variant == "mindist50":
        return {"train": {"stage2": {"min_distance_m": 50.0}}}
    if variant == "metric19":
        return {}
    raise ValueError(f"unknown variant {variant!r}")


def pose_only(variant: str) -> bool:
    """Whether a variant's evaluation needs only the pose on matching pairs: Table 7 (mindist50) reports
    pose errors alone, so its job skips retrieval and reranking (the costly part)."""
    return variant == "mindist50"


def aerial_arrays(variant: str) -> tuple[str, str]:
    """The prepared aerial arrays (stage 1, stage 2) a variant trains and tests on."""
    if variant == "metric19":
        return "aerial_cross", "aerial_cross"
    return "aerial_stage1", "aerial_stage2"


# The evaluation jobs each table's rows come from (Table 5's come from the prepared data, not from jobs).
_TABLE_ROWS = {
    1: lambda jobs: jobs["table"] == 1,
    2: lambda jobs: jobs["table"] == 2,
    3: lambda jobs: ((jobs["table"] == 1) & (jobs["orientation"] == "known")) | (jobs["table"] == 3),
    4: lambda jobs: jobs["table"] == 1,
    6: lambda jobs: jobs["table"] == 6,
    7: lambda jobs: ((jobs["table"] == 1) & jobs["train"].str.startswith("vigor") & (jobs["variant"] == DEFAULT))
    | (jobs["table"] == 7),
}
EVALUATED_TABLES: tuple[int, ...] = tuple(sorted(_TABLE_ROWS))


def table_evaluations(config: dict, table: int) -> pd.DataFrame:
    """The evaluation jobs whose rows a table shows (a table of EVALUATED_TABLES)."""
    if table not in _TABLE_ROWS:
        raise ValueError(f"table {table} has no evaluation jobs (those that do: {EVALUATED_TABLES})")
    jobs = evaluation_jobs(config)
    return jobs[_TABLE_ROWS[table](jobs)]
