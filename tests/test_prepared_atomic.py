"""The prepared folder is replaced as a whole, checked when opened, and leaves no temporaries behind
after an error, SIGTERM or SIGKILL (a rerun then succeeds)."""
import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cbev.data import prepare as prepare_module
from cbev.data.dataset import PreparedData
from cbev.errors import DataError
from conftest import cli_env

OUTPUTS = sorted(["queries.csv", "references.csv", "pano.npy", "aerial_stage1.npy", "aerial_stage2.npy",
                  "aerial_cross.npy"])

# `cbev prepare` slowed to 50 ms per panorama, so that a signal arrives while it writes.
SLOW_PREPARE = """
import sys, time
import cbev.data.prepare as prepare
resize = prepare.resize_plain
prepare.resize_plain = lambda image, size: (time.sleep(0.05), resize(image, size))[1]
from cbev.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture
def cvusa_job(tiny_datasets, tmp_path, prepare_overlay):
    """(command line of `cbev prepare` for the tiny CVUSA tree, its output folder)."""
    out = tmp_path / "work" / "prepared" / "cvusa"
    overlay = prepare_overlay(tmp_path / "work", {"cvusa": tiny_datasets / "cvusa"})
    args = ["prepare", "--dataset", "cvusa", "--out", str(out), "--config-json", json.dumps(overlay)]
    return args, out


def _run(args, slow=False, **kw):
    code = ["-c", SLOW_PREPARE] if slow else ["-m", "cbev"]
    return subprocess.Popen([sys.executable, *code, *args], env=cli_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _temporaries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob(".*.tmp"))


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _wait_for_writing(folder: Path, timeout: float = 60) -> None:
    """Until the job has its temporary folder with a memory-mapped array in it."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if any((t / "pano.npy").exists() for t in folder.glob(".cvusa.*.tmp")):
            return
        time.sleep(0.02)
    raise AssertionError("prepare never started writing")


@pytest.mark.parametrize("failing", [1, 2, 3])
def test_a_failure_while_renaming_never_mixes_two_preparations(failing, cvusa_job, monkeypatch, tiny_datasets,
                                                               tmp_path, prepare_overlay):
    """The n-th rename into the prepared folder fails (a kill between renames): the folder then holds
    the old preparation, or the new one whole, or nothing; never new index tables beside old arrays."""
    from cbev.config import load_config

    args, out = cvusa_job
    assert _run(args).wait() == 0
    before = _snapshot(out)
    overlay = copy.deepcopy(prepare_overlay(tmp_path / "work", {"cvusa": tiny_datasets / "cvusa"}))
    overlay["prepare"]["sizes"]["cvusa"]["aerial_px"] = 32  # a preparation that differs in every file
    config = load_config([], overrides=overlay, consistency=False)
    real_replace, placed = os.replace, []

    def replace(src, dst):
        if (Path(dst) == out or Path(dst).parent == out) and not Path(dst).name.startswith("."):
            placed.append(dst)
            if len(placed) == failing:
                raise OSError("killed between renames")
        return real_replace(src, dst)
    monkeypatch.setattr(os, "replace", replace)
    try:
        prepare_module.prepare_dataset("cvusa", config, out)
    except OSError:
        pass
    monkeypatch.undo()
    if out.exists():  # old or new, the arrays and the index tables must come from one preparation
        data = PreparedData.open(out)
        px = data.arrays["aerial_stage1"].shape[1]
        assert {a.shape[1] for name, a in data.arrays.items() if name != "pano"} == {px}
        assert np.allclose(data.references["m_per_px_stage1"] * px, data.references["side_m"])
        assert px == 16 or _snapshot(out) != before
    assert _run(args).wait() == 0  # and a rerun recovers, sweeping what the failure left
    assert _snapshot(out) == before and _temporaries(out.parent) == []


def test_open_refuses_arrays_that_do_not_match_the_index(cvusa_job, tmp_path):
    args, out = cvusa_job
    assert _run(args).wait() == 0
    PreparedData.open(out)  # the control
    pano = np.load(out / "pano.npy")
    np.save(out / "pano.npy", pano[:-1])  # one image fewer than queries.csv lists
    with pytest.raises(DataError, match="holds .* images but queries.csv lists"):
        PreparedData.open(out)
    (out / "aerial_cross.npy").unlink()
    with pytest.raises(DataError) as missing:
        PreparedData.open(out)
    assert missing.value.path == str(out / "aerial_cross.npy")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killed_prepare_then_rerun(sig, cvusa_job):
    """SIGTERM: exit 143 with no temporaries; SIGKILL leaves them, and the rerun sweeps them away.
    Either way the rerun writes the same bytes as an uninterrupted run."""
    args, out = cvusa_job
    assert _run(args).wait() == 0
    reference = _snapshot(out)
    proc = _run(args, slow=True)
    _wait_for_writing(out.parent)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM, err
        assert "terminated (SIGTERM)" in err and "Traceback" not in err
        assert _temporaries(out.parent) == []
    else:
        assert proc.returncode == -signal.SIGKILL
        assert _temporaries(out.parent) != []  # the case the sweep exists for
    rerun = _run(args)
    assert rerun.wait() == 0, rerun.stderr.read()
    assert _temporaries(out.parent) == []
    assert sorted(p.name for p in out.iterdir()) == OUTPUTS
    assert _snapshot(out) == reference
