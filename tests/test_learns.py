"""Both stages actually learn: a short run on a synthetic VIGOR-like world beats chance by a wide margin.

In-batch R@1 over the batches of the last epochs (batch 32 of GPS-mined hard negatives, so chance is
1/32) must reach several times chance; an untrained or broken model stays at chance.
"""
import numpy as np
import pandas as pd
import pytest

from cbev.config import load_config
from cbev.data.prepare import prepare_dataset
from cbev.data.synthetic import write_vigor
from cbev.train.trainer import train

BATCH = 32
CHANCE = 1.0 / BATCH


@pytest.fixture(scope="module")
def prepared_vigor(tmp_path_factory):
    root = tmp_path_factory.mktemp("learn")
    config = load_config(overrides={
        "data_dir": str(root),
        "synthetic": {"vigor": {"tiles_per_side": 12, "panos_per_region": 2, "aerial_px": 128,
                                "pano_size": [128, 256]}},
    })
    write_vigor(root / "synthetic", config["synthetic"], seed=0)
    prepare_dataset("vigor", config, root / "prepared" / "vigor", threads=2)
    return config, root / "prepared" / "vigor"


def _late_recall(log_csv, last: int = 5) -> float:
    return float(pd.read_csv(log_csv)["in_batch_r1"].tail(last).mean())


@pytest.mark.parametrize("stage, epochs, factor", [("stage1", 40, 3.0), ("stage2", 40, 3.0)])
def test_stage_learns_above_chance(prepared_vigor, tmp_path, stage, epochs, factor):
    config, prepared = prepared_vigor
    config = {**config, "train": {**config["train"],
                                  stage: {**config["train"][stage], "epochs": epochs, "batch_size": BATCH}}}
    train(stage, config, prepared, "same", "known", tmp_path / stage)
    log = pd.read_csv(tmp_path / stage / "log.csv")
    first, late = float(log["in_batch_r1"].iloc[0]), _late_recall(tmp_path / stage / "log.csv")
    print(f"{stage}: in-batch R@1 {late:.3f} over the last epochs (chance {CHANCE:.3f})")
    assert late >= factor * CHANCE, f"{stage}: in-batch R@1 {late:.3f} after {epochs} epochs (chance {CHANCE:.3f})"
    assert late > first and np.isfinite(log["loss"]).all()
    assert log["loss"].iloc[-1] < log["loss"].iloc[0]
