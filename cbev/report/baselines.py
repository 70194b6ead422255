"""Has each baseline stopped learning? Validation R@1 over the last epochs of every stage-1 training.

A fair baseline is trained until its validation R@1 stops rising: over the last `last_fraction` of its
epochs (at least one) it may rise by less than `max_rise` of its final value (config `claims.fair_baseline`).
A curve that ends where that window starts, or lower, has stopped; one without validation numbers is N/A.
The window starts at epoch E - max(1, round(E x last_fraction)) of a training of E epochs.
"""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from cbev.errors import DataError
from cbev.io import write_csv, write_text

JOB = ("train", "orientation", "variant", "seed")
COLUMNS = (*JOB, "epochs", "from_epoch", "r1_from", "r1_last", "r1_max", "rise", "rise_of_last", "status")
STATUSES = ("STOPPED", "RISING", "N/A")


def window_start(epochs: int, last_fraction: float) -> int:
    """The epoch whose validation R@1 the last one is compared with (0: the training is too short)."""
    return epochs - max(1, round(epochs * last_fraction))


def _judge(key: dict, curve: pd.Series, last_fraction: float, max_rise: float) -> dict:
    """One row of COLUMNS for the validation R@1 `curve` (indexed by epoch) of one training (or a mean)."""
    epochs = int(curve.index.max())
    start = window_start(epochs, last_fraction)
    row = dict(key, epochs=epochs, from_epoch=start, r1_from=curve.get(start, float("nan")),
               r1_last=curve.get(epochs, float("nan")), r1_max=curve.max())
    if start < 1 or pd.isna(row["r1_from"]) or pd.isna(row["r1_last"]):
        return dict(row, rise=float("nan"), rise_of_last=float("nan"), status="N/A")
    rise = row["r1_last"] - row["r1_from"]
    stopped = rise <= 0 or rise < max_rise * row["r1_last"]
    return dict(row, rise=rise, rise_of_last=rise / row["r1_last"] if row["r1_last"] > 0 else float("nan"),
                status="STOPPED" if stopped else "RISING")


def judge_baselines(logs: pd.DataFrame, last_fraction: float, max_rise: float) -> pd.DataFrame:
    """One row per stage-1 training job of `logs` (as cbev.report.training_logs reads them), in COLUMNS; where
    a setting has several seeds, one more row (seed "mean") judges the mean of their curves, epoch by epoch."""
    stage1 = logs[logs["stage"] == "stage1"]
    if stage1.empty:
        raise DataError("no stage-1 training logs given", key="--logs")
    rows = [_judge(dict(zip(JOB, key)), job.set_index("epoch")["val_r1"].sort_index(), last_fraction, max_rise)
            for key, job in stage1.groupby(list(JOB), sort=True)]
    setting = list(JOB[:-1])
    for key, jobs in stage1.groupby(setting, sort=True):
        if jobs["seed"].nunique() > 1:
            # Epochs every seed logged; a seed without validation makes the mean N/A.
            curves = jobs.pivot_table(index="epoch", columns="seed", values="val_r1", aggfunc="first", dropna=False)
            mean = curves.mean(axis=1, skipna=False).dropna()
            if mean.empty:
                mean = pd.Series([float("nan")], index=[int(jobs["epoch"].max())])
            rows.append(_judge(dict(zip(setting, key), seed="mean"), mean, last_fraction, max_rise))
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    order = frame["seed"].map(lambda seed: float("inf") if seed == "mean" else float(seed))
    frame = frame.assign(_order=order).sort_values([*setting, "_order"], kind="stable").drop(columns="_order")
    return frame.assign(seed=frame["seed"].astype(str)).reset_index(drop=True)


def summary_line(frame: pd.DataFrame) -> str:
    def counts(rows: pd.DataFrame) -> str:
        n = rows["status"].value_counts()
        return ", ".join(f"{n.get(status, 0)} {status}" for status in STATUSES)

    runs, means = frame[frame["seed"] != "mean"], frame[frame["seed"] == "mean"]
    line = f"baselines: {counts(runs)} ({len(runs)} stage-1 trainings)"
    return line + (f"; the mean curves over seeds: {counts(means)} ({len(means)} settings)" if len(means) else "")


def render_markdown(frame: pd.DataFrame, last_fraction: float, max_rise: float) -> str:
    shown = frame.copy()
    for column in ("r1_from", "r1_last", "r1_max", "rise"):
        shown[column] = shown[column].map(lambda v: "-" if pd.isna(v) else f"{v:.2f}")
    shown["rise_of_last"] = shown["rise_of_last"].map(lambda v: "-" if pd.isna(v) else f"{v:+.3f}")
    shown = shown.rename(columns={"from_epoch": "window from epoch", "r1_from": "val R@1 there",
                                  "r1_last": "val R@1 last", "r1_max": "val R@1 max", "rise_of_last": "rise / last"})
    return (f"**{summary_line(frame)}**\n\n"
            f"A baseline (stage 1) has stopped rising when its validation R@1 rises over the last {last_fraction:.0%} "
            f"of its epochs (from the epoch named to the last) by less than {max_rise:.0%} of its last value "
            "(`claims.fair_baseline`). Validation R@1 in %, on the validation queries the training logs "
            "(`log.csv`); the model kept is the last epoch's whatever its curve. With several seeds, the rows of "
            "seed `mean` judge the mean of a setting's curves over its seeds, epoch by epoch.\n\n"
            + shown.to_markdown(index=False) + "\n")


def write_baselines(logs: pd.DataFrame, settings: dict, out_md: str | Path, out_csv: str | Path) -> pd.DataFrame:
    """Judge every stage-1 training of `logs`; write the Markdown and CSV reports (each complete or absent)."""
    last_fraction, max_rise = settings["last_fraction"], settings["max_rise"]
    frame = judge_baselines(logs, last_fraction, max_rise)
    write_text(out_md, render_markdown(frame, last_fraction, max_rise))
    write_csv(frame, out_csv, float_format="%.6g")
    return frame
