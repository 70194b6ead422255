"""Per-epoch validation (cbev/train/validation.py): the metrics against brute force and the evaluation's
own code on handmade data, the fixed validation set, no effect on training (same model.pt and log with it
on and off) and the log.csv columns."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import torch.nn.functional as F

from cbev.config import load_config
from cbev.data.dataset import PreparedData, fixed_test_headings, roll_heading, to_tensor
from cbev.errors import ConfigError
from cbev.eval.evaluate import _pose_rows
from cbev.eval.metrics import recall_at_k
from cbev.eval.retrieval import retrieve
from cbev.models.factory import build_model
from cbev.train.validation import VAL_COLUMNS, Validator, positive_ranks, preserved_rng

REPO = Path(__file__).resolve().parents[1]
PANO_HW, AERIAL_PX = (32, 64), 32
# 10 aerials: 0-7 in the training area, 8-9 test-only. Queries: 4 training, 4 validation, 2 test.
N_REFS, TRAIN_REFS = 10, 8
SPLITS = ["train"] * 4 + ["val"] * 4 + ["test"] * 2
POSITIVES = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]


@pytest.fixture(scope="module")
def config() -> dict:
    cfg = load_config([REPO / "config" / "smoke.yaml"])
    cfg["device"] = "cpu"
    return cfg


def tiny_data(pano: np.ndarray | None = None, aerial: np.ndarray | None = None, splits=SPLITS) -> PreparedData:
    """A prepared VIGOR-like dataset in memory (benchmark 'same'), random images unless given."""
    rng = np.random.default_rng(0)
    n_q = len(splits)
    queries = pd.DataFrame({"pos": POSITIVES[:n_q], "split_same": splits,
                            "cam_row_stage2": rng.uniform(8, 24, n_q), "cam_col_stage2": rng.uniform(8, 24, n_q)})
    references = pd.DataFrame({"train_same": np.arange(N_REFS) < TRAIN_REFS, "test_same": np.arange(N_REFS) >= 0,
                               "m_per_px_stage2": rng.uniform(1.5, 2.5, N_REFS)})
    if pano is None:
        pano = rng.integers(0, 256, size=(n_q, *PANO_HW, 3), dtype=np.uint8)
    if aerial is None:
        aerial = rng.integers(0, 256, size=(N_REFS, AERIAL_PX, AERIAL_PX, 3), dtype=np.uint8)
    arrays = {"pano": pano, "aerial_stage1": aerial, "aerial_stage2": aerial}
    return PreparedData(Path("tiny"), queries, references, arrays)


def random_model(stage: str, config: dict, orientation: str, seed: int = 0) -> torch.nn.Module:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build_model(stage, config["model"], "vigor", orientation)


class MeanColour(torch.nn.Module):
    """A stage-1 stand-in: the unit vector of an image's mean normalised colour."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.normalize(x.mean(dim=(2, 3)), dim=1)


def _build(stage: str, data: PreparedData, orientation: str = "known", n: int = 64,
           pose_temperature: float | None = None) -> Validator:
    aerial = "aerial_stage1" if stage == "stage1" else "aerial_stage2"
    return Validator.build(stage, data, "same", orientation, aerial, n, seed=0, device=torch.device("cpu"),
                           pose_temperature=pose_temperature)


# ------------------------------------------------------------------------------------------- stage 1
def test_stage1_r1_on_planted_embeddings():
    """Constant-colour images: three of four validation queries find their positive (one looks like another
    training aerial); the test-only aerials are no candidates (one matches a query better than its positive)."""
    rng = np.random.default_rng(1)
    colours = rng.integers(40, 216, size=(N_REFS, 3))
    colours[5] = colours[8] + 3  # validation query 5's positive, next to test-only aerial 8's colour
    pano_colours = colours[np.array(POSITIVES)].copy()
    pano_colours[6] = colours[2]  # validation query 6 looks like training aerial 2: a miss
    pano_colours[5] = colours[8]  # more similar to aerial 8 than to its positive 5
    aerial = np.broadcast_to(colours[:, None, None, :], (N_REFS, AERIAL_PX, AERIAL_PX, 3)).astype(np.uint8)
    pano = np.broadcast_to(pano_colours[:, None, None, :], (len(SPLITS), *PANO_HW, 3)).astype(np.uint8)
    validator = _build("stage1", tiny_data(pano, aerial))
    np.testing.assert_array_equal(validator.rows, [4, 5, 6, 7])
    np.testing.assert_array_equal(validator.candidates, np.arange(TRAIN_REFS))
    # ranks 0, 0, >= 1, 0: three of four found, median rank 0
    assert validator(MeanColour()) == {"val_r1": 75.0, "val_median_rank_pct": 0.0}
    assert validator.chance == pytest.approx(100.0 / TRAIN_REFS)


@pytest.mark.parametrize("orientation", ["known", "unknown"])
def test_stage1_r1_equals_brute_force(config, orientation):
    data = tiny_data()
    model = random_model("stage1", config, orientation).eval()
    validator = _build("stage1", data, orientation)
    val_rows = np.flatnonzero(np.array(SPLITS) == "val")
    headings = (fixed_test_headings(len(val_rows), PANO_HW[1], int(config["seed"])) if orientation == "unknown"
                else np.zeros(len(val_rows)))
    np.testing.assert_array_equal(validator.headings, headings)
    with torch.no_grad():
        q = model(torch.stack([to_tensor(roll_heading(data.arrays["pano"][r], h)) for r, h in zip(val_rows, headings)]))
        a = model(torch.stack([to_tensor(data.arrays["aerial_stage1"][i]) for i in range(TRAIN_REFS)]))
    sims = (q @ a.T).numpy()
    pos = np.array(POSITIVES)[val_rows]
    brute_ranks = np.array([(sims[i] > sims[i, p]).sum() for i, p in enumerate(pos)])
    out = validator(model)
    got = out["val_r1"]
    assert got == pytest.approx(100.0 * np.mean(brute_ranks == 0))
    # torch's median of an even count is the lower middle value
    assert out["val_median_rank_pct"] == pytest.approx(100.0 * np.sort(brute_ranks)[(len(pos) - 1) // 2] / TRAIN_REFS)
    # ... and the evaluation's retrieval of the same embeddings
    _, _, ranks = retrieve(q, a, torch.as_tensor(pos), 1, progress=False)
    assert got == pytest.approx(recall_at_k(ranks.numpy(), [1])[1])


def test_positive_ranks_count_strictly_more_similar():
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    r = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    # query 0: positive 1 ties with 0 (rank 0); query 1: positive 3 is beaten by 2; query 2: positive 2, 3 refs above
    ranks = positive_ranks(q, r, torch.tensor([1, 3, 2]), chunk=2)
    assert ranks.tolist() == [0, 1, 3]


# ------------------------------------------------------------------------------------------- stage 2
@pytest.mark.parametrize("orientation, pose_temperature", [("known", None), ("unknown", None), ("unknown", 0.003)])
def test_stage2_metrics_equal_brute_force_and_the_evaluation(config, orientation, pose_temperature):
    data = tiny_data()
    model = random_model("stage2", config, orientation).eval()
    validator = _build("stage2", data, orientation, n=6, pose_temperature=pose_temperature)
    # All four validation queries (fewer than 6); six candidates: their positives, then two more training aerials.
    np.testing.assert_array_equal(validator.rows, [4, 5, 6, 7])
    assert len(validator.candidates) == 6 and set(validator.candidates) <= set(range(TRAIN_REFS))
    np.testing.assert_array_equal(validator.candidates[validator.positives], [4, 5, 6, 7])
    out = validator(model)

    cand, rows, headings = validator.candidates, validator.rows, validator.headings
    with torch.no_grad():
        f_a = model.encode_aerial(torch.stack([to_tensor(data.arrays["aerial_stage2"][i]) for i in cand]))
        f_b, mask = model.encode_pano(torch.stack([to_tensor(roll_heading(data.arrays["pano"][r], h))
                                                   for r, h in zip(rows, headings)]))
        scores = model.pair_scores(f_a, f_b, mask)
    pos_scores = scores[torch.arange(len(rows)), torch.as_tensor(validator.positives)]
    brute = 100.0 * float(((scores > pos_scores[:, None]).sum(1) == 0).double().mean())
    assert out["val_r1"] == pytest.approx(brute)
    # The median error: what the evaluation computes for these queries against these aerials.
    found = {}
    _pose_rows(model, data, rows, cand, validator.positives, headings, f_a, f_b, mask[:1],
               lambda method, metric, value: found.setdefault((method, metric), value), 8, torch.device("cpu"),
               pose_temperature or model.temperature)  # the readout evaluation uses (eval.pose_temperature)
    assert out["val_median_m"] == pytest.approx(found[("cbev", "median_m")], rel=1e-5)
    assert out["val_median_m"] > 0


def test_stage2_subset_and_candidates_are_fixed_and_sized():
    data = tiny_data(splits=["train"] * 2 + ["val"] * 6 + ["test"] * 2)
    a, b = _build("stage2", data, n=3), _build("stage2", data, n=3)
    np.testing.assert_array_equal(a.rows, b.rows)
    np.testing.assert_array_equal(a.candidates, b.candidates)
    assert len(a.rows) == 3 and set(a.rows) <= set(range(2, 8))
    assert len(a.candidates) == 3 and set(a.candidates) <= set(range(TRAIN_REFS))
    # Validation positives outside the training area are an error (here 8 and 9 are test-only aerials).
    with pytest.raises(ValueError, match="not a training-area aerial"):
        _build("stage2", tiny_data(splits=["train"] * 8 + ["val"] * 2))
    # At most every training-area aerial is a candidate.
    assert len(_build("stage2", tiny_data(), n=64).candidates) == TRAIN_REFS



@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_held_out_blocks_leave_out_queries_whose_positive_was_trained(stage):
    # Validation queries 4-7 (positives 4-7); training queries 0-3. Query 4's positive is made training
    # query 0's, query 5's positive a semi-positive of training query 1; 6 and 7 are unseen.
    data = tiny_data()
    data.queries.loc[4, "pos"] = 0
    data.queries["semi"] = ["", "5", "", "", "", "", "", "", "", ""]
    kept = Validator.build(stage, data, "same", "known", "aerial_stage1", 64, 0, torch.device("cpu"),
                           exclude_shared=True)
    assert sorted(kept.rows) == [6, 7]
    assert list(kept.candidates[kept.positives]) == [6, 7]
    everything = Validator.build(stage, data, "same", "known", "aerial_stage1", 64, 0, torch.device("cpu"))
    assert sorted(everything.rows) == [4, 5, 6, 7]

def test_stage2_without_pose_columns_logs_no_median(config):
    data = tiny_data()
    data.queries = data.queries.drop(columns=["cam_row_stage2", "cam_col_stage2"])
    out = _build("stage2", data)(random_model("stage2", config, "known"))
    assert math.isfinite(out["val_r1"]) and math.isnan(out["val_median_m"])


@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_no_validation_queries_log_nan(config, stage):
    validator = _build(stage, tiny_data(splits=["train"] * 8 + ["test"] * 2))
    out = validator(random_model(stage, config, "known"))
    assert list(out) == list(VAL_COLUMNS[stage]) and all(math.isnan(v) for v in out.values())


@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_validation_leaves_weights_mode_and_random_state_alone(config, stage):
    model = random_model(stage, config, "unknown")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    torch_state, numpy_state = torch.get_rng_state(), np.random.get_state()
    with preserved_rng(torch.device("cpu")):
        _build(stage, tiny_data(), "unknown")(model)
    assert model.training
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert torch.equal(torch.get_rng_state(), torch_state)
    after = np.random.get_state()
    assert after[0] == numpy_state[0] and np.array_equal(after[1], numpy_state[1]) and after[2:] == numpy_state[2:]


def test_config_keys_are_validated():
    with pytest.raises(ConfigError, match="train.val_queries"):
        load_config(overrides={"train": {"val_queries": 1}})
    with pytest.raises(ConfigError, match="train.validate"):
        load_config(overrides={"train": {"validate": "yes"}})


# ------------------------------------------------------------------------------- training, end to end
def test_log_has_the_validation_columns(reference_run):
    for stage in ("stage1", "stage2"):
        log = pd.read_csv(reference_run / stage / "log.csv")
        assert list(log.columns) == ["epoch", "loss", "lr", "in_batch_r1", "seconds", "data_seconds",
                                     *VAL_COLUMNS[stage], "val_seconds"]
        assert np.isfinite(log[list(VAL_COLUMNS[stage])].to_numpy()).all(), log  # the world has validation queries
        assert ((log["val_r1"] >= 0) & (log["val_r1"] <= 100)).all()


def test_validation_does_not_change_the_training(training_world, reference_run, tmp_path, run_cbev):
    """With train.validate off, both stages train the same weights and log the same numbers (NaN for
    validation): validation draws nothing from the generators training uses."""
    from conftest import WALL_CLOCK_COLUMNS, model_weights

    data = PreparedData.open(training_world.prepared)
    assert len(data.split_rows("same", "val")) > 0  # else the comparison would be empty
    overlay = training_world.overlay_with(train={**training_world.overlay["train"], "validate": False})
    for stage in ("stage1", "stage2"):
        mining = reference_run / "stage1" / "model.pt" if stage == "stage2" else None
        proc = run_cbev(*training_world.train_args(stage, tmp_path / stage, mining, overlay=overlay))
        assert proc.returncode == 0, proc.stderr[-3000:]
        on, off = model_weights(reference_run / stage / "model.pt"), model_weights(tmp_path / stage / "model.pt")
        assert list(on) == list(off) and all(torch.equal(on[k], off[k]) for k in on), stage
        log_on, log_off = (pd.read_csv(p / stage / "log.csv") for p in (reference_run, tmp_path))
        assert list(log_on.columns) == list(log_off.columns)
        val = list(VAL_COLUMNS[stage])
        assert log_off[val].isna().all().all()
        same = [c for c in log_on.columns if c not in val and c not in WALL_CLOCK_COLUMNS]
        pd.testing.assert_frame_equal(log_on[same], log_off[same])
