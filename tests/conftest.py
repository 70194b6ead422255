"""Shared fixtures: the reference data beside the repository (real label files, the paper)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared reference folder next to the repository; tests that need it skip without it."""
    if not SHARED.is_dir():
        pytest.skip(f"reference data folder {SHARED} is absent")
    return SHARED


@pytest.fixture(scope="session", autouse=True)
def native_kernel_cache(tmp_path_factory) -> Path:
    """The fused matching kernel is compiled once per test run into a temporary cache (never ~/.cache);
    command-line runs in subprocesses inherit it."""
    path = tmp_path_factory.mktemp("cbev-cache")
    os.environ["CBEV_CACHE_DIR"] = str(path)
    return path


# ---------------------------------------------------------------- end-to-end runs of the command line
# Tests of bad input, determinism and resume run `python -m cbev ...` in subprocesses, as the
# workflow's rules do, on tiny synthetic datasets written once per test run.
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from typing import Callable  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
SMOKE_CONFIG = REPO_ROOT / "config" / "smoke.yaml"

# The smallest synthetic datasets the writers accept (3 x 3 VIGOR tiles per city: one interior
# search region, two panoramas), so that each end-to-end case costs well under a second.
TINY_SYNTHETIC = {
    "seed": 0,
    "vigor": {"tiles_per_side": 3, "panos_per_region": 2, "aerial_px": 32, "pano_size": [16, 32]},
    "cvusa": {"n_train": 8, "n_test": 4, "aerial_px": 32, "pano_size": [16, 64]},
    "cvact": {"n_train": 8, "n_val": 4, "n_test": 4, "aerial_px": 32, "pano_size": [16, 32]},
}
TINY_PREPARE = {
    "val_block_m": 40.0,
    "sizes": {"vigor": {"aerial_px": 16, "pano_size": [16, 32], "stage2_m_per_px": 4.0},
              "cvusa": {"aerial_px": 16, "pano_size": [16, 64], "stage2_m_per_px": 12.0},
              "cvact": {"aerial_px": 16, "pano_size": [16, 32], "stage2_m_per_px": 4.5}},
}

# Training runs: a VIGOR world of 4 x 4 tiles per city (11 same-area training panoramas), the
# smoke model and sizes, batches of 3 (3 batches an epoch) and a checkpoint after every batch.
TRAIN_SYNTHETIC = {"vigor": {"tiles_per_side": 4, "panos_per_region": 2, "aerial_px": 64,
                             "pano_size": [32, 64]}}
TRAIN_STAGE = {"epochs": 2, "batch_size": 3, "checkpoint_every": 1, "mining_every": 1, "random_epochs": 0}


def cli_env() -> dict:
    """Environment of a command-line run: one thread, so runs are cheap and comparable."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def cbev_command(*args: object) -> list[str]:
    return [sys.executable, "-m", "cbev", *map(str, args)]


def _run_cbev(*args: object, cwd: Path = REPO_ROOT, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(cbev_command(*args), capture_output=True, text=True, cwd=cwd, env=cli_env(),
                          timeout=timeout)


@pytest.fixture(scope="session")
def run_cbev() -> Callable[..., subprocess.CompletedProcess]:
    """Run `python -m cbev ARGS...` (from `cwd`, default the repository); returns the finished process."""
    return _run_cbev


@pytest.fixture(scope="session")
def tiny_datasets(tmp_path_factory) -> Path:
    """A folder with tiny synthetic vigor/, cvusa/ and cvact/ trees in the real formats
    (tests that damage one work on a copy)."""
    from cbev.data.synthetic import generate_all

    out = tmp_path_factory.mktemp("tiny_datasets")
    generate_all(out, TINY_SYNTHETIC, TINY_SYNTHETIC["seed"])
    return out


@pytest.fixture(scope="session")
def prepare_overlay() -> Callable[[Path, dict], dict]:
    """f(data_dir, {name: root or None}) -> the JSON overlay `cbev prepare` gets from the workflow."""
    def overlay(data_dir: Path, roots: dict) -> dict:
        datasets = {name: {"root": None if root is None else str(root)} for name, root in roots.items()}
        if "vigor" in datasets:
            datasets["vigor"]["labels"] = "corrected"
        return {"seed": 0, "data_dir": str(data_dir), "datasets": datasets, "prepare": TINY_PREPARE}
    return overlay


class TrainingWorld:
    """A prepared VIGOR-format world and the command lines that train and evaluate on it."""

    def __init__(self, base: Path) -> None:
        from cbev.data.synthetic import write_vigor

        self.base = base
        write_vigor(base / "synthetic", TRAIN_SYNTHETIC, 0)
        self.overlay = {"seed": 0, "device": "cpu", "data_dir": str(base),
                        "datasets": {"vigor": {"root": str(base / "synthetic" / "vigor"), "labels": "corrected"}},
                        "train": {"stage1": TRAIN_STAGE, "stage2": TRAIN_STAGE},
                        "eval": {"k": 4, "ks": [2, 4]}}
        self.prepared = base / "prepared" / "vigor"
        self.check(self.prepare_args(self.prepared))

    def config_args(self, overlay: dict | None = None) -> list[str]:
        """The smoke config (model, sizes) plus this world's JSON overlay (or `overlay`, a variant of it)."""
        chosen = self.overlay if overlay is None else overlay
        return ["--config", str(SMOKE_CONFIG), "--config-json", json.dumps(chosen)]

    def overlay_with(self, **changes: object) -> dict:
        """A deep copy of this world's overlay with top-level keys replaced."""
        return {**json.loads(json.dumps(self.overlay)), **changes}

    def prepare_args(self, out: Path) -> list[str]:
        return ["prepare", "--dataset", "vigor", "--out", str(out), "--threads", "1", *self.config_args()]

    def train_args(self, stage: str, out: Path, mining_model: Path | None = None, *, orientation: str = "known",
                   overlay: dict | None = None) -> list[str]:
        """`cbev train` on the same-area benchmark (known orientation unless told), this world's overlay
        unless another is given."""
        args = ["train", stage, "--prepared", str(self.prepared), "--benchmark", "same",
                "--orientation", orientation, "--out", str(out), "--threads", "1"]
        if mining_model is not None:
            args += ["--mining-model", str(mining_model)]
        return args + self.config_args(overlay)

    def evaluate_args(self, run: Path) -> list[str]:
        return ["evaluate", "--prepared", str(self.prepared), "--benchmark", "same", "--orientation", "known",
                "--stage1", str(run / "stage1" / "model.pt"), "--stage2", str(run / "stage2" / "model.pt"),
                "--threads", "1", "--out", str(run / "eval.csv"), *self.config_args()]

    def stage_args(self, run: Path, stage: str) -> list[str]:
        """Training arguments of `stage` in run folder `run` (stage 2 mines with run/stage1)."""
        mining = run / "stage1" / "model.pt" if stage == "stage2" else None
        return self.train_args(stage, run / stage, mining)

    @staticmethod
    def check(args: list[str]) -> subprocess.CompletedProcess:
        proc = _run_cbev(*args)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc

    def train_and_evaluate(self, run: Path) -> None:
        """Stage 1, stage 2 (mined with that stage 1) and the evaluation, into run/{stage1,stage2,eval.csv}."""
        self.check(self.stage_args(run, "stage1"))
        self.check(self.stage_args(run, "stage2"))
        self.check(self.evaluate_args(run))


@pytest.fixture(scope="session")
def training_world(tmp_path_factory) -> TrainingWorld:
    return TrainingWorld(tmp_path_factory.mktemp("training_world"))


@pytest.fixture(scope="session")
def reference_run(training_world) -> Path:
    """One uninterrupted stage-1 / stage-2 / evaluation run, which other runs must reproduce."""
    run = training_world.base / "reference"
    training_world.train_and_evaluate(run)
    return run


WALL_CLOCK_COLUMNS = ("seconds", "data_seconds", "val_seconds")


def _log_without_seconds(path: Path) -> list[list[str]]:
    """log.csv without its wall-clock columns (everything else is deterministic)."""
    rows = [line.split(",") for line in path.read_text(encoding="utf-8").splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if name not in WALL_CLOCK_COLUMNS]
    return [[row[i] for i in keep] for row in rows]


def model_weights(path: Path) -> dict:
    """The state dict of a model.pt."""
    import torch

    return torch.load(path, map_location="cpu", weights_only=True)["model"]


def _assert_same_model(path_a: Path, path_b: Path) -> None:
    import torch

    a = torch.load(path_a, map_location="cpu", weights_only=True)
    b = torch.load(path_b, map_location="cpu", weights_only=True)
    assert {k: v for k, v in a.items() if k != "model"} == {k: v for k, v in b.items() if k != "model"}
    assert list(a["model"]) == list(b["model"])
    different = [k for k in a["model"] if not torch.equal(a["model"][k], b["model"][k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


@pytest.fixture(scope="session")
def assert_same_training() -> Callable[[Path, Path], None]:
    """f(out_a, out_b): same model.pt tensors (torch.equal) and the same log.csv but for 'seconds'."""
    def check(a: Path, b: Path) -> None:
        _assert_same_model(a / "model.pt", b / "model.pt")
        assert _log_without_seconds(a / "log.csv") == _log_without_seconds(b / "log.csv")
    return check
