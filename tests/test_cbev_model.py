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


def test_pano_max_stride_leaves_the_deeper_stages_out_of_f_p():
    """model.stage2.pano_max_stride 16: the panorama encoder has no stride-32 stage (nor its lateral), F_B keeps
    its shape, and a model.pt payload of it rebuilds the same model."""
    from cbev.errors import ConfigError
    from cbev.models.factory import model_from_payload

    config = load_config(overrides={"model": {"stage2": {"pano_max_stride": 16}}})
    torch.manual_seed(0)
    model = build_model("stage2", config["model"], "vigor", "known").eval()
    full = _model("cell")
    names = {n for n, _ in model.pano_encoder.named_parameters()}
    assert not any("stages_3" in n for n in names) and any("stages_2" in n for n in names)
    assert any("stages_3" in n for n, _ in full.pano_encoder.named_parameters())
    assert len(model.pano_encoder.lateral) == 3 and len(full.pano_encoder.lateral) == 4
    assert len(model.aerial_encoder.lateral) == len(full.aerial_encoder.lateral)  # F_A keeps every stage
    pano = torch.rand(2, 3, 64, 128)
    with torch.no_grad():
        f_bev, _ = model.encode_pano(pano)
        assert f_bev.shape == full.encode_pano(pano)[0].shape
        payload = {"stage": "stage2", "dataset": "vigor", "orientation": "known", "model_config": config["model"],
                   "model": model.state_dict()}
        assert torch.equal(model_from_payload(payload).eval().encode_pano(pano)[0], f_bev)
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"model": {"stage2": {"pano_stride": 16, "pano_max_stride": 8}}})
    assert err.value.key == "model.stage2.pano_max_stride"
