"""model.backbone.input_norm: each input image standardised per channel before the encoders."""
from __future__ import annotations

import pytest
import torch

from cbev.config import load_config
from cbev.models.backbone import STANDARDISE_EPS, standardise_images
from cbev.models.factory import build_model


def _model(stage: str, input_norm: str) -> torch.nn.Module:
    config = load_config(overrides={"model": {"backbone": {"input_norm": input_norm}}})
    torch.manual_seed(0)
    return build_model(stage, config["model"], "vigor", "known").eval()


def test_standardise_images_matches_a_per_image_per_channel_loop():
    x = torch.randn(3, 3, 8, 12, dtype=torch.float64) * 2 + 1
    out = standardise_images(x)
    for b in range(3):
        for c in range(3):
            pixels = x[b, c]
            expected = (pixels - pixels.mean()) / (pixels.std(unbiased=False) + STANDARDISE_EPS)
            assert torch.allclose(out[b, c], expected)


def test_a_brighter_or_tinted_copy_of_an_image_embeds_the_same():
    # a gain and offset per channel (another city's light, another camera's colour response) is undone
    # exactly up to the epsilon's share of the spread: the copy's spread is scaled 1.5, 2, 2.5 times
    model = _model("stage1", "image")
    x = torch.randn(2, 3, 64, 64)
    gain = torch.tensor([1.5, 2.0, 2.5]).view(1, 3, 1, 1)
    tinted = x * gain + torch.tensor([0.3, -0.2, 0.5]).view(1, 3, 1, 1)
    with torch.no_grad():
        a, b = model(x), model(tinted)
        plain = _model("stage1", "dataset")
        c, d = plain(x), plain(tinted)
    assert (a - b).abs().max() < 0.1 * (c - d).abs().max()
    assert (a - b).abs().max() < 0.05


@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_the_checkpoint_layout_does_not_depend_on_input_norm(stage):
    # a forward hook, no wrapper: the state dict of either setting loads into the other
    a, b = _model(stage, "image"), _model(stage, "dataset")
    assert list(a.state_dict()) == list(b.state_dict())
    b.load_state_dict(a.state_dict())


def test_the_paper_config_uses_the_dataset_statistics_only():
    assert load_config(["config/paper.yaml"])["model"]["backbone"]["input_norm"] == "dataset"
    assert load_config()["model"]["backbone"]["input_norm"] == "image"


def test_an_unknown_input_norm_is_refused():
    with pytest.raises(Exception, match="input_norm"):
        load_config(overrides={"model": {"backbone": {"input_norm": "batch"}}})
