"""model.backbone.input_norm and instance_norm_stages: each input image standardised per channel before the
encoders, half of the channels of early stages instance-normalised."""
from __future__ import annotations

import pytest
import torch

from cbev.config import load_config
from cbev.models.backbone import STANDARDISE_EPS, create_backbone, half_instance_norm, standardise_images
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


def test_half_instance_norm_matches_a_per_image_per_channel_loop():
    x = torch.randn(2, 6, 5, 7, dtype=torch.float64) * 3 + 2
    out = half_instance_norm(x)
    for b in range(2):
        for c in range(3):
            pixels = x[b, c]
            expected = (pixels - pixels.mean()) / torch.sqrt(pixels.var(unbiased=False) + 1e-5)
            assert torch.allclose(out[b, c], expected)
        assert torch.equal(out[b, 3:], x[b, 3:])  # the other half is kept as it is


@pytest.mark.parametrize("features_only", [False, True])
def test_instance_norm_stages_normalise_the_first_half_of_a_stages_output(features_only):
    cfg = {**load_config()["model"]["backbone"], "instance_norm_stages": [0]}
    torch.manual_seed(0)
    net = create_backbone(cfg, features_only=features_only, out_indices=(0,) if features_only else None).eval()
    stage = net.stages_0 if features_only else net.stages[0]
    seen = []
    stage.register_forward_hook(lambda module, args, out: seen.append(out))  # runs after the normalising hook
    with torch.no_grad():
        net(torch.randn(2, 3, 64, 64) * 2 + 1)
    half = seen[0].shape[1] // 2
    normed, kept = seen[0][:, :half], seen[0][:, half:]
    assert torch.allclose(normed.mean(dim=(2, 3)), torch.zeros(2, half), atol=1e-4)
    assert torch.allclose(normed.var(dim=(2, 3), unbiased=False), torch.ones(2, half), atol=1e-2)
    assert kept.mean(dim=(2, 3)).abs().max() > 0.05  # the second half keeps its per-image statistics


def test_instance_norm_stages_leave_the_checkpoint_layout_alone():
    plain = _model("stage2", "image")
    config = load_config(overrides={"model": {"backbone": {"instance_norm_stages": [0, 1]}}})
    with_in = build_model("stage2", config["model"], "vigor", "known")
    assert list(plain.state_dict()) == list(with_in.state_dict())
    with_in.load_state_dict(plain.state_dict())


def test_the_paper_config_has_no_instance_norm_and_a_stage_beyond_convnext_is_refused():
    assert load_config(["config/paper.yaml"])["model"]["backbone"]["instance_norm_stages"] == []
    with pytest.raises(Exception, match="instance_norm_stages"):
        load_config(overrides={"model": {"backbone": {"instance_norm_stages": [4]}}})
