"""A training job killed with SIGKILL, then rerun, resumes from its last checkpoint and ends with the
weights and log of an uninterrupted run.

The job runs through the command line under a small driver that blocks at a chosen point, so the
SIGKILL the test sends lands there and never races the end of training:
- 'mid-epoch': once a checkpoint inside the second epoch is written (stage 1 has re-mined its
  negatives by then), the next batch trains and the job blocks: that update is lost by the kill;
- 'end-of-training': right after the checkpoint of the last epoch, before model.pt and log.csv.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

EPOCHS = 2  # TRAIN_STAGE["epochs"] of the training world

# Wraps two functions the training loop calls (names as imported in cbev.train.trainer).
DRIVER = r"""
import sys, time
from pathlib import Path

import cbev.train.trainer as trainer
from cbev.cli import main

marker, kill_at, epochs = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
state = {"mid_epoch": False}
save, recall = trainer.save_checkpoint, trainer.in_batch_recall_at_1


def block():
    marker.write_text(kill_at + "\n")
    time.sleep(600)


def saving(*args, **kwargs):
    path = save(*args, **kwargs)
    extra = kwargs["extra"]
    state["mid_epoch"] = extra["epoch"] >= 1 and extra["batch"] > 0
    if kill_at == "end-of-training" and (extra["epoch"], extra["batch"]) == (epochs, 0):
        block()
    return path


def recalling(*args, **kwargs):
    value = recall(*args, **kwargs)
    if kill_at == "mid-epoch" and state["mid_epoch"]:  # this batch's update is in no checkpoint
        block()
    return value


trainer.save_checkpoint, trainer.in_batch_recall_at_1 = saving, recalling
sys.exit(main(sys.argv[4:]))
"""


def _kill_at(kill_at: str, args: list[str], tmp_path: Path) -> None:
    """Run `cbev train ARGS` until it blocks at `kill_at`, then SIGKILL it."""
    marker, log = tmp_path / "blocked", tmp_path / "killed.log"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(marker), kill_at, str(EPOCHS), *args],
                                stdout=out, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 240
        while not marker.exists():
            if proc.poll() is not None:
                pytest.fail(f"training ended (status {proc.returncode}) before the kill:\n"
                            + log.read_text()[-3000:])
            if time.monotonic() > deadline:
                pytest.fail(f"training never reached the point {kill_at!r}")
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:  # never leave a blocked job behind
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("stage, kill_at, checkpoint, epochs_rerun", [
    pytest.param("stage1", "mid-epoch", (1, 1), [2], id="stage1-mid-epoch"),
    pytest.param("stage2", "mid-epoch", (1, 1), [2], id="stage2-mid-epoch"),
    pytest.param("stage1", "end-of-training", (EPOCHS, 0), [], id="stage1-end-of-training"),
])
def test_killed_training_resumes_to_the_uninterrupted_result(stage, kill_at, checkpoint, epochs_rerun,
                                                            training_world, reference_run, tmp_path,
                                                            run_cbev, assert_same_training):
    out = tmp_path / stage
    mining = reference_run / "stage1" / "model.pt" if stage == "stage2" else None
    args = training_world.train_args(stage, out, mining)

    _kill_at(kill_at, args, tmp_path)
    # Killed: no final outputs, no temporary file, one checkpoint at (epoch, batch done in it).
    assert not (out / "model.pt").exists() and not (out / "log.csv").exists()
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["last.pt"]
    extra = torch.load(out / "checkpoints" / "last.pt", weights_only=True)["extra"]
    assert (extra["epoch"], extra["batch"]) == checkpoint

    proc = run_cbev(*args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # It resumed: only the epochs after the checkpoint are trained again ...
    trained = [e for e in range(1, EPOCHS + 1) if f"{stage} epoch {e}:" in proc.stdout]
    assert trained == epochs_rerun, proc.stdout
    # ... and it ends where the uninterrupted run did.
    assert_same_training(reference_run / stage, out)


def _trained_epochs(proc, stage: str = "stage1") -> list[int]:
    return [e for e in range(1, EPOCHS + 1) if f"{stage} epoch {e}:" in proc.stdout]


def test_a_finished_training_leaves_no_checkpoint_to_resume(training_world, reference_run, tmp_path, run_cbev,
                                                           assert_same_training):
    """Once model.pt is written the checkpoint is retired: the job rerun (Snakemake removes model.pt
    first, -R / --forcerun) trains every epoch again instead of returning the old weights."""
    out = tmp_path / "run"
    args = training_world.train_args("stage1", out)
    first = run_cbev(*args)
    assert first.returncode == 0, first.stderr[-3000:]
    assert not (out / "checkpoints").exists()
    (out / "model.pt").unlink()
    again = run_cbev(*args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert _trained_epochs(again) == [1, 2]
    assert_same_training(reference_run / "stage1", out)


def _finished_checkpoint(training_world, tmp_path: Path, out: Path, prepared: Path | None = None) -> None:
    """A last.pt at the end of training (killed before model.pt): what a finished job used to leave."""
    args = training_world.train_args("stage1", out)
    if prepared is not None:
        args[args.index("--prepared") + 1] = str(prepared)
    _kill_at("end-of-training", args, tmp_path)
    assert (out / "checkpoints" / "last.pt").is_file()


def test_a_checkpoint_of_another_configuration_is_set_aside(training_world, tmp_path, run_cbev,
                                                           assert_same_training):
    """A checkpoint of the last epoch, left in the folder of a run with another seed, is not resumed
    (that would train nothing): it is renamed aside, the run starts afresh and ends as it does without it."""
    def args(out):
        return training_world.train_args("stage1", out, overlay=training_world.overlay_with(seed=1))

    stale = tmp_path / "stale"
    _finished_checkpoint(training_world, tmp_path, stale)
    proc = run_cbev(*args(stale))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "written by another configuration" in proc.stdout
    assert _trained_epochs(proc) == [1, 2]
    assert (stale / "checkpoints" / "last.pt.foreign").is_file()
    fresh = run_cbev(*args(tmp_path / "fresh"))
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert_same_training(tmp_path / "fresh", stale)


def test_a_checkpoint_of_other_prepared_data_is_set_aside(training_world, tmp_path, run_cbev):
    """Same config, but the prepared data was rewritten since the checkpoint: the run trains afresh."""
    prepared = tmp_path / "prepared"
    shutil.copytree(training_world.prepared, prepared)
    out = tmp_path / "run"
    _finished_checkpoint(training_world, tmp_path, out, prepared)
    os.utime(prepared / "pano.npy")  # e.g. `prepare` rerun after a change of prepare.sizes
    args = training_world.train_args("stage1", out)
    args[args.index("--prepared") + 1] = str(prepared)
    proc = run_cbev(*args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _trained_epochs(proc) == [1, 2]


def test_an_unreadable_checkpoint_is_kept_aside_not_deleted(training_world, tmp_path, run_cbev):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "last.pt").write_bytes(b"PK\x03\x04 truncated")
    proc = run_cbev(*training_world.train_args("stage1", out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "unreadable" in proc.stdout
    assert (out / "checkpoints" / "last.pt.unreadable").read_bytes() == b"PK\x03\x04 truncated"
    assert _trained_epochs(proc) == [1, 2]
