"""`train.stageN.random_epochs`: random batches first, then the mined neighbours, for both stages."""
from __future__ import annotations

import json

import pytest

from cbev.config import load_config, stage_epochs
from cbev.errors import ConfigError
from cbev.train import trainer
from cbev.train.sampler import HardNegativeBatchSampler

from conftest import SMOKE_CONFIG


@pytest.mark.parametrize("stage, mined_source", [("stage1", "gps"), ("stage2", "embedding")])
def test_random_epochs_come_first_then_mining(training_world, reference_run, tmp_path, monkeypatch,
                                              stage, mined_source):
    overlay = json.loads(json.dumps(training_world.overlay))
    overlay["train"][stage] = {**overlay["train"][stage], "epochs": 3, "random_epochs": 2, "mining_every": 5}
    config = load_config([SMOKE_CONFIG], overrides=overlay)
    seen: dict[int, str] = {}
    batches = HardNegativeBatchSampler.batches

    def recording(self, epoch=None):
        seen[self.epoch if epoch is None else int(epoch)] = self.neighbour_source  # the last call per epoch
        return batches(self, epoch)

    monkeypatch.setattr(HardNegativeBatchSampler, "batches", recording)
    mining = reference_run / "stage1" / "model.pt" if stage == "stage2" else None
    trainer.train(stage, config, training_world.prepared, "same", "known", tmp_path / stage, mining_model=mining)
    assert [seen[e] for e in range(3)] == ["random", "random", mined_source]


def test_epochs_can_differ_per_dataset(training_world, tmp_path):
    """`train.stageN.epochs` as a map: the prepared folder's dataset picks its count (this world is VIGOR)."""
    overlay = json.loads(json.dumps(training_world.overlay))
    overlay["train"]["stage1"] = {**overlay["train"]["stage1"], "epochs": {"vigor": 2, "cvusa": 4, "cvact": 4}}
    config = load_config([SMOKE_CONFIG], overrides=overlay)
    trainer.train("stage1", config, training_world.prepared, "same", "known", tmp_path / "run")
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in log[1:]] == ["1", "2"]
    assert stage_epochs({"epochs": {"vigor": 1, "cvusa": 3, "cvact": 2}}, "prepared") == 3  # named after none
    assert stage_epochs({"epochs": 4}, "cvusa") == 4
    with pytest.raises(ConfigError, match="epochs"):
        load_config(overrides={"train": {"stage1": {"epochs": {"kitti": 3}}}})  # no such dataset


def test_a_benchmark_key_overrides_its_dataset(training_world, tmp_path):
    """`vigor-same` / `vigor-cross` in a per-dataset map set that benchmark's value (VIGOR has two)."""
    epochs = {"vigor": 3, "vigor-same": 2, "cvusa": 4, "cvact": 4}
    overlay = json.loads(json.dumps(training_world.overlay))
    overlay["train"]["stage1"] = {**overlay["train"]["stage1"], "epochs": epochs}
    config = load_config([SMOKE_CONFIG], overrides=overlay)
    trainer.train("stage1", config, training_world.prepared, "same", "known", tmp_path / "run")
    assert len((tmp_path / "run" / "log.csv").read_text().splitlines()) == 1 + 2
    assert stage_epochs({"epochs": epochs}, "vigor", benchmark="cross") == 3
    assert stage_epochs({"epochs": epochs}, "vigor") == 3
    assert stage_epochs({"epochs": epochs}, "cvusa", benchmark="main") == 4
    with pytest.raises(ConfigError, match="epochs"):
        load_config(overrides={"train": {"stage1": {"epochs": {"cvusa-main": 3}}}})  # only VIGOR's benchmarks


def test_unknown_orientation_from_its_known_twin_runs_unknown_epochs(training_world, tmp_path):
    """`unknown_epochs` counts the epochs of an unknown-orientation training that starts from a known model;
    one that starts from nothing keeps `epochs`."""
    overlay = json.loads(json.dumps(training_world.overlay))
    # Maps merge key by key: the default's `vigor-same` key would outrank a `vigor` one, so name it too.
    overlay["train"]["stage1"] = {**overlay["train"]["stage1"], "epochs": 2,
                                  "unknown_epochs": {"vigor": 3, "vigor-same": 3, "cvusa": 1, "cvact": 1}}
    config = load_config([SMOKE_CONFIG], overrides=overlay)

    def epochs(run) -> list[str]:
        return [line.split(",")[0] for line in (run / "log.csv").read_text().splitlines()[1:]]

    known = trainer.train("stage1", config, training_world.prepared, "same", "known", tmp_path / "known")
    trainer.train("stage1", config, training_world.prepared, "same", "unknown", tmp_path / "fine",
                  init_model=known)
    trainer.train("stage1", config, training_world.prepared, "same", "unknown", tmp_path / "fresh")
    assert (epochs(tmp_path / "known"), epochs(tmp_path / "fine"), epochs(tmp_path / "fresh")) == (
        ["1", "2"], ["1", "2", "3"], ["1", "2"])
