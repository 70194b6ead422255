"""The trainings' per-epoch logs (`log.csv`, written by cbev.train.trainer with the columns of
cbev.train.validation), read with the job each one belongs to. The workflow writes them at
results/models/<setting>/<orientation>/<stage>/<variant>/seed<N>/log.csv.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from cbev.errors import DataError

LOG_PATH = re.compile(r"(?P<train>[a-z]+-[a-z]+)/(?P<orientation>known|unknown)/(?P<stage>stage[12])/"
                      r"(?P<variant>[a-z0-9]+)/seed(?P<seed>[0-9]+)/log\.csv$")
VALIDATION = ("val_r1", "val_median_rank_pct", "val_median_m")  # older logs lack some: NaN


def read_training_logs(paths: Iterable[str | Path]) -> pd.DataFrame:
    """All epochs of the given log.csv files, one row per (job, epoch), with the job's train, orientation,
    stage, variant and seed read off its path; the validation columns are NaN where a log has none."""
    frames = []
    for path in map(Path, paths):
        match = LOG_PATH.search(path.as_posix())
        if match is None:
            raise DataError("not a training log of the workflow's layout "
                            "(<setting>/<orientation>/<stage>/<variant>/seed<N>/log.csv)", path=path)
        try:
            log = pd.read_csv(path)
        except FileNotFoundError:
            raise DataError("training log not found", path=path) from None
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise DataError(f"unreadable training log ({type(exc).__name__})", path=path) from None
        missing = {"epoch", "loss"} - set(log.columns)
        if missing:
            raise DataError(f"training log lacks columns {sorted(missing)}", path=path)
        for column in VALIDATION:
            if column not in log:
                log[column] = np.nan
        frames.append(log[["epoch", "loss", *VALIDATION]]
                      .assign(**{k: v for k, v in match.groupdict().items() if k != "seed"},
                              seed=int(match["seed"])))
    if not frames:
        raise DataError("no training logs given", key="--logs")
    return pd.concat(frames, ignore_index=True)
