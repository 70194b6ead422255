"""The package as a wheel (not an editable install): what it holds, and where it finds the repository's files."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # from a copy of the tracked files: setuptools writes build/ beside the sources
    source = out / "source"
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                            text=True, check=True).stdout.split("\n")
    for name in filter(None, listed):
        if (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    # the lock pins the build backend, so the wheel builds offline
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(out), str(source)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    [path] = out.glob("cbev-*.whl")
    return path


def test_wheel_holds_the_package_the_kernel_source_and_the_licence(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"cbev/cli.py", "cbev/localize.py", "cbev/models/csrc/match_kernel.cpp"} <= names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    metadata = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert "License-Expression: MIT" in text and "Provides-Extra: workflow" in text
    assert not any(n.startswith(("tests/", "config/", "workflow/")) for n in names)


def _run_installed(wheel: Path, where: Path, *args: str) -> subprocess.CompletedProcess:
    """`python -m cbev ARGS` with the wheel's package (unpacked) instead of this checkout's, from `where`."""
    site = where.parent / "site"
    if not site.exists():
        zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, "-m", "cbev", *args], cwd=where, env=env, capture_output=True, text=True)


def test_installed_package_reads_the_checkout_it_runs_in(wheel, tmp_path):
    nowhere = tmp_path / "nowhere"
    nowhere.mkdir()
    helped = _run_installed(wheel, nowhere, "--help")
    assert helped.returncode == 0 and "localize" in helped.stdout
    # outside a checkout: the default config is missing, and the error says where to run from
    lost = _run_installed(wheel, nowhere, "check-config")
    assert lost.returncode == 2 and "run from a checkout of the repository" in lost.stderr
    # in a checkout (its config, schema and published numbers), the installed package finds them
    checkout = tmp_path / "checkout"
    for name in ("config/config.yaml", "workflow/schemas/config.schema.yaml", "results/published.csv"):
        (checkout / name).parent.mkdir(parents=True, exist_ok=True)
        (checkout / name).write_bytes((REPO / name).read_bytes())
    ok = _run_installed(wheel, checkout, "check-config")
    assert ok.returncode == 0 and "config OK (flavour synthetic)" in ok.stdout, ok.stderr
    found = subprocess.run([sys.executable, "-c", "import cbev.config as c, cbev.report.published as p; "
                            "print(c.DEFAULT_CONFIG); print(p.DEFAULT_PATH)"],
                           cwd=checkout, env={**os.environ, "PYTHONPATH": str(tmp_path / "site")},
                           capture_output=True, text=True)
    assert found.stdout.split() == [str(checkout / "config" / "config.yaml"),
                                    str(checkout / "results" / "published.csv")], found.stderr
