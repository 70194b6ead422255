"""C-BEV's map normalisation (model.stage2.normalize) and what it does to the score of a window."""
from __future__ import annotations

import pytest
import torch

from cbev.config import load_config
from cbev.models.factory import build_model


def _model(normalize: str):
    config = load_config(overrides={"model": {"stage2": {"normalize": normalize}}})
    torch.manual_seed(0)
    return build_model("stage2", config["model"], "vigor", "known").eval()


def test_cell_normalisation_gives_every_cell_the_same_energy():
    model = _model("cell")
    with torch.no_grad():
        f_aerial = model.encode_aerial(torch.rand(2, 3, 64, 64))
        f_bev, mask = model.encode_pano(torch.rand(2, 3, 64, 128))
    cells = f_aerial.shape[-1] ** 2
    assert torch.allclose(f_aerial.norm(dim=1), torch.full((2,) + f_aerial.shape[-2:], cells ** -0.5), atol=1e-5)
    valid = mask[0, 0] > 0
    norms = f_bev.norm(dim=1)[:, valid]
    assert torch.allclose(norms, torch.full_like(norms, int(valid.sum()) ** -0.5), atol=1e-5)
    assert torch.all(f_bev.norm(dim=1)[:, ~valid] == 0)


def test_global_normalisation_keeps_the_energy_differences_between_cells():
    model = _model("global")
    with torch.no_grad():
        f_aerial = model.encode_aerial(torch.rand(2, 3, 64, 64))
    assert torch.allclose(f_aerial.flatten(1).norm(dim=1), torch.ones(2), atol=1e-5)
    assert f_aerial.norm(dim=1).std() > 1e-3


def test_the_paper_config_normalises_globally():
    assert load_config(["config/paper.yaml"])["model"]["stage2"]["normalize"] == "global"


def test_an_unknown_normalisation_is_an_error():
    with pytest.raises(Exception, match="normalize"):
        load_config(overrides={"model": {"stage2": {"normalize": "window"}}})
