"""The device choice: `cuda` without a GPU stops with an error naming `device`; `auto` says what it chose."""
import pytest
import torch

from cbev.device import resolve_device
from cbev.errors import ConfigError


def test_cuda_without_a_gpu_is_an_error_naming_the_key(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError) as error:
        resolve_device("cuda")
    assert error.value.key == "device" and "set device: cpu or auto" in str(error.value)


def test_auto_falls_back_to_the_cpu_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    line = capsys.readouterr().out.strip()
    assert line.startswith("device (auto -> cpu): cpu (") and f"torch {torch.__version__}" in line
    assert "timm" in line and "\n" not in line


def test_the_command_line_exits_2_and_check_config_accepts_cuda(run_cbev, training_world, tmp_path):
    """A training asked for cuda on a machine without one stops before any work; check-config (a submit
    host has no GPU either) accepts config/paper.yaml, which asks for cuda."""
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    args = training_world.train_args("stage1", tmp_path / "out", overlay=training_world.overlay_with(device="cuda"))
    proc = run_cbev(*args)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("cbev train: error: ") and "[device]" in proc.stderr
    assert not (tmp_path / "out" / "model.pt").exists()
    from cbev.config import REPO_ROOT
    checked = run_cbev("check-config", "--config", REPO_ROOT / "config" / "paper.yaml")
    assert "[device]" not in checked.stdout + checked.stderr
