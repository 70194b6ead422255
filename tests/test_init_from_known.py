"""Unknown-orientation trainings that start from their known-orientation twin (train.init_unknown_from_known)."""
from __future__ import annotations

import re

import torch
from conftest import model_weights
from test_workflow import _snakemake

from cbev.config import REPO_ROOT

TINY_LR = 1e-30  # an update far below float32 resolution: the trained weights are the starting weights


def _train_unknown_stage2(training_world, out, init=None):
    train = training_world.overlay["train"]
    overlay = training_world.overlay_with(train={**train, "stage2": {**train["stage2"], "lr": TINY_LR, "epochs": 2}})
    args = training_world.train_args("stage2", out, orientation="unknown", overlay=overlay)
    return args + (["--init-model", str(init)] if init is not None else [])


def test_unknown_training_starts_from_the_known_weights(training_world, reference_run, tmp_path):
    known = reference_run / "stage2" / "model.pt"
    training_world.check(_train_unknown_stage2(training_world, tmp_path / "init", init=known))
    training_world.check(_train_unknown_stage2(training_world, tmp_path / "scratch"))
    start, init, scratch = model_weights(known), model_weights(tmp_path / "init" / "model.pt"), \
        model_weights(tmp_path / "scratch" / "model.pt")
    assert all(torch.equal(start[k], init[k]) for k in start)
    assert not all(torch.equal(start[k], scratch[k]) for k in start)  # without it: fresh weights


def test_initial_weights_of_another_stage_are_an_error(training_world, reference_run, tmp_path, run_cbev):
    stage1 = reference_run / "stage1" / "model.pt"
    proc = run_cbev(*_train_unknown_stage2(training_world, tmp_path / "bad", init=stage1))
    assert proc.returncode == 2
    assert str(stage1) in proc.stderr and "stage1 model" in proc.stderr
    assert not (tmp_path / "bad" / "model.pt").exists()


def _unknown_stage2_inputs(*extra: str) -> str:
    """The dry-run plan (with shell commands) of one unknown-orientation stage-2 model."""
    out = _snakemake(["-n", "--forceall", "--nolock", "-p",
                      "results/models/vigor-cross/unknown/stage2/mindist50/seed0/model.pt", *extra], REPO_ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_dag_trains_the_known_twin_first_when_configured():
    plan = _unknown_stage2_inputs()
    assert "--init-model results/models/vigor-cross/known/stage2/mindist50/seed0/model.pt" in plan
    assert "--init-model results/models/vigor-cross/known/stage1/default/seed0/model.pt" in plan
    assert re.search(r"--out results/models/vigor-cross/known/stage2/mindist50/seed0\b", plan)
    smoke = _unknown_stage2_inputs("--configfile", "config/smoke.yaml")
    assert "--init-model" not in smoke
