"""`cbev evaluate --per-query`: one row per test query, and the result rows are its averages."""
from __future__ import annotations

import numpy as np
import pandas as pd

from cbev.eval.metrics import recall_at_k


def test_per_query_rows_are_what_the_result_rows_average(training_world, reference_run, tmp_path):
    out, per_query = tmp_path / "eval.csv", tmp_path / "queries.csv"
    args = training_world.evaluate_args(reference_run)
    args[args.index("--out") + 1] = str(out)
    training_world.check(args + ["--per-query", str(per_query)])

    rows = pd.read_csv(out)
    assert rows.equals(pd.read_csv(reference_run / "eval.csv"))  # the flag changes no result row
    table = pd.read_csv(per_query)
    queries = pd.read_csv(training_world.prepared / "queries.csv")
    test = queries[queries["split_same"] == "test"]
    assert list(table["query"]) == list(test["name"])
    assert list(table["city"]) == list(test["city"])
    references = pd.read_csv(training_world.prepared / "references.csv")
    assert list(table["positive"]) == list(references["name"].to_numpy()[test["pos"].to_numpy()])

    def value(method: str, metric: str, variant: str = "") -> float:
        hit = rows[(rows["method"] == method) & (rows["metric"] == metric) & (rows["variant"].fillna("") == variant)]
        assert len(hit) == 1, (method, metric, variant)
        return float(hit["value"].iloc[0])

    for column, method, variant in (("rank_baseline", "baseline", ""), ("rank_cbev", "cbev", ""),
                                    ("rank_cbev_noprior", "cbev", "noprior")):
        ranks = table[column].to_numpy()
        assert ranks.min() >= 1
        recall = recall_at_k(ranks - 1, (1, 5))
        assert np.isclose(recall[1], value(method, "r1", variant), atol=1e-4)
        assert np.isclose(recall[5], value(method, "r5", variant), atol=1e-4)
    assert np.isclose(table["error_m_cbev"].median(), value("cbev", "median_m"), atol=1e-3)
    assert np.isclose(table["error_m_centre_guess"].mean(), value("centre_guess", "mean_m"), atol=1e-3)
    assert "error_deg_cbev" not in table  # known orientation: no heading to estimate
