"""model.stage1_dims: the baseline's (stage 1's) ConvNeXt widths on their own; C-BEV keeps model.backbone's."""
from __future__ import annotations

import json

import pytest
import torch

from cbev.config import load_config
from cbev.errors import ConfigError
from cbev.inference import load_model
from cbev.models.factory import build_model
from cbev.train import trainer

from conftest import SMOKE_CONFIG

WIDE = [8, 16, 16, 40]


def test_stage1_takes_its_own_widths_and_stage2_the_backbones():
    config = load_config([SMOKE_CONFIG], overrides={"model": {"stage1_dims": WIDE}})
    stage1 = build_model("stage1", config["model"], "vigor", "known").eval()
    stage2 = build_model("stage2", config["model"], "vigor", "known")
    with torch.no_grad():
        assert stage1(torch.rand(2, 3, 32, 32)).shape == (2, WIDE[-1])
    smoke_dims = load_config([SMOKE_CONFIG])["model"]["backbone"]["dims"]
    widths = {p.shape[0] for n, p in stage2.aerial_encoder.named_parameters() if n.endswith("norm.weight")}
    assert WIDE[-1] not in widths and smoke_dims[-1] in widths


def test_a_stage1_model_of_other_widths_is_loaded_and_mines_for_stage2(training_world, tmp_path):
    overlay = json.loads(json.dumps(training_world.overlay))
    overlay["train"]["stage1"] = {**overlay["train"]["stage1"], "epochs": 2, "random_epochs": 1}
    overlay["train"]["stage2"] = {**overlay["train"]["stage2"], "epochs": 2, "random_epochs": 1}
    overlay["model"] = {**overlay.get("model", {}), "stage1_dims": WIDE}
    config = load_config([SMOKE_CONFIG], overrides=overlay)
    stage1 = trainer.train("stage1", config, training_world.prepared, "same", "known", tmp_path / "s1")
    model = load_model(stage1, torch.device("cpu"))
    assert model(torch.rand(1, 3, 32, 32)).shape == (1, WIDE[-1])
    # stage 2 builds its miner from the stage-1 model's own config: the widths must fit its weights
    stage2 = trainer.train("stage2", config, training_world.prepared, "same", "known", tmp_path / "s2",
                           mining_model=stage1)
    assert torch.load(stage2, weights_only=True)["stage"] == "stage2"


def test_pretrained_weights_and_stage1_dims_are_refused():
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"model": {"stage1_dims": WIDE, "backbone": {"pretrained": True}},
                               "pretrain": {"enabled": False}})
    assert "model.stage1_dims" in str(err.value)
