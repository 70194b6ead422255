"""The colour jitter against torchvision's single adjustments, and its invariants."""
import numpy as np
import pytest
import torch
import torchvision.transforms.functional as TF

from cbev.data.photometric import colour_jitter, colour_matrix


def _image(seed=0, shape=(12, 20, 3)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


def _apply(image: np.ndarray, brightness=1.0, contrast=1.0, saturation=1.0, hue=0.0) -> np.ndarray:
    x = image.astype(np.float32) / 255.0
    luma = float(x.reshape(-1, 3).mean(0) @ np.array([0.299, 0.587, 0.114]))
    m, b = colour_matrix(brightness, contrast, saturation, hue, luma)
    return np.clip(x.reshape(-1, 3) @ m.T + b, 0, 1).reshape(image.shape)


@pytest.mark.parametrize("factor", [0.7, 1.3])
@pytest.mark.parametrize("name", ["brightness", "contrast", "saturation"])
def test_single_adjustment_matches_torchvision(name, factor):
    image = _image()
    ours = _apply(image, **{name: factor})
    ref = getattr(TF, f"adjust_{name}")(torch.from_numpy(image.astype(np.float32) / 255).permute(2, 0, 1), factor)
    assert np.abs(ours - ref.permute(1, 2, 0).numpy()).max() < 2e-3  # torchvision's luma weights: 0.2989


def test_hue_turn_keeps_grey_and_luma_and_a_full_turn_is_identity():
    image = _image(1)
    grey = np.repeat(image[..., :1], 3, axis=2)
    turned = _apply(grey, hue=0.3)
    assert np.abs(turned - grey / 255.0).max() < 1e-5
    luma = np.array([0.299, 0.587, 0.114])
    x = _apply(image, hue=0.2)  # a hue rotation keeps the luma where nothing clips
    inside = (x > 0.001).all(-1) & (x < 0.999).all(-1)
    assert np.abs((x @ luma) - (image / 255.0) @ luma)[inside].max() < 1e-4
    assert np.abs(_apply(image, hue=1.0) - image / 255.0).max() < 1e-5


def test_jitter_is_seeded_and_zero_strength_is_identity():
    image = _image(2)
    assert colour_jitter(image, np.random.default_rng(0), 0.0) is image
    one = colour_jitter(image, np.random.default_rng(5), 0.15)
    assert np.array_equal(one, colour_jitter(image, np.random.default_rng(5), 0.15))
    assert not np.array_equal(one, colour_jitter(image, np.random.default_rng(6), 0.15))
    assert one.dtype == np.uint8 and one.shape == image.shape


def test_pair_dataset_jitters_each_view_on_its_own():
    """Grey inputs make the jitter visible as one colour cast per view: the two views' casts differ,
    and without the option the training pair keeps its colours."""
    from pathlib import Path

    import pandas as pd

    from cbev.data.dataset import PairDataset, PreparedData

    arrays = {"pano": np.full((2, 8, 16, 3), 128, np.uint8), "aerial_stage1": np.full((2, 8, 8, 3), 128, np.uint8)}
    queries = pd.DataFrame({"pos": [0, 1]})
    data = PreparedData(Path("grey"), queries, pd.DataFrame({"x": [0, 1]}), arrays)
    plain = PairDataset(data, np.arange(2), "aerial_stage1", "known", augment=True)
    jittered = PairDataset(data, np.arange(2), "aerial_stage1", "known", augment=True, colour_jitter=0.3)
    assert torch.equal(plain[0]["pano"][:, 0, 0], plain[0]["aerial"][:, 0, 0])
    pano, aerial = jittered[0]["pano"][:, 0, 0], jittered[0]["aerial"][:, 0, 0]
    assert not torch.allclose(pano, aerial, atol=1e-3)
