from itertools import islice
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from cbev.errors import ConfigError
from cbev.geo import haversine_m as _haversine
from cbev.train.sampler import HardNegativeBatchSampler

SPLITS = Path(__file__).resolve().parents[2] / "shared" / "data" / "vigor-splits-corrected"


def vigor_seattle(n_lines: int = 3000):
    """Real VIGOR training panoramas: (positive aerial id, pano lat/lon, aerial centre lat/lon)."""
    path = SPLITS / "Seattle" / "same_area_balanced_train__corrected.txt"
    if not path.is_file():
        pytest.skip(f"real VIGOR labels absent: {path}")
    names, pano = [], []
    with open(path) as handle:
        for line in islice(handle, n_lines):
            tokens = line.split()
            _, lat, lon, _ = tokens[0].split(",")
            pano.append((float(lat), float(lon)))
            names.append(tokens[1])
    unique = sorted(set(names))
    ids = np.searchsorted(np.array(unique), np.array(names))
    centre = np.array([[float(v) for v in n[len("satellite_"):-len(".png")].split("_")] for n in names])
    return ids, np.array(pano), centre


def haversine_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Metres between broadcastable (..., 2) lat/lon arrays."""
    return np.asarray(_haversine(a[..., 0], a[..., 1], b[..., 0], b[..., 1]))


def one_to_one(n: int = 600, seed: int = 0):
    """Cameras uniform in a ~2 km square; each has its own aerial centred on it."""
    rng = np.random.default_rng(seed)
    latlon = np.stack([47.6 + rng.uniform(0, 0.018, n), -122.3 + rng.uniform(0, 0.027, n)], axis=1)
    return np.arange(n), latlon


def mean_pairwise_m(latlon: np.ndarray) -> float:
    d = haversine_m(latlon[:, None, :], latlon[None, :, :])
    return d[~np.eye(len(latlon), dtype=bool)].mean()


def test_real_vigor_batches_have_unique_aerials_and_each_query_at_most_once():
    ids, pano, centre = vigor_seattle()
    assert len(np.unique(ids)) < len(ids)  # the real labels are many-to-one
    sampler = HardNegativeBatchSampler(ids, 32, query_latlon=pano, aerial_latlon=centre, seed=1)
    batches = list(sampler)
    assert batches and all(len(b) == 32 for b in batches)
    for b in batches:
        assert len(set(ids[b])) == 32
    flat = np.concatenate(batches)
    assert len(np.unique(flat)) == len(flat)
    # Panoramas sharing an aerial both get trained in the epoch (in different batches).
    shared = [a for a in np.unique(ids) if (ids == a).sum() == 2]
    assert any(np.isin(np.flatnonzero(ids == a), flat).all() for a in shared)


def test_min_distance_keeps_negative_aerials_away_from_each_query():
    ids, pano, centre = vigor_seattle()
    dist = 50.0

    def closest_negative(batches):
        worst = np.inf
        for b in batches:
            d = haversine_m(pano[b][:, None, :], centre[b][None, :, :])  # query i to aerial j
            worst = min(worst, d[~np.eye(len(b), dtype=bool)].min())
        return worst

    free = HardNegativeBatchSampler(ids, 32, query_latlon=pano, aerial_latlon=centre, seed=2)
    kept = HardNegativeBatchSampler(ids, 32, query_latlon=pano, aerial_latlon=centre, seed=2,
                                    min_distance_m=dist)
    assert closest_negative(list(free)) < dist  # GPS mining alone puts close negatives in batches
    batches = list(kept)
    assert batches and closest_negative(batches) >= dist
    for b in batches:
        assert len(set(ids[b])) == len(b) == 32


def test_gps_mined_batches_are_much_tighter_than_random_ones():
    ids, pano, centre = vigor_seattle()

    def nearest_member_m(latlon):
        d = haversine_m(latlon[:, None, :], latlon[None, :, :])
        np.fill_diagonal(d, np.inf)
        return d.min(axis=1).mean()

    def stats(**kwargs):
        sampler = HardNegativeBatchSampler(ids, 32, query_latlon=pano, aerial_latlon=centre,
                                           seed=3, **kwargs)
        return (np.mean([nearest_member_m(pano[b]) for b in sampler]),
                np.mean([mean_pairwise_m(pano[b]) for b in sampler]))

    mined_nn, mined_pairwise = stats()
    random_nn, random_pairwise = stats(mine_gps=False)
    # A batch holds a few seed groups of near neighbours: every member has a close one.
    assert mined_nn < 0.5 * random_nn, (mined_nn, random_nn)
    # The groups lie apart (their seeds are random), yet the batch as a whole is tighter too.
    assert mined_pairwise < random_pairwise, (mined_pairwise, random_pairwise)


def test_gps_table_follows_haversine_order():
    ids, pano, centre = vigor_seattle(800)
    sampler = HardNegativeBatchSampler(ids, 8, query_latlon=pano, aerial_latlon=centre,
                                       neighbour_range=20)
    table = sampler.neighbours
    first = {a: int(np.flatnonzero(ids == a)[0]) for a in np.unique(ids)}
    aerials = np.array(sorted(first))
    centres = centre[[first[a] for a in aerials]]
    for q in range(0, len(ids), 97):
        d = haversine_m(pano[q], centres)
        d[aerials == ids[q]] = np.inf
        brute = np.sort(d)[:20]
        got = haversine_m(pano[q], centre[table[q]])
        np.testing.assert_allclose(got, brute, atol=1e-6)
        assert ids[q] not in ids[table[q]]


def test_embedding_table_is_brute_force_cosine_order():
    ids, latlon = one_to_one(200)
    g = torch.Generator().manual_seed(0)
    q_emb = torch.randn(200, 16, generator=g)
    a_emb = torch.randn(200, 16, generator=g) * torch.rand(200, 1, generator=g)
    sampler = HardNegativeBatchSampler(ids, 8, query_latlon=latlon, neighbour_range=10)
    table = sampler.embedding_table(q_emb, a_emb)
    cos = torch.nn.functional.normalize(q_emb, dim=1) @ torch.nn.functional.normalize(a_emb, dim=1).T
    cos.fill_diagonal_(-torch.inf)
    np.testing.assert_array_equal(table, cos.argsort(dim=1, descending=True)[:, :10].numpy())


def test_seed_brings_its_nearest_then_random_neighbours_from_the_range():
    ids, latlon = one_to_one(300)
    rng = np.random.default_rng(5)
    table = np.stack([rng.permutation(np.delete(np.arange(300), q))[:40] for q in range(300)])
    sampler = HardNegativeBatchSampler(ids, 24, query_latlon=latlon, mine_gps=False, seed=4,
                                       neighbour_select=12, neighbour_nearest=5, neighbour_range=30)
    sampler.set_neighbours(table)
    batch = sampler.batches()[0]
    seed = batch[0]
    np.testing.assert_array_equal(batch[1:6], table[seed][:5])
    far = batch[6:13]
    assert np.isin(far, table[seed][5:30]).all()
    assert not np.isin(far, table[seed][:5]).any()


def test_same_seed_same_batches_and_epochs_differ():
    ids, latlon = one_to_one(400)
    a = HardNegativeBatchSampler(ids, 16, query_latlon=latlon, seed=7)
    b = HardNegativeBatchSampler(ids, 16, query_latlon=latlon, seed=7)
    assert list(a) == list(b)
    first = list(a)
    a.set_epoch(1)
    assert list(a) != first
    c = HardNegativeBatchSampler(ids, 16, query_latlon=latlon, seed=8)
    assert list(c) != first


def test_resume_mid_epoch_continues_the_same_sequence():
    ids, latlon = one_to_one(400)
    g = torch.Generator().manual_seed(1)
    emb = torch.randn(400, 8, generator=g)

    def make():
        return HardNegativeBatchSampler(ids, 16, query_latlon=latlon, seed=11)

    whole = make()
    whole.set_neighbours(whole.embedding_table(emb, emb + 0.1))
    whole.set_epoch(3)
    reference = list(whole)

    run = make()
    run.set_neighbours(run.embedding_table(emb, emb + 0.1))
    run.set_epoch(3)
    head = list(islice(iter(run), 5))
    state = run.state_dict()

    resumed = make()  # starts with GPS neighbours: the state brings the embedding table back
    resumed.load_state_dict(state)
    resumed.set_epoch(3)
    assert resumed.neighbour_source == "embedding"
    assert head + list(resumed) == reference


def test_shards_are_contiguous_parts_of_each_batch():
    ids, latlon = one_to_one(300)
    whole = list(HardNegativeBatchSampler(ids, 12, query_latlon=latlon, seed=2))
    shards = [list(HardNegativeBatchSampler(ids, 12, query_latlon=latlon, seed=2).shard(r, 3))
              for r in range(3)]
    for i, batch in enumerate(whole):
        assert shards[0][i] + shards[1][i] + shards[2][i] == batch
    with pytest.raises(ValueError, match="divisible"):
        HardNegativeBatchSampler(ids, 12, query_latlon=latlon).shard(0, 5)


def test_bad_settings_are_reported():
    ids, latlon = one_to_one(100)
    with pytest.raises(ConfigError, match="distinct aerials"):
        HardNegativeBatchSampler(np.arange(100) % 10, 16, query_latlon=latlon)
    # every camera within ~10 m of the others: no two of them can share a 50 m batch
    tight = latlon[:1] + np.random.default_rng(0).uniform(0, 5e-5, (100, 2))
    with pytest.raises(ConfigError, match="min_distance_m"):
        HardNegativeBatchSampler(ids, 4, query_latlon=tight, min_distance_m=50.0).batches()
    other = HardNegativeBatchSampler(ids, 8, query_latlon=latlon, seed=1)
    with pytest.raises(ValueError, match="seed"):
        HardNegativeBatchSampler(ids, 8, query_latlon=latlon, seed=2).load_state_dict(
            other.state_dict())


def test_from_frames_reads_positives_and_positions_of_an_index():
    ids, pano, centre = vigor_seattle(500)
    first = {a: int(np.flatnonzero(ids == a)[0]) for a in np.unique(ids)}
    refs = pd.DataFrame({"lat": [centre[first[a]][0] for a in sorted(first)],
                         "lon": [centre[first[a]][1] for a in sorted(first)]})
    queries = pd.DataFrame({"pos": ids, "lat": pano[:, 0], "lon": pano[:, 1]})
    a = HardNegativeBatchSampler.from_frames(queries, refs, 16, seed=5, min_distance_m=50.0)
    b = HardNegativeBatchSampler(ids, 16, query_latlon=pano, aerial_latlon=centre, seed=5,
                                 min_distance_m=50.0)
    assert list(a) == list(b)


def test_training_reports_the_samplers_settings_as_its_config_keys(training_world, tmp_path):
    import json

    from cbev.config import load_config
    from cbev.train import trainer

    from conftest import SMOKE_CONFIG

    overlay = json.loads(json.dumps(training_world.overlay))
    overlay["train"]["stage1"] = {**overlay["train"]["stage1"], "batch_size": 10_000}
    config = load_config([SMOKE_CONFIG], overrides=overlay)
    with pytest.raises(ConfigError, match="distinct aerials") as err:
        trainer.train("stage1", config, training_world.prepared, "same", "known", tmp_path / "out")
    assert err.value.key == "train.stage1.batch_size"
    assert not (tmp_path / "out" / "model.pt").exists()
