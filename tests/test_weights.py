"""Offline weights: a training loads model.backbone.weights_dir/<name>.pth and never the network; a missing
file is an error naming it; the paper DAG fetches the weights once, on the submit host, before training.
A tiny stand-in weights file plays timm's download (no test touches the network)."""
import json
import re
import subprocess
import sys

import pytest
import timm
import torch

from cbev.config import REPO_ROOT
from cbev.errors import DataError
from cbev.models.backbone import create_backbone

SMALL = {"name": "convnext_atto", "depths": [1, 1, 2, 1], "dims": [16, 32, 64, 96], "ls_init_value": 1.0}


def test_pretrained_weights_come_from_the_local_file(tmp_path):
    torch.manual_seed(3)
    stand_in = timm.create_model("convnext_atto", pretrained=False, depths=(1, 1, 2, 1), dims=(16, 32, 64, 96))
    torch.save(stand_in.state_dict(), tmp_path / "convnext_atto.pth")
    cfg = {**SMALL, "pretrained": True, "weights_dir": str(tmp_path)}
    for kwargs in ({}, {"features_only": True, "out_indices": (0,)}):
        net = create_backbone(cfg, **kwargs)
        want = stand_in.state_dict()
        # timm's feature wrapper names its modules stem_0 / stages_0 for stem.0 / stages.0
        got = {k.replace("stem_", "stem.").replace("stages_", "stages."): v for k, v in net.state_dict().items()}
        shared = [k for k in got if k in want]
        assert shared == list(got) and all(torch.equal(got[k], want[k]) for k in shared)


def test_a_missing_weights_file_names_it(tmp_path):
    with pytest.raises(DataError) as error:
        create_backbone({**SMALL, "pretrained": True, "weights_dir": str(tmp_path)})
    assert error.value.path == str(tmp_path / "convnext_atto.pth") and "snakemake weights" in str(error.value)


def test_the_paper_dag_fetches_the_weights_once_before_any_training(tiny_datasets, tmp_path):
    roots = {"vigor": {"root": str(tiny_datasets / "vigor"), "labels": "corrected"},
             "cvusa": {"root": str(tiny_datasets / "cvusa")}, "cvact": {"root": str(tiny_datasets / "cvact")}}
    overlay = tmp_path / "roots.yaml"
    overlay.write_text(json.dumps({"datasets": roots, "data_dir": str(tmp_path / "work")}))
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--nolock", "table1", "--configfile",
                           "config/paper.yaml", str(overlay)], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout + proc.stderr
    stats = dict(re.findall(r"^(\w+)\s+(\d+)$", out, re.M))
    assert stats["fetch_weights"] == "1" and int(stats["train"]) > 0
    assert "weights/convnext_base.fb_in22k_ft_in1k_384.pth" in out
