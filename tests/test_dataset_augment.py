"""Augmentations keep the two views consistent: a rotated aerial matches the rolled panorama."""
import numpy as np

from cbev.data.dataset import roll_heading, fixed_test_headings


def _scene(width=64):
    """A panorama whose column colour encodes its azimuth, and the azimuth of aerial directions."""
    az = ((np.arange(width) + 0.5) / width - 0.5) * 360.0
    pano = np.tile(np.round((az % 360) / 360 * 255).astype(np.uint8)[None, :, None], (8, 1, 3))
    return pano, az


def test_roll_heading_centre_column_looks_toward_heading():
    pano, az = _scene()
    w = pano.shape[1]
    for heading in (0.0, 90.0, 180.0, 270.0, 45.0):
        rolled = roll_heading(pano, heading)
        centre = rolled[0, w // 2, 0]
        expected = pano[0, (w // 2 + int(round(heading / 360 * w))) % w, 0]
        assert centre == expected
        # the centre column of the rolled panorama sees azimuth `heading` (within one column)
        seen = az[(w // 2 + int(round(heading / 360 * w))) % w] % 360
        assert min(abs(seen - heading), 360 - abs(seen - heading)) <= 360 / w


def test_rot90_of_aerial_matches_roll_by_90():
    """A point east of the camera appears at the top of the aerial rotated by 90 deg counter-clockwise,
    and at the centre column of the panorama rolled to heading 90."""
    aerial = np.zeros((9, 9), dtype=np.uint8)
    aerial[4, 8] = 1  # east of the centre
    rotated = np.rot90(aerial, 1)
    assert rotated[0, 4] == 1  # now straight up ("forward")
    pano, az = _scene()
    rolled = roll_heading(pano, 90.0)
    w = pano.shape[1]
    seen = float(rolled[0, w // 2, 0]) / 255 * 360  # decode the azimuth the centre column sees
    assert abs(seen - 90.0) <= 360 / w


def test_fixed_headings_are_seeded_and_whole_columns():
    a, b = fixed_test_headings(100, 128, seed=1), fixed_test_headings(100, 128, seed=1)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, fixed_test_headings(100, 128, seed=2))
    assert np.allclose((a / 360 * 128) % 1, 0)
    assert a.min() >= 0 and a.max() < 360


class _Prepared:
    """The two arrays and the query table a PairDataset reads."""

    def __init__(self, n=6, seed=0):
        rng = np.random.default_rng(seed)
        self.arrays = {"pano": rng.integers(0, 256, (n, 8, 32, 3), dtype=np.uint8),
                       "aerial": rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8)}
        import pandas as pd
        self.queries = pd.DataFrame({"pos": np.arange(n)})


def _items(mode, rotate, epochs=4):
    from cbev.data.dataset import PairDataset
    ds = PairDataset(_Prepared(), np.arange(6), "aerial", mode, augment=True, flip=True, rotate=rotate)
    plain = PairDataset(_Prepared(), np.arange(6), "aerial", "known", augment=False)
    out = []
    for epoch in range(epochs):
        ds.set_epoch(epoch)
        out += [(ds[i], plain[i]) for i in range(len(ds))]
    return out


def test_without_rotation_known_orientation_pairs_stay_north_up():
    for item, plain in _items("known", rotate=False):
        assert np.array_equal(item["aerial"], plain["aerial"]) and np.array_equal(item["pano"], plain["pano"])
        assert float(item["heading"]) == 0.0


def test_without_rotation_unknown_orientation_still_draws_a_heading_per_sample():
    from cbev.data.dataset import to_tensor
    items = _items("unknown", rotate=False)
    headings = {float(item["heading"]) for item, _ in items}
    assert len(headings) > len(items) // 2  # random headings, not one per panorama
    data = _Prepared()
    for item, plain in items:
        assert np.array_equal(item["aerial"], plain["aerial"])  # the aerial is never turned
        q = int(item["query"])
        assert np.array_equal(item["pano"], to_tensor(roll_heading(data.arrays["pano"][q], float(item["heading"]))))


def test_with_rotation_aerials_are_turned():
    turned = [not np.array_equal(item["aerial"], plain["aerial"]) for item, plain in _items("known", rotate=True)]
    assert 0 < sum(turned) < len(turned)


def test_rotate_augmentation_is_one_switch_or_one_per_dataset():
    import pytest

    from cbev.config import load_config
    from cbev.errors import ConfigError
    from cbev.train.trainer import rotate_augmentation
    per = {"vigor": False, "cvusa": True, "cvact": True}
    assert [rotate_augmentation({"rotate_augmentation": per}, d) for d in per] == [False, True, True]
    assert rotate_augmentation({}, "vigor") and not rotate_augmentation({"rotate_augmentation": False}, "cvact")
    assert rotate_augmentation({"rotate_augmentation": per}, "prepared")  # a folder named after no dataset
    assert load_config(overrides={"train": {"stage2": {"rotate_augmentation": per}}})["train"]["stage2"][
        "rotate_augmentation"] == per
    with pytest.raises(ConfigError, match="rotate_augmentation"):
        load_config(overrides={"train": {"stage2": {"rotate_augmentation": {"vigor": False}}}})


def test_shift_moves_the_camera_pixel_into_the_centred_square():
    """Every pixel moves by one shift, what the shift uncovers is zero, and the camera pixel lands within
    the centred square of side `side` x the image's, at places that vary."""
    from cbev.data.dataset import shift_to
    n, side = 64, 0.5
    rows, cols = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    aerial = np.stack([rows + 1, cols + 1, np.full_like(rows, 255)], -1).astype(np.uint8)  # encodes its pixel
    rng = np.random.default_rng(0)
    for cam in ((16.0, 47.9), (40.2, 20.0), (32.0, 32.0)):
        landed = set()
        for _ in range(30):
            out = shift_to(aerial, np.array(cam), rng, side)
            covered = out[..., 2] == 255
            dr = rows[covered] - (out[..., 0][covered].astype(int) - 1)
            dc = cols[covered] - (out[..., 1][covered].astype(int) - 1)
            assert len(set(dr)) == 1 and len(set(dc)) == 1  # one translation
            dr, dc = int(dr[0]), int(dc[0])
            assert int(covered.sum()) == (n - abs(dr)) * (n - abs(dc)) and not out[~covered].any()
            r, c = cam[0] + dr, cam[1] + dc
            assert abs(r - n / 2) <= side * n / 2 + 0.5 and abs(c - n / 2) <= side * n / 2 + 0.5
            landed.add((round(r), round(c)))
        assert len(landed) > 15
