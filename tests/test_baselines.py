"""`cbev baselines`: the fair-baseline rule on planted stage-1 curves (STOPPED, RISING, N/A) and its CLI
(test_workflow plans the rule in `tables`)."""
from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from cbev.config import load_config
from cbev.errors import DataError
from cbev.report.baselines import COLUMNS, judge_baselines, window_start
from cbev.report.training_logs import read_training_logs

RULE = load_config()["claims"]["fair_baseline"]


def plant(root: Path, train: str, orientation: str, stage: str, r1: list[float] | None, seed: int = 0,
          variant: str = "default") -> Path:
    """A log.csv at the workflow's path whose validation R@1 per epoch is `r1` (None: no validation logged)."""
    path = root / "results" / "models" / train / orientation / stage / variant / f"seed{seed}" / "log.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    epochs = len(r1) if r1 is not None else 5
    frame = pd.DataFrame({"epoch": range(1, epochs + 1), "loss": [3.0 - 0.1 * e for e in range(epochs)]})
    if r1 is not None:
        frame["val_r1"] = r1
    frame.to_csv(path, index=False)
    return path


@pytest.mark.parametrize("epochs, start", [(44, 35), (32, 26), (16, 13), (10, 8), (8, 6), (5, 4), (2, 1), (1, 0)])
def test_the_window_is_the_last_fifth_and_at_least_one_epoch(epochs, start):
    assert window_start(epochs, 0.2) == start


def test_each_curve_is_judged_by_its_last_fifth(tmp_path):
    logs = [
        plant(tmp_path, "cvusa-main", "known", "stage1", [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]),       # +2 of 10
        plant(tmp_path, "vigor-same", "known", "stage1", [5, 9, 11, 12, 12, 13, 13, 12, 12.2, 12.5]),  # +0.5
        plant(tmp_path, "vigor-same", "unknown", "stage1", [1, 2, 3, 4, 5, 6, 7, 9, 9.5, 10]),   # +1.0 = 0.1 x 10
        plant(tmp_path, "vigor-cross", "known", "stage1", [2.8, 1.4, 1.4, 0.7, 0.7, 0.7, 0.0, 0.0, 0.0, 0.0]),
        plant(tmp_path, "vigor-cross", "unknown", "stage1", [3, 2, 5, 6, 4, 1, 2, 4.0, 3.5, 2.0]),  # falls
        plant(tmp_path, "cvact-val", "known", "stage1", None),                                    # no validation
        plant(tmp_path, "cvact-val", "unknown", "stage1", [4.0]),                                 # one epoch
        plant(tmp_path, "cvusa-main", "known", "stage1", [1, 2, 3, 4, 5, 6, 7, 9, 9, 9], seed=1),   # flat at the end
        plant(tmp_path, "cvusa-main", "known", "stage1", [1, 2, 3, 4, 5, 6, 7, 8.5, 8.8, 8.9], seed=2),  # +0.4
        plant(tmp_path, "cvusa-main", "known", "stage2", [1, 2, 3, 4, 5]),                        # C-BEV: not judged
    ]
    frame = judge_baselines(read_training_logs(logs), RULE["last_fraction"], RULE["max_rise"])
    assert list(frame.columns) == list(COLUMNS) and len(frame) == 9 + 1   # one mean over cvusa-main's 3 seeds
    cvusa = frame[(frame["train"] == "cvusa-main") & (frame["orientation"] == "known")]
    assert cvusa["seed"].tolist() == ["0", "1", "2", "mean"] and list(cvusa.index) == [2, 3, 4, 5]  # sorted by job
    got = {(r.train, r.orientation, r.seed): r for r in frame.itertuples()}
    rising = got[("cvusa-main", "known", "0")]
    assert (rising.status, rising.epochs, rising.from_epoch, rising.r1_from, rising.r1_last) == ("RISING", 10, 8, 8, 10)
    assert rising.rise == pytest.approx(2.0) and rising.rise_of_last == pytest.approx(0.2)
    plateau = got[("vigor-same", "known", "0")]
    assert plateau.status == "STOPPED" and plateau.rise == pytest.approx(0.5) and plateau.r1_max == 13
    assert got[("vigor-same", "unknown", "0")].status == "RISING"      # a rise of exactly a tenth is not less
    assert got[("vigor-cross", "known", "0")].status == "STOPPED"       # flat at zero
    assert got[("vigor-cross", "unknown", "0")].status == "STOPPED"     # 4.0 -> 2.0
    assert got[("cvact-val", "known", "0")].status == "N/A" and got[("cvact-val", "unknown", "0")].status == "N/A"
    assert [got[("cvusa-main", "known", seed)].status for seed in "12"] == ["STOPPED", "STOPPED"]
    # The mean curve of the three seeds: 8.5 at epoch 8, 9.3 at 10, a rise of 0.8 against a tenth of 9.3.
    mean = got[("cvusa-main", "known", "mean")]
    assert (mean.r1_from, mean.r1_last, mean.status) == (pytest.approx(8.5), pytest.approx(9.3), "STOPPED")


def test_a_looser_rule_lets_a_slow_rise_pass(tmp_path):
    logs = read_training_logs([plant(tmp_path, "cvusa-main", "known", "stage1", list(range(1, 11)))])
    assert judge_baselines(logs, 0.2, 0.1)["status"].tolist() == ["RISING"]
    assert judge_baselines(logs, 0.2, 0.25)["status"].tolist() == ["STOPPED"]
    assert judge_baselines(logs, 0.5, 0.25)["status"].tolist() == ["RISING"]   # 5 -> 10 over the last half


def test_no_stage1_logs_is_an_error(tmp_path):
    logs = read_training_logs([plant(tmp_path, "cvusa-main", "known", "stage2", [1, 2, 3])])
    with pytest.raises(DataError, match="no stage-1 training logs"):
        judge_baselines(logs, 0.2, 0.1)


def test_cli_end_to_end(tmp_path, run_cbev):
    logs = [plant(tmp_path, "vigor-same", "known", "stage1", [5, 9, 11, 12, 12, 13, 13, 12, 12.2, 12.5]),
            plant(tmp_path, "cvusa-main", "known", "stage1", [1, 2, 3, 4, 5, 6, 7, 8, 9, 10])]
    md, csv = tmp_path / "out" / "baselines.md", tmp_path / "out" / "baselines.csv"
    done = run_cbev("baselines", "--logs", *logs, "--out-md", md, "--out-csv", csv)
    assert done.returncode == 0, done.stderr
    summary = "baselines: 1 STOPPED, 1 RISING, 0 N/A (2 stage-1 trainings)"
    assert summary in done.stdout and md.read_text().startswith(f"**{summary}**")
    frame = pd.read_csv(csv, keep_default_na=False)
    assert list(frame.columns) == list(COLUMNS) and sorted(frame["status"]) == ["RISING", "STOPPED"]


def test_cli_bad_log_names_the_file_and_writes_nothing(tmp_path, run_cbev):
    bad = tmp_path / "results" / "models" / "vigor-same" / "known" / "stage1" / "default" / "seed0" / "log.csv"
    bad.parent.mkdir(parents=True)
    bad.write_text("epoch,lr\n1,0.1\n")
    md, csv = tmp_path / "baselines.md", tmp_path / "baselines.csv"
    done = run_cbev("baselines", "--logs", bad, "--out-md", md, "--out-csv", csv)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "lacks columns" in lines[0], done.stderr
    assert not md.exists() and not csv.exists()
