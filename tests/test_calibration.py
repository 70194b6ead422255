"""The stage-1 prior's temperature fitted on validation queries (cbev.train.calibration)."""
from __future__ import annotations

import pytest
import torch

from cbev.config import load_config, prior_temperature
from cbev.train.calibration import fit_temperature


@pytest.mark.parametrize("true_t", [0.02, 0.1, 0.5])
def test_fit_recovers_the_temperature_that_generated_the_positives(true_t):
    gen = torch.Generator().manual_seed(0)
    sims = torch.rand(4000, 50, generator=gen, dtype=torch.float64) * 2 - 1
    positives = torch.multinomial(torch.softmax(sims / true_t, dim=1), 1, generator=gen)[:, 0]
    assert fit_temperature(sims, positives) == pytest.approx(true_t, rel=0.15)


def test_positives_unrelated_to_the_similarities_get_a_flat_prior():
    gen = torch.Generator().manual_seed(1)
    sims = torch.rand(2000, 50, generator=gen) * 2 - 1
    positives = torch.randint(0, 50, (2000,), generator=gen)
    assert fit_temperature(sims, positives) > 2.0  # softmax(sims / T) within a few % of uniform


def test_the_prior_temperature_comes_from_the_stage1_model_when_configured(tmp_path):
    config = load_config(overrides={"eval": {"prior_temperature": "validation"}})
    fitted, none = tmp_path / "fitted.pt", tmp_path / "none.pt"
    torch.save({"model": {}, "stage": "stage1", "prior_temperature": 0.37}, fitted)
    torch.save({"model": {}, "stage": "stage1", "prior_temperature": None}, none)
    assert prior_temperature(config, fitted) == 0.37
    assert prior_temperature(config, none) == config["train"]["stage1"]["temperature"]
    trained = load_config(overrides={"eval": {"prior_temperature": None}})
    assert prior_temperature(trained, fitted) == trained["train"]["stage1"]["temperature"]


def test_an_unknown_prior_temperature_is_a_config_error():
    with pytest.raises(Exception, match="prior_temperature"):
        load_config(overrides={"eval": {"prior_temperature": "test"}})
