"""Stage 2 mines its hard negatives with the stage-1 model looking at the aerials that model was trained on
(Table 6's baseline* trains on the metric-size `aerial_cross`, not on the plain-resized `aerial_stage1`)."""
from __future__ import annotations

import json

import numpy as np
import torch

from cbev.config import load_config
from cbev.train import trainer

from conftest import SMOKE_CONFIG


def test_stage2_mines_on_the_aerials_of_its_stage1_model(training_world, tmp_path, monkeypatch):
    overlay = json.loads(json.dumps(training_world.overlay))
    overlay["train"]["stage1"] = {**overlay["train"]["stage1"], "epochs": 2, "random_epochs": 1}
    overlay["train"]["stage2"] = {**overlay["train"]["stage2"], "epochs": 2, "random_epochs": 1}
    config = load_config([SMOKE_CONFIG], overrides=overlay)
    stage1 = trainer.train("stage1", config, training_world.prepared, "same", "known", tmp_path / "s1",
                           aerial_array="aerial_cross")
    assert torch.load(stage1, weights_only=True)["aerial"] == "aerial_cross"

    embedded = []
    embed = trainer.embed

    def recording(model, array, rows, device, **kwargs):
        embedded.append((kwargs.get("desc"), array))
        return embed(model, array, rows, device, **kwargs)

    monkeypatch.setattr(trainer, "embed", recording)
    trainer.train("stage2", config, training_world.prepared, "same", "known", tmp_path / "s2",
                  aerial_array="aerial_cross", mining_model=stage1)
    aerials = [array for desc, array in embedded if desc == "embed aerials"]
    prepared = np.load(training_world.prepared / "aerial_cross.npy", mmap_mode="r")
    stage1_plain = np.load(training_world.prepared / "aerial_stage1.npy", mmap_mode="r")
    assert len(aerials) == 1  # mined once, before stage 2's first mined epoch
    assert aerials[0].shape == prepared.shape and np.array_equal(aerials[0][:8], prepared[:8])
    assert not np.array_equal(prepared[:8], stage1_plain[:8])  # the test would not see a wrong array otherwise
