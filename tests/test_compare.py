"""The comparison with the expected and the paper's numbers: statuses, exit codes, report, workflow."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cbev.cli import main
from cbev.io import write_csv
from cbev.report.compare import (compare_expected, compare_paper, compare_results, read_report,
                                 read_result_files, report_failed, summary_line)
from cbev.report.published import load_published
from cbev.results import RESULT_COLUMNS

REPO = Path(__file__).resolve().parents[1]
TOL = 1e-3                                        # compare.expected of config/config.yaml
PAPER_TOL = {"recall": 1.0, "position_m": 0.3, "orientation_deg": 0.5, "side_m": 0.5}
PROTOCOL = {"r1p_convention": "sample4geo", "labels": "corrected", "seed": 0,
            "config_hash": "0123456789ab", "data_source": "synthetic", "flavour": "smoke", "device": "cpu (2 threads)"}
# One metric of each direction: recall (higher better), metres and degrees (lower), side (neither).
ROWS = [
    ("vigor", "same", "known", "cbev", "", "r1", 50.0),
    ("vigor", "cross", "known", "baseline", "", "r5", 12.5),
    ("vigor", "same", "known", "cbev", "k10", "median_m", 3.25),
    ("vigor", "same", "unknown", "cbev", "", "mean_deg", 7.5),
    ("vigor", "same", "", "data", "", "min_side_train_m", 70.4),
]


def frame(rows=ROWS, **protocol) -> pd.DataFrame:
    out = pd.DataFrame(rows, columns=["dataset", "split", "orientation", "method", "variant", "metric", "value"])
    for key, value in {**PROTOCOL, **protocol}.items():
        out[key] = value
    return out[RESULT_COLUMNS]


def write(path: Path, data: pd.DataFrame) -> Path:
    write_csv(data, path)
    return path


def shifted(metric: str, delta: float) -> pd.DataFrame:
    data = frame()
    data.loc[data["metric"] == metric, "value"] += delta
    return data


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cbev", *args], cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def run_compare(tmp_path: Path, ours: pd.DataFrame, reference: Path, *extra: str) -> subprocess.CompletedProcess:
    results = write(tmp_path / "ours.csv", ours)
    return cli("compare", "--results", str(results), "--expected", str(reference),
               "--out-md", str(tmp_path / "compare.md"), "--out-csv", str(tmp_path / "compare.csv"), *extra,
               cwd=tmp_path)


def statuses(path: Path) -> dict[str, str]:
    report = read_report(path)
    return dict(zip(report["key"], report["status"]))


@pytest.fixture
def expected(tmp_path: Path) -> Path:
    return write(tmp_path / "expected.csv", frame())


# --- exit codes and the written report, through the command line ---------------------------

def test_identical_results_pass(tmp_path, expected):
    done = run_compare(tmp_path, frame(), expected)
    assert done.returncode == 0, done.stderr
    report = read_report(tmp_path / "compare.csv")
    assert list(report["status"]) == ["PASS"] * len(ROWS)
    assert (report["diff"] == 0).all()
    md = (tmp_path / "compare.md").read_text().splitlines()
    assert md[0] == (f"**compare PASS: 0 FAIL, 0 MISSING, 0 IMPROVED, 0 NEW, 0 SPREAD, {len(ROWS)} PASS "
                     f"against {expected}**")
    assert [c.strip() for c in md[4].split("|")[1:-1]] == ["key", "ours", "reference", "diff", "tolerance",
                                                          "status", "note"]


@pytest.mark.parametrize("metric, delta, status", [
    ("mean_deg", +0.01, "FAIL"),    # a higher error (every direction: test_direction_and_tolerance)
    ("r1", +0.01, "IMPROVED"),      # a higher recall
])
def test_beyond_tolerance_fails_with_exit_1(tmp_path, expected, metric, delta, status):
    done = run_compare(tmp_path, shifted(metric, delta), expected)
    assert done.returncode == 1
    found = statuses(tmp_path / "compare.csv")
    changed = {k: s for k, s in found.items() if s != "PASS"}
    assert list(changed.values()) == [status] and metric in next(iter(changed))
    md = (tmp_path / "compare.md").read_text()
    assert md.startswith(f"**compare FAIL: {int(status == 'FAIL')} FAIL, 0 MISSING, {int(status == 'IMPROVED')} "
                         "IMPROVED, 0 NEW, 0 SPREAD, 4 PASS")
    # Non-PASS rows come first in the table.
    assert md.splitlines()[6].split("|")[6].strip() == status
    assert "compare FAIL" in done.stderr


def test_removed_row_is_missing(tmp_path, expected):
    done = run_compare(tmp_path, frame(ROWS[1:]), expected)
    assert done.returncode == 1
    found = statuses(tmp_path / "compare.csv")
    assert found["vigor/same/known/cbev/-/r1"] == "MISSING"
    assert sorted(found.values()) == ["MISSING"] + ["PASS"] * 4
    report = read_report(tmp_path / "compare.csv")
    missing = report[report["status"] == "MISSING"].iloc[0]
    assert missing["ours"] == "" and float(missing["reference"]) == 50.0


def test_missing_column_is_exit_2_naming_file_and_column(tmp_path, expected):
    done = run_compare(tmp_path, frame().drop(columns=["labels"]), expected)
    assert done.returncode == 2
    assert str(tmp_path / "ours.csv") in done.stderr and "labels" in done.stderr
    assert not (tmp_path / "compare.md").exists()


def test_paper_rows_equal_to_published_pass_and_a_drop_fails(tmp_path):
    published = load_published()
    own = published[published["method"].isin(["baseline", "cbev", "data"])]
    ours = own.drop(columns="table").drop_duplicates().assign(**{**PROTOCOL, "data_source": "real",
                                                                   "flavour": "paper"})[RESULT_COLUMNS]
    done = run_compare(tmp_path, ours, REPO / "results" / "published.csv")
    assert done.returncode == 0, done.stderr
    report = read_report(tmp_path / "compare.csv")
    assert len(report) == len(own) and set(report["status"]) == {"PASS"}

    key = (ours["method"] == "cbev") & (ours["dataset"] == "vigor") & (ours["split"] == "cross") \
        & (ours["orientation"] == "unknown") & (ours["variant"] == "") & (ours["metric"] == "r1")
    assert key.sum() == 1
    ours.loc[key, "value"] -= 2.0
    done = run_compare(tmp_path, ours, REPO / "results" / "published.csv", "--flavour", "paper")
    assert done.returncode == 1
    found = statuses(tmp_path / "compare.csv")
    assert found["table 1: Unknown orientation / C-BEV; Cross-area / R@1"] == "FAIL"
    assert sorted(set(found.values())) == ["FAIL", "PASS"]


# --- statuses, through the library ----------------------------------------------------------

@pytest.mark.parametrize("metric, delta, status", [
    ("r1", -1e-2, "FAIL"), ("r1", 1e-2, "IMPROVED"),
    ("median_m", 1e-2, "FAIL"), ("median_m", -1e-2, "IMPROVED"),
    ("mean_deg", 1e-2, "FAIL"), ("mean_deg", -1e-2, "IMPROVED"),
    ("min_side_train_m", 1e-2, "FAIL"), ("min_side_train_m", -1e-2, "FAIL"),   # no better side length
    ("r1", -5e-4, "PASS"), ("median_m", 9e-4, "PASS"),                          # within 1e-3
])
def test_direction_and_tolerance(metric, delta, status):
    result = compare_expected(shifted(metric, delta), frame(), TOL)
    row = result[result["metric"] == metric].iloc[0]
    assert row["status"] == status
    assert row["diff"] == pytest.approx(delta)
    assert bool(row["fails"]) == (status != "PASS")
    assert set(result[result["metric"] != metric]["status"]) == {"PASS"}


def test_extra_row_is_new_and_fails():
    extra = ("cvusa", "main", "known", "cbev", "", "hit_rate", 40.0)
    result = compare_expected(frame(ROWS + [extra]), frame(), TOL)
    assert result["status"].tolist() == ["NEW"] + ["PASS"] * len(ROWS)
    assert result.iloc[0]["key"] == "cvusa/main/known/cbev/-/hit_rate" and result.iloc[0]["fails"]


def test_nothing_compared_is_no_pass():
    result = compare_expected(frame([]), frame([]), TOL)
    assert result.empty and report_failed(result)
    assert summary_line(result).startswith("compare FAIL")


def test_protocol_mismatch_is_a_fail_naming_the_fact():
    result = compare_expected(frame(seed=1), frame(), TOL)
    assert set(result["status"]) == {"FAIL"} and len(result) == len(ROWS)
    assert all(note == "protocol differs: seed 1 (ours) vs 0 (reference)" for note in result["note"])
    # The values agree, yet nothing passes: a number is comparable only under the same protocol.
    assert (result["diff"] == 0).all()
    result = compare_expected(frame(r1p_convention="vigor"), frame(), TOL)
    assert set(result["status"]) == {"FAIL"} and "r1p_convention vigor (ours) vs sample4geo" in result["note"][0]


def test_paper_tolerances_and_synthetic_data():
    published = load_published()
    own = published[published["table"] == 4]
    base = own.drop(columns="table").assign(**{**PROTOCOL, "data_source": "real"})[RESULT_COLUMNS]
    near = base.copy()
    near.loc[near["metric"] == "mean_m", "value"] += 0.29        # within 0.3 m
    near.loc[near["metric"] == "mean_deg", "value"] -= 0.6       # better beyond 0.5 deg
    result = compare_paper(near, published, PAPER_TOL)
    t4 = result[result["table"] == 4]
    assert set(t4[t4["metric"] == "mean_m"]["status"]) == {"PASS"}
    assert set(t4[t4["metric"] == "mean_deg"]["status"]) == {"IMPROVED"}
    # Not measured: tables 1-3, 5, 6 and Table 7's 50m row; its 0m row is the default run (Table 4's).
    t7 = result[result["table"] == 7]
    assert (result[~result["table"].isin([4, 7])]["status"] == "MISSING").all()
    assert (t7["key"].str.startswith("table 7: 50m") == (t7["status"] == "MISSING")).all()
    # The same numbers measured on synthetic data are never compared with the paper's.
    result = compare_paper(base.assign(data_source="synthetic"), published, PAPER_TOL)
    t4 = result[result["table"] == 4]
    assert set(t4["status"]) == {"FAIL"} and t4["note"].str.startswith("measured on synthetic data").all()


def test_conflicting_values_in_two_files_are_an_error(tmp_path):
    from cbev.errors import DataError

    a = write(tmp_path / "a.csv", frame())
    b = write(tmp_path / "b.csv", shifted("r1", 1.0))
    assert len(read_result_files([a, write(tmp_path / "c.csv", frame())])) == len(ROWS)   # shared rows: once
    with pytest.raises(DataError, match="different values") as info:
        read_result_files([a, b])
    assert str(a) in str(info.value) and str(b) in str(info.value)


# --- update-expected, and the workflow's two-step verdict -----------------------------------

def test_update_expected_round_trip(tmp_path, capsys):
    shuffled = frame().iloc[::-1]
    results = write(tmp_path / "ours.csv", shuffled)
    out = tmp_path / "expected" / "smoke.csv"
    assert main(["update-expected", "--results", str(results), "--flavour", "smoke", "--out", str(out)]) == 0
    written = pd.read_csv(out, keep_default_na=False)
    assert list(written.columns) == RESULT_COLUMNS
    keys = ["dataset", "split", "orientation", "method", "variant", "metric"]
    assert written[keys].astype(str).values.tolist() == sorted(frame()[keys].astype(str).values.tolist())
    comparison = compare_results(read_result_files([results]), out, {"expected": TOL, "paper": PAPER_TOL})
    assert not comparison.failed and comparison.counts["PASS"] == len(ROWS)
    first = out.read_bytes()
    assert main(["update-expected", "--results", str(results), "--flavour", "smoke", "--out", str(out)]) == 0
    assert out.read_bytes() == first
    # Rows of another flavour, or the paper's numbers, are refused (exit 2).
    assert main(["update-expected", "--results", str(results), "--flavour", "synthetic", "--out", str(out)]) == 2
    assert main(["update-expected", "--results", str(results), "--flavour", "paper", "--out", str(out)]) == 2
    assert "flavour" in capsys.readouterr().err


def test_exit_zero_report_then_check(tmp_path, expected):
    md, csv = tmp_path / "compare.md", tmp_path / "compare.csv"
    results = write(tmp_path / "ours.csv", shifted("r1", -1.0))
    args = ["compare", "--results", str(results), "--expected", str(expected), "--out-md", str(md),
            "--out-csv", str(csv)]
    assert main(args + ["--exit-zero"]) == 0 and md.exists() and csv.exists()
    assert main(["compare", "--check", str(csv)]) == 1
    assert main(args) == 1
    write(results, frame())
    assert main(args + ["--exit-zero"]) == 0 and main(["compare", "--check", str(csv)]) == 0


def test_snakemake_compare_fails_and_keeps_the_report(tmp_path):
    """The real rules on handmade tables: the run fails, tables/compare.* and the log remain."""
    ours = frame()
    for n in range(1, 8):
        write(tmp_path / "results" / "data" / f"table{n}.csv", ours.iloc[[n % len(ROWS)]])
    write(tmp_path / "tests" / "expected" / "smoke.csv", shifted("r5", 1.0))
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(REPO / "workflow" / "Snakefile"), "-d", str(tmp_path), "-c1",
         "--configfile", str(REPO / "config" / "config.yaml"), str(REPO / "config" / "smoke.yaml"),
         "--allowed-rules", "compare_report", "compare", "--", "compare"],
        cwd=tmp_path, capture_output=True, text=True, env=env)
    assert done.returncode != 0, done.stdout + done.stderr
    summary = "compare FAIL: 1 FAIL, 0 MISSING, 0 IMPROVED, 0 NEW, 0 SPREAD, 4 PASS"
    assert (tmp_path / "tables" / "compare.md").read_text().startswith(f"**{summary}")
    assert statuses(tmp_path / "tables" / "compare.csv")["vigor/cross/known/baseline/-/r5"] == "FAIL"
    assert (tmp_path / "logs" / "compare.log").read_text().startswith(summary)


def test_seeds_are_aggregated_to_mean_and_std():
    import pandas as pd

    from cbev.results import RESULT_COLUMNS, aggregate_seeds

    base = {c: "" for c in RESULT_COLUMNS}
    rows = [{**base, "dataset": "vigor", "split": "same", "orientation": "known", "method": "cbev",
             "metric": "r1", "value": v, "seed": s} for s, v in ((0, 10.0), (1, 12.0), (2, 14.0))]
    out = aggregate_seeds(pd.DataFrame(rows))
    assert len(out) == 1
    assert out["value"].iloc[0] == 12.0 and out["value_std"].iloc[0] == 2.0 and out["n_seeds"].iloc[0] == 3
    assert out["seed"].iloc[0] == "0,1,2"
    single = pd.DataFrame(rows[:1])
    assert aggregate_seeds(single).equals(single)
    # where each seed ran is kept, each host once, and does not split the cell
    hosts = pd.DataFrame(rows).assign(device=["host a", "host b", "host a"])
    out = aggregate_seeds(hosts)
    assert len(out) == 1 and out["device"].iloc[0] == "host a | host b"


def test_collected_rows_as_one_markdown_table_of_metrics():
    import pandas as pd

    from cbev.results import RESULT_COLUMNS, aggregate_seeds, metrics_markdown

    base = {c: "" for c in RESULT_COLUMNS}
    rows = [{**base, "dataset": "vigor", "split": "cross-unseen", "orientation": o, "method": m, "metric": k,
             "value": v + s, "seed": s}
            for s in (0, 1) for o in ("known", "unknown") for m, k, v in
            (("baseline", "r1", 1.0), ("cbev", "r1", 3.0), ("cbev", "median_m", 4.0))]
    text = metrics_markdown(aggregate_seeds(pd.DataFrame(rows)))
    lines = text.splitlines()
    assert "median_m" in lines[0] and "r1" in lines[0]
    assert len(lines) == 2 + 4  # header, rule, (baseline, cbev) x (known, unknown)
    cbev_known = next(line for line in lines if "cbev" in line and "| known" in line)
    assert "3.50 ± 0.71" in cbev_known and "4.50 ± 0.71" in cbev_known
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    baseline = [c.strip() for c in next(line for line in lines if "baseline" in line).strip("|").split("|")]
    assert baseline[header.index("r1")] == "1.50 ± 0.71" and baseline[header.index("median_m")] == ""


def test_result_files_without_the_device_column_still_read(tmp_path):
    from cbev.results import RESULT_COLUMNS, read_results

    old = frame()[[c for c in RESULT_COLUMNS if c != "device"]]
    old.to_csv(tmp_path / "old.csv", index=False)
    read = read_results(tmp_path / "old.csv")
    assert list(read.columns) == RESULT_COLUMNS and (read["device"] == "").all()


def test_rendered_table_shows_mean_and_std_across_seeds():
    import pandas as pd

    from cbev.report.published import load_published
    from cbev.results import RESULT_COLUMNS
    from cbev.report.tables import render_table

    base = {c: "" for c in RESULT_COLUMNS}
    ours = pd.DataFrame([{**base, "dataset": "vigor", "split": "same", "orientation": "known",
                          "method": "cbev", "metric": "r1", "value": 12.0, "value_std": 2.0, "n_seeds": 3,
                          "data_source": "synthetic", "flavour": "synthetic_seeds"}])
    markdown, latex = render_table(1, ours, load_published())
    assert "12.00 ± 2.00" in markdown
    assert r"12.00 $\pm$ 2.00" in latex


# --- the spread over seeds (compare.spread_sd): another CPU trains other models -------------

def seeds_file(path: Path, sd: float, n: int = 3) -> Path:
    """Expected numbers of a seeds run: the means (ROWS) with their sd and number of seeds."""
    return write(path, frame(flavour="smoke_seeds", seed="0,1,2").assign(value_std=sd, n_seeds=n))


@pytest.mark.parametrize("delta, sd, n, status", [
    (-3.0, 2.0, 3, "SPREAD"),     # 3 points off, within 2 sd = 4 of the seeds' mean
    (+3.0, 2.0, 3, "SPREAD"),     # better by as much: the same
    (-5.0, 2.0, 3, "FAIL"),       # beyond 2 sd
    (+5.0, 2.0, 3, "IMPROVED"),
    (-0.5, 0.0, 3, "FAIL"),       # seeds that agree exactly leave the exact comparison
    (-0.5, 2.0, 1, "FAIL"),       # one seed is no spread
])
def test_a_cell_within_the_seeds_spread_is_reported_not_failed(tmp_path, expected, delta, sd, n, status):
    seeds = seeds_file(tmp_path / "seeds.csv", sd, n)
    done = run_compare(tmp_path, shifted("r1", delta), expected, "--spread", str(seeds),
                       "--config-json", '{"compare": {"spread_sd": 2.0}}')
    assert statuses(tmp_path / "compare.csv")["vigor/same/known/cbev/-/r1"] == status
    assert done.returncode == (0 if status == "SPREAD" else 1), done.stderr
    if status == "SPREAD":
        report = read_report(tmp_path / "compare.csv")
        note = report.loc[report["status"] == "SPREAD", "note"].iloc[0]
        assert note == "within 2 sd of the mean over 3 seeds, 50 +- 2"
        assert "0 FAIL" in done.stdout and "1 SPREAD" in done.stdout


def test_without_spread_sd_the_seeds_file_changes_nothing(tmp_path, expected):
    seeds = seeds_file(tmp_path / "seeds.csv", 2.0)
    done = run_compare(tmp_path, shifted("r1", -3.0), expected, "--spread", str(seeds))
    assert done.returncode == 1
    assert statuses(tmp_path / "compare.csv")["vigor/same/known/cbev/-/r1"] == "FAIL"


def test_a_seeds_file_without_spread_is_exit_2_naming_it(tmp_path, expected):
    means_only = write(tmp_path / "seeds.csv", frame(flavour="smoke_seeds", seed="0,1,2"))
    done = run_compare(tmp_path, shifted("r1", -3.0), expected, "--spread", str(means_only),
                       "--config-json", '{"compare": {"spread_sd": 2.0}}')
    assert done.returncode == 2
    assert f"{means_only} [value_std]" in done.stderr and not (tmp_path / "compare.csv").exists()
    missing = run_compare(tmp_path, frame(), expected, "--spread", str(tmp_path / "absent.csv"),
                          "--config-json", '{"compare": {"spread_sd": 2.0}}')
    assert missing.returncode == 2 and "absent.csv" in missing.stderr


def test_update_expected_of_a_seeds_run_keeps_the_spread(tmp_path):
    from cbev.report.compare import seed_spread
    from cbev.results import aggregate_seeds

    per_seed = pd.concat([frame(seed=s).assign(value=frame()["value"] + d)
                          for s, d in ((0, -1.0), (1, 0.0), (2, 1.0))])
    tables = write(tmp_path / "table1.csv", aggregate_seeds(per_seed))
    out = tmp_path / "smoke_seeds.csv"
    assert main(["update-expected", "--results", str(tables), "--flavour", "smoke", "--out", str(out)]) == 0
    assert list(pd.read_csv(out, nrows=0).columns) == RESULT_COLUMNS + ["value_std", "n_seeds"]
    spread = seed_spread(read_result_files([out]), out)
    assert (spread["sd"] == 1.0).all() and (spread["n"] == 3).all()
    assert dict(zip(spread["metric"], spread["mean"])) == dict(zip(frame()["metric"], frame()["value"]))
