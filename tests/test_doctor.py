"""`cbev doctor`: one line per check, a non-zero exit on a problem; check-config checks the roots too."""
import json

import torch


def _roots(tiny_datasets) -> dict:
    return {"vigor": {"root": str(tiny_datasets / "vigor"), "labels": "corrected"},
            "cvusa": {"root": str(tiny_datasets / "cvusa")}, "cvact": {"root": str(tiny_datasets / "cvact")}}


def _line(out: str, what: str) -> str:
    return next(line for line in out.splitlines() if line[8:].startswith(what))


def test_doctor_counts_the_images_of_real_format_roots(run_cbev, tiny_datasets):
    proc = run_cbev("doctor", "--config-json", json.dumps({"datasets": _roots(tiny_datasets)}))
    n_pano = len(list((tiny_datasets / "vigor").glob("*/panorama/*.jpg")))
    n_sat = len(list((tiny_datasets / "vigor").glob("*/satellite/*.png")))
    assert n_pano and n_sat
    vigor = _line(proc.stdout, "dataset vigor")
    assert vigor.startswith("OK") and f"{n_pano:,} street-view and {n_sat:,} aerial images" in vigor
    assert _line(proc.stdout, "dataset cvact").startswith("OK")
    if not torch.cuda.is_available():  # device auto on a machine without a GPU: fine, on the CPU
        assert "runs on the CPU" in _line(proc.stdout, "device")
    assert proc.returncode == (1 if "PROBLEM" in proc.stdout else 0)


def test_doctor_reports_problems_and_exits_1(run_cbev, tiny_datasets, tmp_path):
    (tmp_path / "empty").mkdir()
    roots = {**_roots(tiny_datasets), "cvusa": {"root": str(tmp_path / "empty")}}
    proc = run_cbev("doctor", "--config-json", json.dumps({"datasets": roots, "device": "cuda"}))
    assert proc.returncode == 1
    assert _line(proc.stdout, "dataset cvusa").startswith("PROBLEM") and "not a cvusa dataset" in proc.stdout
    if not torch.cuda.is_available():
        assert _line(proc.stdout, "device").startswith("PROBLEM")
    assert proc.stdout.strip().splitlines()[-1].endswith("problem(s)")


def test_check_config_refuses_placeholder_roots(run_cbev):
    from cbev.config import REPO_ROOT

    proc = run_cbev("check-config", "--config", REPO_ROOT / "config" / "paper.yaml")
    assert proc.returncode == 2
    assert "/path/to/VIGOR [datasets.vigor.root]: dataset root does not exist" in proc.stderr
