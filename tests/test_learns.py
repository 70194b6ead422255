"""Both stages learn something that holds on places they never trained on.

A short run from scratch on a synthetic CVACT-like world (2,400 training pairs; `prepare` holds a tenth
of the training places out, by whole spatial blocks, as the validation split) must rank the validation
queries' aerials far above chance at the end (log.csv `val_r1`, cbev.train.validation): stage 1 among
all training-area aerials, stage 2 among a fixed set of `train.val_queries` of them. An untrained or
broken model stays at chance; a model that only memorises its training pairs does too, which an
in-batch training recall would not show.
"""
import numpy as np
import pandas as pd
import pytest

from cbev.config import load_config
from cbev.data.dataset import PreparedData
from cbev.data.prepare import prepare_dataset
from cbev.data.synthetic import write_cvact
from cbev.train.trainer import train

FACTOR = 10.0  # the last epoch's validation R@1 must reach this many times chance


@pytest.fixture(scope="module")
def prepared_cvact(tmp_path_factory):
    root = tmp_path_factory.mktemp("learn")
    config = load_config(overrides={"data_dir": str(root), "pretrain": {"enabled": False},
                                    "synthetic": {"cvact": {"n_train": 2400, "n_val": 50, "n_test": 50}}})
    write_cvact(root / "synthetic", config["synthetic"], seed=0)
    prepare_dataset("cvact", config, root / "prepared" / "cvact", threads=2)
    return config, root / "prepared" / "cvact"


@pytest.mark.parametrize("stage, epochs", [("stage1", 10), ("stage2", 6)])
def test_stage_ranks_unseen_places_far_above_chance(prepared_cvact, tmp_path, stage, epochs):
    config, prepared = prepared_cvact
    tcfg = {**config["train"][stage], "epochs": epochs, "random_epochs": epochs}
    train(stage, {**config, "train": {**config["train"], stage: tcfg}}, prepared, "val", "known", tmp_path)
    data = PreparedData.open(prepared)
    n_val = len(data.split_rows("val", "val"))
    candidates = len(data.reference_rows("val", "train")) if stage == "stage1" else \
        min(config["train"]["val_queries"], len(data.reference_rows("val", "train")))
    chance = 100.0 / candidates
    log = pd.read_csv(tmp_path / "log.csv")
    first, last = float(log["val_r1"].iloc[0]), float(log["val_r1"].iloc[-1])
    print(f"{stage}: validation R@1 {first:.2f} -> {last:.2f} % over {epochs} epochs ({n_val} queries, "
          f"{candidates} aerials, chance {chance:.2f} %)")
    assert n_val >= 100
    assert last >= FACTOR * chance, f"{stage}: validation R@1 {last:.2f} % (chance {chance:.2f} %)"
    assert last > first and np.isfinite(log["loss"]).all()
