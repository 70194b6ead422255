"""The workflow's conda environment carries the lock's pins itself (no path that depends on the working
directory), so Snakemake's hash of the file changes, and the environment is rebuilt, when the lock does."""
from pathlib import Path

import pytest

from cbev.conda_env import lock_pins, render
from cbev.errors import DataError

REPO = Path(__file__).resolve().parents[1]


def test_committed_env_file_is_the_rendering_of_the_lock():
    committed = (REPO / "workflow" / "envs" / "cbev.yaml").read_text()
    assert committed == render(REPO / "environment.lock"), "run `python -m cbev conda-env` and commit the file"
    assert "../" not in committed and " -r " not in committed and " -e " not in committed
    pins = lock_pins(REPO / "environment.lock")
    assert any(p.startswith("torch==") for p in pins) and all(f"      - {p}\n" in committed for p in pins)


def test_a_changed_lock_changes_the_file(tmp_path):
    lock = tmp_path / "environment.lock"
    lock.write_text("# pins\ntimm==1.0.31\n\ntorch==2.14.1\n")
    before = render(lock)
    lock.write_text("timm==1.0.31\ntorch==2.15.0\n")
    assert render(lock) != before and before.endswith("      - timm==1.0.31\n      - torch==2.14.1\n")


def test_a_line_that_is_no_pin_names_file_and_line(tmp_path):
    lock = tmp_path / "environment.lock"
    lock.write_text("timm==1.0.31\ntorch>=2\n")
    with pytest.raises(DataError, match="line 2") as err:
        render(lock)
    assert str(lock) in str(err.value)


def test_cli_writes_the_file(tmp_path, run_cbev):
    out = tmp_path / "env.yaml"
    done = run_cbev("conda-env", "--lock", REPO / "environment.lock", "--out", out)
    assert done.returncode == 0 and out.read_text() == render(REPO / "environment.lock")
