"""Same seed, same bytes: two independent command-line runs of preprocessing, training (both stages)
and evaluation write identical files (log.csv but for its wall-clock 'seconds' column)."""
from __future__ import annotations

import json

import pytest

DATASETS = ("vigor", "cvusa", "cvact")


@pytest.mark.parametrize("dataset", DATASETS)
def test_prepare_twice_gives_identical_bytes(dataset, tiny_datasets, tmp_path, run_cbev, prepare_overlay):
    roots = {name: tiny_datasets / name for name in DATASETS}
    outs = []
    for run in ("a", "b"):
        out = tmp_path / run / "prepared" / dataset
        overlay = json.dumps(prepare_overlay(tmp_path / run, roots))
        proc = run_cbev("prepare", "--dataset", dataset, "--out", out, "--config-json", overlay, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        outs.append(out)
    names = sorted(p.name for p in outs[0].iterdir())
    assert names == sorted(p.name for p in outs[1].iterdir())
    assert {"queries.csv", "references.csv", "pano.npy", "aerial_stage1.npy"} <= set(names)
    for name in names:
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name


def test_training_and_evaluation_twice_give_identical_results(training_world, reference_run, tmp_path,
                                                              assert_same_training):
    run = tmp_path / "again"
    training_world.train_and_evaluate(run)
    for stage in ("stage1", "stage2"):
        assert_same_training(reference_run / stage, run / stage)
        log = (run / stage / "log.csv").read_text().splitlines()
        assert len(log) == 1 + 2  # header and one row per epoch
    assert (run / "eval.csv").read_bytes() == (reference_run / "eval.csv").read_bytes()
    assert len((run / "eval.csv").read_text().splitlines()) > 1


def test_result_rows_say_where_they_were_measured(reference_run):
    import timm
    import torch

    from cbev.results import read_results

    rows = read_results(reference_run / "eval.csv")
    versions = f"cpu (1 threads); torch {torch.__version__}, timm {timm.__version__}"
    assert (rows["device"].str.startswith(versions)).all()
    # stage 2 reranked on the CPU; which matching path ran is recorded with it
    assert rows["device"].str.contains("; matching on cpu: (?:fused CPU kernel|PyTorch path)$").all()
