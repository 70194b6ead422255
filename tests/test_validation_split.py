"""The validation split `prepare` carves: whole spatial blocks by default, single panoramas where
`prepare.val_by` says so, for that benchmark only."""
import numpy as np
import pandas as pd
import pytest

from cbev.config import load_config
from cbev.data.prepare import _local_metres, assign_validation
from cbev.errors import ConfigError

BLOCK_M = 40.0


def _queries(n: int = 600, seed: int = 3) -> pd.DataFrame:
    """Queries scattered over two 200 m cities; half train, half test, in two benchmarks."""
    rng = np.random.default_rng(seed)
    city = np.where(np.arange(n) < n // 2, "A", "B")
    lat = 40.0 + rng.uniform(0, 200, n) / 111_320.0
    lon = -80.0 + rng.uniform(0, 200, n) / (111_320.0 * np.cos(np.radians(40.0)))
    split = np.where(rng.random(n) < 0.5, "train", "test")
    return pd.DataFrame({"city": city, "lat": lat, "lon": lon, "pos": rng.integers(0, 50, n),
                         "split_same": split, "split_cross": split})


def _blocks(q: pd.DataFrame) -> pd.Series:
    """The block key of each query, computed independently of `assign_validation`'s bookkeeping."""
    keys = pd.Series("", index=q.index, dtype=object)
    for city, rows in q.groupby("city"):
        north, east = _local_metres(rows["lat"].to_numpy(), rows["lon"].to_numpy(),
                                    float(rows["lat"].min()), float(rows["lon"].min()))
        keys.loc[rows.index] = [f"{city}/{int(a)}/{int(b)}" for a, b in zip(north // BLOCK_M, east // BLOCK_M)]
    return keys


def test_blocks_leave_no_training_query_in_a_validation_block():
    q = _queries()
    out = assign_validation(q, ("same", "cross"), 0.1, BLOCK_M, seed=0)
    blocks = _blocks(q)
    for col in ("split_same", "split_cross"):
        val, train = out[col] == "val", out[col] == "train"
        assert val.sum() >= 0.1 * (q[col] == "train").sum()
        assert not set(blocks[val]) & set(blocks[train])
        assert (out[col][q[col] == "test"] == "test").all()


def test_by_panorama_draws_single_queries_for_that_benchmark_only():
    q = _queries()
    n_train = int((q["split_same"] == "train").sum())
    out = assign_validation(q, ("same", "cross"), 0.1, BLOCK_M, seed=0, by={"same": "panorama"})
    val = out["split_same"] == "val"
    assert val.sum() == round(0.1 * n_train)
    assert (q["split_same"][val] == "train").all()
    # single queries: validation blocks keep training queries (the blocks' carve would leave none)
    blocks = _blocks(q)
    assert set(blocks[val]) & set(blocks[out["split_same"] == "train"])
    # the other benchmark is carved by blocks, exactly as without `by`
    pd.testing.assert_series_equal(out["split_cross"],
                                   assign_validation(q, ("same", "cross"), 0.1, BLOCK_M, seed=0)["split_cross"])
    again = assign_validation(q, ("same", "cross"), 0.1, BLOCK_M, seed=0, by={"same": "panorama"})
    pd.testing.assert_series_equal(out["split_same"], again["split_same"])
    other = assign_validation(q, ("same", "cross"), 0.1, BLOCK_M, seed=1, by={"same": "panorama"})
    assert not other["split_same"].equals(out["split_same"])


@pytest.mark.parametrize("val_by, key", [({"sme": "panorama"}, "prepare.val_by"),
                                          ({"same": "random"}, "prepare.val_by.same")])
def test_val_by_names_a_benchmark_and_a_mode(val_by, key):
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"prepare": {"val_by": val_by}})
    assert err.value.key == key
