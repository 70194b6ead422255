"""`prepare.sizes.<dataset>.pano_band_deg`: full equirectangular panoramas cut to a band about the horizon
before the resize. The rows kept are those within the band, the cut of a full render is the band render of
the same camera, `prepare` and `cbev localize` cut alike, and a panorama that is not a full sphere is refused."""
import copy

import numpy as np
import pytest
from PIL import Image

from cbev.config import REPO_ROOT, load_config
from cbev.data.dataset import PreparedData
from cbev.data.prepare import crop_elevation_band, panorama_array, prepare_dataset
from cbev.data.synthetic.centred import camera_view
from cbev.data.synthetic.cvact_writer import cvact_suburb
from cbev.data.synthetic.panorama import PanoramaSpec
from cbev.errors import DataError
from cbev.localize import load_panorama


def _row_coded(height: int, width: int) -> Image.Image:
    """Row r holds r (red: r mod 256, green: r div 256)."""
    rows = np.repeat(np.arange(height)[:, None], width, axis=1)
    return Image.fromarray(np.stack([rows % 256, rows // 256, rows * 0], axis=2).astype(np.uint8))


@pytest.mark.parametrize("height, band", [(180, 30.0), (128, 32.7), (832, 32.7)])
def test_the_band_keeps_the_rows_within_it(height, band):
    full = PanoramaSpec.full(height, 2 * height)
    pixels = np.asarray(crop_elevation_band(_row_coded(height, 2 * height), band))[:, 0].astype(int)
    cut = pixels[:, 0] + 256 * pixels[:, 1]
    kept = np.zeros(height, dtype=bool)
    kept[cut] = True
    elevation = full.elevations_deg()
    half_row = 90.0 / height
    assert np.all(np.abs(elevation[kept]) <= band + half_row)
    assert np.all(np.abs(elevation[~kept]) >= band - half_row)
    assert np.array_equal(cut, np.arange(cut[0], cut[-1] + 1))  # one contiguous band
    assert abs(cut[0] - (height - 1 - cut[-1])) <= 1            # centred on the horizon
    assert crop_elevation_band(_row_coded(height, 2 * height), None).size == (2 * height, height)


def test_the_cut_of_a_full_render_is_the_band_render_of_the_same_camera():
    """A CVACT-like camera rendered as a full panorama and cut to CVUSA's +-32.7 deg matches the band
    rendering of the same camera far better than a band taken at the wrong height does."""
    city, cams = cvact_suburb(1, 2, 0)
    full_spec, band_deg = PanoramaSpec.full(128, 256), 180.0 * 46 / 256
    full = camera_view(city, cams[0], full_spec, np.random.default_rng(0))
    band = camera_view(city, cams[0], PanoramaSpec.band(46, 256), np.random.default_rng(0)).astype(float)
    cut = panorama_array(Image.fromarray(full), (46, 256), band_deg).astype(float)
    high = panorama_array(Image.fromarray(full[:64]), (46, 256)).astype(float)  # sky and facades
    assert np.abs(cut - band).mean() < 0.5 * np.abs(high - band).mean()


@pytest.fixture(scope="module")
def cvact_two_ways(tiny_datasets, tmp_path_factory, prepare_overlay):
    out = {}
    for name, band in (("whole", None), ("band", 32.7)):
        base = tmp_path_factory.mktemp(name)
        overlay = copy.deepcopy(prepare_overlay(base, {"cvact": tiny_datasets / "cvact"}))
        overlay["prepare"]["sizes"]["cvact"]["pano_band_deg"] = band
        prepare_dataset("cvact", load_config([], overrides=overlay, consistency=False), base / "cvact")
        out[name] = PreparedData.open(base / "cvact")
    return out


def test_prepare_cuts_each_panorama_and_nothing_else(cvact_two_ways, tiny_datasets):
    whole, band = cvact_two_ways["whole"], cvact_two_ways["band"]
    assert band.arrays["pano"].shape == whole.arrays["pano"].shape
    for name in ("aerial_stage1", "aerial_stage2", "aerial_cross"):
        assert np.array_equal(band.arrays[name], whole.arrays[name]), name
    size = band.arrays["pano"].shape[1:3]
    for i, path in enumerate(band.queries["path"][:3]):
        image = Image.open(tiny_datasets / "cvact" / path).convert("RGB")
        assert np.array_equal(band.arrays["pano"][i], panorama_array(image, size, 32.7))
        assert np.array_equal(whole.arrays["pano"][i], panorama_array(image, size))
    assert not np.array_equal(band.arrays["pano"], whole.arrays["pano"])


def test_a_band_panorama_cannot_be_cut_again(tiny_datasets, tmp_path, prepare_overlay):
    overlay = copy.deepcopy(prepare_overlay(tmp_path, {"cvusa": tiny_datasets / "cvusa"}))
    overlay["prepare"]["sizes"]["cvusa"]["pano_band_deg"] = 32.7
    with pytest.raises(DataError, match="crops full equirectangular panoramas") as err:
        prepare_dataset("cvusa", load_config([], overrides=overlay, consistency=False), tmp_path / "cvusa")
    assert err.value.key == "prepare.sizes.cvusa.pano_band_deg" and err.value.path.endswith(".jpg")
    assert not (tmp_path / "cvusa").exists()


def test_localize_cuts_as_prepare_did(tiny_datasets, tmp_path):
    path = next((tiny_datasets / "cvact" / "ANU_data_small" / "streetview").glob("*.jpg"))
    image = Image.open(path).convert("RGB")
    assert np.array_equal(load_panorama(path, (16, 32), 32.7), panorama_array(image, (16, 32), 32.7))
    strip = tmp_path / "strip.jpg"
    Image.new("RGB", (64, 16)).save(strip)
    with pytest.raises(DataError, match="cut to \\+-32.7 deg"):
        load_panorama(strip, (16, 64), 32.7)


def test_the_synthetic_default_cuts_cvact_to_cvusas_band_and_the_paper_does_not():
    default = load_config()["prepare"]["sizes"]
    assert default["cvact"]["pano_band_deg"] == pytest.approx(180.0 * 64 / 352, abs=0.05)  # CVUSA's strips
    assert "pano_band_deg" not in default["cvusa"] and "pano_band_deg" not in default["vigor"]
    paper = load_config([REPO_ROOT / "config" / "paper.yaml"])["prepare"]["sizes"]
    assert all(paper[name].get("pano_band_deg") is None for name in paper)
