"""The paper's claims against planted result rows: HOLDS, FAILS, N/A, the 2-sd rule over seeds, the
command line and the workflow rule."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cbev.config import load_config
from cbev.errors import DataError
from cbev.io import write_csv
from cbev.report import claims
from cbev.report.claims import CLAIMS, CSV_COLUMNS, Cell, evaluate_claims
from cbev.report.compare import read_result_files
from cbev.report.published import load_published
from cbev.results import RESULT_COLUMNS

REPO = Path(__file__).resolve().parents[1]
SETTINGS = load_config()["claims"]
PROTOCOL = {"r1p_convention": "sample4geo", "labels": "corrected", "config_hash": "abc",
            "data_source": "synthetic", "flavour": "synthetic", "device": "cpu (2 threads)"}
# The aerial-centre guess is no number of the paper: cameras uniform in VIGOR's search region of
# about 36 m x 36 m lie a median 14 m from its centre.
CENTRE_M = 14.0


def paper_rows(seed: int = 0) -> pd.DataFrame:
    """The paper's own numbers (baseline, C-BEV) as result rows, with a centre guess beside Table 4's."""
    published = load_published()
    own = published[published["method"].isin(["baseline", "cbev"])]
    rows = own.drop(columns="table").drop_duplicates(list(claims.KEY)).assign(seed=seed, **PROTOCOL)
    centre = [{"dataset": "vigor", "split": s, "orientation": o, "method": "centre_guess", "variant": "",
               "metric": "median_m", "value": CENTRE_M, "seed": seed, **PROTOCOL}
              for s in ("same", "cross") for o in ("known", "unknown")]
    out = pd.concat([rows, pd.DataFrame(centre)], ignore_index=True)
    return out[RESULT_COLUMNS].fillna("").reset_index(drop=True)


def with_value(rows: pd.DataFrame, value: float, **key: str) -> pd.DataFrame:
    """`rows` with the value of the one row matching `key` replaced."""
    match = pd.Series(True, index=rows.index)
    for name, wanted in key.items():
        match &= rows[name].astype(str) == wanted
    assert match.sum() == 1, (key, int(match.sum()))
    out = rows.copy()
    out.loc[match, "value"] = value
    return out


def without(rows: pd.DataFrame, **key: str) -> pd.DataFrame:
    match = pd.Series(True, index=rows.index)
    for name, wanted in key.items():
        match &= rows[name].astype(str) == wanted
    assert match.any(), key
    return rows[~match].reset_index(drop=True)


def status(rows: pd.DataFrame, settings: dict = SETTINGS) -> dict[str, str]:
    frame = evaluate_claims(rows, settings)
    return dict(zip(frame["id"], frame["status"]))


def r1(method: str, dataset: str, split: str, orientation: str, value: float, variant: str = "",
       seed: int = 0) -> dict:
    return {"dataset": dataset, "split": split, "orientation": orientation, "method": method,
            "variant": variant, "metric": "r1", "value": value, "seed": seed, **PROTOCOL}


# ---------------------------------------------------------------- the claims as data

def test_claims_are_data_with_unique_ids():
    ids = [c.id for c in CLAIMS]
    assert len(ids) == len(set(ids)) == 47
    assert {c.table for c in CLAIMS} == {1, 2, 3, 4, 6, 7}
    assert all(c.kind in claims.KINDS for c in CLAIMS)
    assert all(c.threshold is None or c.threshold in SETTINGS for c in CLAIMS)


def test_cells_accept_the_variants_of_the_table_specs():
    """The default run ('') also stands for stride 8, the prior, k = 100, 0 m and C-BEV*."""
    assert Cell(3, "cbev", "stride8", "vigor", "same", "known", "r1").variants() == ("stride8", "")
    assert Cell(3, "cbev", "stride4", "vigor", "same", "known", "r1").variants() == ("stride4",)
    assert Cell(3, "cbev", "prior", "vigor", "same", "known", "r1").variants() == ("prior", "")
    assert Cell(3, "cbev", "noprior", "vigor", "same", "known", "r1").variants() == ("noprior",)
    assert Cell(7, "cbev", "mindist0", "vigor", "same", "known", "median_m").variants() == ("mindist0", "")
    assert Cell(6, "baseline", "metric19", "cvusa->cvact", "val", "known", "r1").variants() == ("metric19",)
    assert Cell(4, "centre_guess", "", "vigor", "same", "known", "median_m").variants() == ("",)


# ---------------------------------------------------------------- HOLDS, FAILS, N/A

def test_the_papers_numbers_satisfy_every_claim():
    assert set(status(paper_rows()).values()) == {"HOLDS"}


def test_no_results_make_every_claim_na():
    frame = evaluate_claims(pd.DataFrame(columns=RESULT_COLUMNS), SETTINGS)
    assert list(frame.columns) == list(CSV_COLUMNS) and len(frame) == len(CLAIMS)
    assert set(frame["status"]) == {"N/A"}
    assert frame["note"].str.startswith("no result for").all()


@pytest.mark.parametrize("claim, value, key", [
    # Table 1: C-BEV below the baseline; then gains: cross-area gain smaller, unknown gain smaller
    ("t1_cbev_above_baseline_cross_unknown", 31.14,
     dict(method="cbev", variant="", dataset="vigor", split="cross", orientation="unknown", metric="r1")),
    ("t1_gain_cross_above_same_known", 70.0,
     dict(method="cbev", variant="", dataset="vigor", split="cross", orientation="known", metric="r1")),
    ("t1_gain_unknown_above_known_same", 70.0,
     dict(method="cbev", variant="", dataset="vigor", split="same", orientation="unknown", metric="r1")),
    # Table 2: C-BEV a hair below the baseline
    ("t2_cbev_at_least_baseline_cvact_test_known", 72.34,
     dict(method="cbev", variant="", dataset="cvact", split="test", orientation="known", metric="r1")),
    ("t2_gain_unknown_above_known_cvusa_main", 92.5,
     dict(method="cbev", variant="", dataset="cvusa", split="main", orientation="unknown", metric="r1")),
    # Table 3: a stride at the baseline, no gain from the prior, R@1 falls with more candidates
    ("t3_stride16_above_baseline_cross", 61.26,
     dict(method="cbev", variant="stride16", dataset="vigor", split="cross", orientation="known", metric="r1")),
    ("t3_prior_raises_r1_same", 84.49,
     dict(method="cbev", variant="prior", dataset="vigor", split="same", orientation="known", metric="r1")),
    ("t3_k100_to_k1000_cross", 80.0,
     dict(method="cbev", variant="k1000", dataset="vigor", split="cross", orientation="known", metric="r1")),
    # Table 4: 0.333 of the centre guess's 14 m is 4.66 m; heading at the 15 degree threshold
    ("t4_position_below_centre_cross_known", 4.67,
     dict(method="cbev", variant="", dataset="vigor", split="cross", orientation="known", metric="median_m")),
    ("t4_heading_below_same", 15.0,
     dict(method="cbev", variant="", dataset="vigor", split="same", orientation="unknown", metric="median_deg")),
    # Table 6: C-BEV* at baseline*; baseline* below the baseline
    ("t6_cbev_star_above_baseline_star_cvact_cvusa_unknown", 35.49,
     dict(method="cbev", variant="metric19", dataset="cvact->cvusa", split="main", orientation="unknown",
          metric="r1")),
    ("t6_baseline_star_above_baseline_cvusa_cvact_known", 58.0,
     dict(method="baseline", variant="metric19", dataset="cvusa->cvact", split="val", orientation="known",
          metric="r1")),
    # Table 7: 50 m moves the median error by 30 % (2.58 m -> 3.36 m)
    ("t7_mindist50_median_same_known", 3.36,
     dict(method="cbev", variant="mindist50", dataset="vigor", split="same", orientation="known",
          metric="median_m")),
])
def test_a_planted_number_fails_its_claim_and_only_related_ones(claim, value, key):
    before = status(paper_rows())
    after = status(with_value(paper_rows(), value, **key))
    assert after[claim] == "FAILS"
    changed = {c for c in after if after[c] != before[c]}
    assert claim in changed and changed <= {c for c in after if c.startswith(claim[:3])}


def test_strict_and_non_strict_comparisons_at_equality():
    rows = paper_rows()
    same = dict(dataset="cvact", split="val", orientation="known", metric="r1", variant="")
    equal = with_value(rows, 91.42, method="cbev", **same)                   # C-BEV = baseline
    assert status(equal)["t2_cbev_at_least_baseline_cvact_val_known"] == "HOLDS"   # at least
    vigor = dict(dataset="vigor", split="same", orientation="known", metric="r1", variant="")
    assert status(with_value(rows, 78.25, method="cbev", **vigor))["t1_cbev_above_baseline_same_known"] == "FAILS"
    k = dict(dataset="vigor", split="cross", orientation="known", metric="r1", method="cbev")
    flat = with_value(with_value(rows, 80.01, variant="k10", **k), 80.01, variant="k1000", **k)
    assert status(flat)["t3_k10_to_k100_cross"] == status(flat)["t3_k100_to_k1000_cross"] == "HOLDS"


def test_thresholds_come_from_the_settings():
    rows = paper_rows()   # same-area known: 2.58 m against 14 m, a ratio of 0.184
    assert status(rows)["t4_position_below_centre_same_known"] == "HOLDS"
    tight = {**SETTINGS, "position_fraction_of_centre": 0.15, "heading_deg": 2.0, "mindist_relative_change": 0.1}
    after = status(rows, tight)
    assert after["t4_position_below_centre_same_known"] == "FAILS"
    assert after["t4_heading_below_same"] == "FAILS"            # 2.16 degrees
    assert after["t7_mindist50_median_cross_known"] == "FAILS"  # 2.86 m -> 3.31 m: 0.157
    assert after["t7_mindist50_median_same_unknown"] == "HOLDS"  # 2.81 m -> 2.81 m
    frame = evaluate_claims(rows, tight).set_index("id")
    assert "below 0.15 x the centre guess's" in frame.loc["t4_position_below_centre_same_known", "text"]
    with pytest.raises(Exception, match="claims.sd_factor"):
        evaluate_claims(rows, {k: v for k, v in SETTINGS.items() if k != "sd_factor"})


def test_a_missing_row_makes_its_claims_na_never_holds():
    rows = without(paper_rows(), method="centre_guess", split="cross", orientation="unknown")
    after = evaluate_claims(rows, SETTINGS).set_index("id")
    assert after.loc["t4_position_below_centre_cross_unknown", "status"] == "N/A"
    note = after.loc["t4_position_below_centre_cross_unknown", "note"]
    assert note == "no result for vigor/cross/unknown/centre_guess/-/median_m"
    assert (after["status"] == "N/A").sum() == 1
    # One of four cells of a gain comparison absent
    rows = without(paper_rows(), method="baseline", dataset="cvusa", orientation="known", metric="r1")
    after = status(rows)
    assert after["t2_gain_unknown_above_known_cvusa_main"] == "N/A"
    assert after["t2_cbev_at_least_baseline_cvusa_main_known"] == "N/A"
    # A stride without its own rows and not the default's: N/A; stride 8 falls back to the default run
    rows = without(without(paper_rows(), variant="stride16"), variant="stride8")
    after = evaluate_claims(rows, SETTINGS).set_index("id")
    assert after.loc["t3_stride16_above_baseline_same", "status"] == "N/A"
    assert after.loc["t3_stride8_above_baseline_same", "status"] == "HOLDS"
    assert after.loc["t3_stride8_above_baseline_same", "cell1_key"] == "vigor/same/known/cbev/-/r1"


def test_numbers_column_reads_both_values_and_the_difference():
    rows = pd.DataFrame([r1("cbev", "vigor", "same", "known", 31.2), r1("baseline", "vigor", "same", "known", 12.0)])
    frame = evaluate_claims(rows, SETTINGS).set_index("id")
    record = frame.loc["t1_cbev_above_baseline_same_known"]
    assert record["numbers"] == "C-BEV 31.20 vs baseline 12.00 (+19.20)"
    assert record["status"] == "HOLDS" and record["value"] == pytest.approx(19.2) and record["n_seeds"] == 1
    # The same two cells are Table 3's stride 8 (the default run) against the baseline; the rest lacks numbers
    assert frame.loc["t3_stride8_above_baseline_same", "numbers"] == "C-BEV stride 8 31.20 vs baseline 12.00 (+19.20)"
    others = frame.drop(index=["t1_cbev_above_baseline_same_known", "t3_stride8_above_baseline_same"])
    assert (others["status"] == "N/A").all()


# ---------------------------------------------------------------- several seeds

def _seeded(cbev: list[float], baseline: list[float]) -> pd.DataFrame:
    return pd.DataFrame([r1("cbev", "vigor", "same", "known", c, seed=s) for s, c in enumerate(cbev)]
                        + [r1("baseline", "vigor", "same", "known", b, seed=s) for s, b in enumerate(baseline)])


CLAIM = "t1_cbev_above_baseline_same_known"


def test_a_positive_mean_difference_under_two_sd_fails():
    # Differences +1, +5, -2: mean +1.33, sd 3.51
    record = evaluate_claims(_seeded([11.0, 15.0, 8.0], [10.0, 10.0, 10.0]), SETTINGS).set_index("id").loc[CLAIM]
    assert record["value"] > 0 and record["status"] == "FAILS"
    assert record["n_seeds"] == 3 and record["seeds"] == "0,1,2"
    assert "±" in record["numbers"] and "3 seeds" in record["numbers"]
    # The same mean difference with a small spread holds
    assert status(_seeded([11.3, 11.4, 11.3], [10.0, 10.0, 10.0]))[CLAIM] == "HOLDS"
    # sd_factor is a setting: at 0 the positive mean is enough
    assert status(_seeded([11.0, 15.0, 8.0], [10.0, 10.0, 10.0]), {**SETTINGS, "sd_factor": 0.0})[CLAIM] == "HOLDS"


def test_seeds_are_paired():
    """Each seed's C-BEV is one point above its baseline: sd 0 of the difference, though each method
    varies by 10 points over the seeds."""
    record = evaluate_claims(_seeded([10.0, 20.0, 30.0], [9.0, 19.0, 29.0]), SETTINGS).set_index("id").loc[CLAIM]
    assert record["status"] == "HOLDS" and record["sd"] == pytest.approx(0.0)
    assert record["cell1_sd"] == pytest.approx(10.0)


def test_cells_of_different_seeds_are_na():
    rows = _seeded([11.0, 12.0, 13.0], [10.0, 10.0])
    record = evaluate_claims(rows, SETTINGS).set_index("id").loc[CLAIM]
    assert record["status"] == "N/A" and "different seeds" in record["note"]


def test_means_over_seeds_alone_are_na_and_per_seed_rows_win():
    mean = pd.DataFrame([{**r1("cbev", "vigor", "same", "known", 12.0), "seed": "0,1,2"},
                         {**r1("baseline", "vigor", "same", "known", 10.0), "seed": "0,1,2"}])
    record = evaluate_claims(mean, SETTINGS).set_index("id").loc[CLAIM]
    assert record["status"] == "N/A" and "per-seed" in record["note"]
    both = pd.concat([mean, _seeded([12.0, 12.1, 11.9], [10.0, 10.1, 9.9])], ignore_index=True)
    assert status(both)[CLAIM] == "HOLDS"


def test_one_cell_and_seed_with_two_values_is_an_error():
    rows = pd.DataFrame([r1("cbev", "vigor", "same", "known", 12.0), r1("cbev", "vigor", "same", "known", 13.0)])
    with pytest.raises(DataError, match="vigor/same/known/cbev/-/r1"):
        evaluate_claims(rows, SETTINGS)


# ---------------------------------------------------------------- a real flavour's rows

@pytest.mark.parametrize("flavour", ["synthetic", "smoke"])
def test_runs_on_a_real_flavours_rows(flavour):
    rows = read_result_files([REPO / "tests" / "expected" / f"{flavour}.csv"])
    frame = evaluate_claims(rows, SETTINGS)
    assert list(frame["id"]) == [c.id for c in CLAIMS]
    assert set(frame["status"]) <= {"HOLDS", "FAILS"}        # every number the claims need is there
    decided = frame[frame["status"] != "N/A"]
    assert (decided["numbers"] != "-").all() and (decided["n_seeds"] == 1).all()
    # Without the cross-dataset rows exactly Table 6's claims lose their numbers
    partial = evaluate_claims(rows[~rows["dataset"].str.contains("->")], SETTINGS)
    assert set(partial.loc[partial["status"] == "N/A", "id"]) == {c.id for c in CLAIMS if c.table == 6}
    markdown = claims.render_markdown(frame, SETTINGS, rows)
    assert markdown.startswith(f"**{claims.summary_line(frame)}**") and "synthetic world" in markdown
    assert markdown.count("\n| t") == len(CLAIMS)


# ---------------------------------------------------------------- command line and rule

def _write(path: Path, rows: pd.DataFrame) -> Path:
    write_csv(rows[RESULT_COLUMNS], path, float_format="%.4f")
    return path


def test_cli_end_to_end(tmp_path, run_cbev):
    tables = [_write(tmp_path / f"table{n}.csv", paper_rows()) for n in (1, 4)]   # shared rows, once each
    md, csv = tmp_path / "out" / "claims.md", tmp_path / "out" / "claims.csv"
    done = run_cbev("claims", "--results", *tables, "--out-md", md, "--out-csv", csv)
    assert done.returncode == 0, done.stderr
    assert "claims: 47 HOLDS, 0 FAILS, 0 N/A" in done.stdout
    assert md.read_text().startswith("**claims: 47 HOLDS, 0 FAILS, 0 N/A (47 claims)**")
    frame = pd.read_csv(csv, keep_default_na=False)
    assert list(frame.columns) == list(CSV_COLUMNS) and len(frame) == len(CLAIMS)


def test_cli_bad_input_names_the_file(tmp_path, run_cbev):
    bad = tmp_path / "table1.csv"
    write_csv(paper_rows().drop(columns="labels"), bad)
    md, csv = tmp_path / "claims.md", tmp_path / "claims.csv"
    done = run_cbev("claims", "--results", bad, "--out-md", md, "--out-csv", csv)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "labels" in lines[0], done.stderr
    assert not md.exists() and not csv.exists()


def test_snakemake_claims_rule(tmp_path):
    """The real rule on handmade collected tables (only the claims rule may run)."""
    for n in (1, 2, 3, 4, 6, 7):
        _write(tmp_path / "results" / "data" / f"table{n}.csv", paper_rows())
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(REPO / "workflow" / "Snakefile"), "-d", str(tmp_path), "-c1",
         "--configfile", str(REPO / "config" / "config.yaml"), "--allowed-rules", "claims", "--", "claims"],
        cwd=tmp_path, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert (tmp_path / "tables" / "claims.md").read_text().startswith("**claims: 47 HOLDS")
    assert len(pd.read_csv(tmp_path / "tables" / "claims.csv")) == len(CLAIMS)
    assert "47 HOLDS" in (tmp_path / "logs" / "claims.log").read_text()
