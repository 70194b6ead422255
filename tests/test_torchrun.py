"""`cbev train` under torchrun: two CPU processes (gloo), each with half of every batch, train the model
that one process trains on the whole batches, for both stages, and log the same numbers."""
from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest
import torch
from conftest import cli_env, model_weights

from cbev.config import REPO_ROOT

TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
LR = 1.0e-3
STAGE = {"epochs": 1, "batch_size": 4, "lr": LR, "warmup_epochs": 0, "checkpoint_every": 100, "mining_every": 1}
# Its gradient is zero in exact arithmetic (a per-bin constant does not change the softmax over image
# rows), so AdamW's normalised step turns the float noise of any other summation order into steps of
# size lr: it is compared separately below.
DEGENERATE = "bev.depth_head.bias"


def _train(world, stage: str, out, *, launcher: list[str], batch_size: int = 4, mining=None):
    sizes = {**STAGE, "batch_size": batch_size}
    args = world.train_args(stage, out, mining, overlay=world.overlay_with(train={"stage1": sizes, "stage2": sizes}))
    return subprocess.run([*launcher, "-m", "cbev", *args], capture_output=True, text=True, cwd=REPO_ROOT,
                          env=cli_env(), timeout=600)


@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_two_processes_train_the_one_process_model(training_world, tmp_path, stage):
    mining = None
    if stage == "stage2":  # both runs mine their batches with the same stage-1 model
        mining = tmp_path / "miner" / "model.pt"
        assert _train(training_world, "stage1", mining.parent, launcher=[sys.executable]).returncode == 0
    one = _train(training_world, stage, tmp_path / "one", launcher=[sys.executable], mining=mining)
    two = _train(training_world, stage, tmp_path / "two", launcher=TORCHRUN, mining=mining)
    assert one.returncode == 0, one.stderr[-3000:]
    assert two.returncode == 0, two.stderr[-3000:]
    assert two.stdout.count("wrote") == 1  # only rank 0 writes and reports

    log_one, log_two = pd.read_csv(tmp_path / "one" / "log.csv"), pd.read_csv(tmp_path / "two" / "log.csv")
    for column in ("loss", "in_batch_r1", "lr"):  # logged over all ranks' share of each batch
        assert log_two[column].tolist() == pytest.approx(log_one[column].tolist(), rel=1e-5, abs=1e-7), column

    w_one, w_two = model_weights(tmp_path / "one" / "model.pt"), model_weights(tmp_path / "two" / "model.pt")
    assert list(w_one) == list(w_two)
    # Without gradient synchronisation every tensor differs by about 2 lr (measured: 124 of 124 at 3e-3).
    for name in w_one:
        if name != DEGENERATE:
            torch.testing.assert_close(w_two[name], w_one[name], rtol=0, atol=1e-5, msg=name)
    if DEGENERATE in w_one:  # two steps (8 training panoramas, batches of 4) of at most about lr in each run
        assert (w_two[DEGENERATE] - w_one[DEGENERATE]).abs().max() <= 4 * LR


def test_a_batch_that_does_not_split_over_the_processes_is_an_error(training_world, tmp_path):
    proc = _train(training_world, "stage1", tmp_path / "odd", launcher=TORCHRUN, batch_size=3)
    assert proc.returncode != 0
    assert "train.stage1.batch_size" in proc.stderr and "2 processes" in proc.stderr
    assert not (tmp_path / "odd" / "model.pt").exists()


def test_processes_share_the_commands_threads():
    # Under torchrun, the rule's threads are split among the processes on the machine, never multiplied.
    from cbev.cli import threads_per_process
    assert threads_per_process(4, {}) == 4
    assert threads_per_process(4, {"LOCAL_WORLD_SIZE": "2"}) == 2
    assert threads_per_process(3, {"LOCAL_WORLD_SIZE": "2"}) == 1
    assert threads_per_process(1, {"LOCAL_WORLD_SIZE": "4"}) == 1
    assert threads_per_process(8, {"LOCAL_WORLD_SIZE": "bad"}) == 8
