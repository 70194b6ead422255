"""`prepare.sizes.<dataset>.stage2_aerial_px`: stage 2's aerials at their own side in pixels. The stage-2 array
and its geometry follow it, stage 1's and Table 6's arrays keep `aerial_px`, and the l_A checks (for CVUSA and
CVACT also on `aerial_px`, Table 6's aerial_cross) and the stride ablation's geometry use the stage-2 side."""
import copy

import numpy as np
import pytest

from cbev.config import REPO_ROOT, load_config, stage2_aerial_px
from cbev.data.dataset import PreparedData
from cbev.data.prepare import prepare_dataset
from cbev.errors import ConfigError
from cbev.experiments import variant_overlay


@pytest.fixture(scope="module")
def two_preparations(tiny_datasets, tmp_path_factory, prepare_overlay):
    """The tiny VIGOR prepared as the tests' default (16 px at 4 m) and with stage-2 aerials of 32 px at 2 m."""
    out = {}
    for name, extra in (("default", {}), ("fine", {"stage2_aerial_px": 32, "stage2_m_per_px": 2.0})):
        base = tmp_path_factory.mktemp(name)
        overlay = copy.deepcopy(prepare_overlay(base, {"vigor": tiny_datasets / "vigor"}))
        overlay["prepare"]["sizes"]["vigor"].update(extra)
        config = load_config([], overrides=overlay, consistency=False)
        prepare_dataset("vigor", config, base / "vigor")
        out[name] = PreparedData.open(base / "vigor")
    return out


def test_stage2_array_takes_its_own_side(two_preparations):
    default, fine = two_preparations["default"], two_preparations["fine"]
    n = len(default.references)
    assert default.arrays["aerial_stage2"].shape == (n, 16, 16, 3)
    assert fine.arrays["aerial_stage2"].shape == (n, 32, 32, 3)
    for name in ("pano", "aerial_stage1", "aerial_cross"):  # stage 1's and Table 6's arrays are untouched
        assert np.array_equal(fine.arrays[name], default.arrays[name]), name
    for column in ("cam_row_stage1", "cam_col_stage1"):
        assert np.array_equal(fine.queries[column], default.queries[column])
    assert np.allclose(fine.references["m_per_px_stage2"], 2.0, rtol=0.05)


def test_stage2_camera_pixel_is_the_same_ground_point(two_preparations):
    """The camera's offset from the aerial's centre in metres is the same at both sizes (within the
    half-pixel of the centred crop or pad)."""
    metres = {}
    for name, data in two_preparations.items():
        px = data.arrays["aerial_stage2"].shape[1]
        mpp = data.references["m_per_px_stage2"].to_numpy()[data.queries["pos"].to_numpy()]
        metres[name] = np.stack([(data.queries[f"cam_{axis}_stage2"].to_numpy() - px / 2) * mpp
                                 for axis in ("row", "col")])
    half_pixel = 0.5 * 4.0 * 1.05
    assert np.abs(metres["fine"] - metres["default"]).max() <= half_pixel
    assert np.abs(metres["default"]).max() > 4 * half_pixel  # the cameras are not all at the centre


def test_l_a_checks_use_the_stage2_side():
    fine = {"prepare": {"sizes": {"vigor": {"stage2_m_per_px": 0.504, "stage2_aerial_px": 128}}}}
    config = load_config(overrides=copy.deepcopy(fine) | {"model": {"stage2": {"l_B": {"vigor": 13},
                                                                              "n_t": {"vigor": 20}}}})
    assert stage2_aerial_px(config["prepare"]["sizes"]["vigor"]) == 128
    assert stage2_aerial_px(config["prepare"]["sizes"]["cvusa"]) == 64  # unset: aerial_px
    with pytest.raises(ConfigError, match=r"n_t = 21 > l_A - l_B \+ 1 = 20 \(l_A = 32") as err:
        load_config(overrides=copy.deepcopy(fine) | {"model": {"stage2": {"l_B": {"vigor": 13},
                                                                         "n_t": {"vigor": 21}}}})
    assert err.value.key == "model.stage2.n_t.vigor"
    with pytest.raises(ConfigError, match="exceeds l_A = 32 \\(stage-2 aerial 128 px"):
        load_config(overrides=copy.deepcopy(fine) | {"model": {"stage2": {"l_B": {"vigor": 33}}}})


def test_stride_ablation_scales_from_the_stage2_side():
    """Stride 16 on 128-px stage-2 aerials: l_A 8, so the default's 19 translations scale to 5 (on the 64-px
    aerials of the same BEV l_A would be 4 and leave room for 2)."""
    config = load_config([REPO_ROOT / "config" / "synthetic_fine.yaml"])
    s2 = variant_overlay(config, "stride16", "stage2")["model"]["stage2"]
    assert (s2["l_B"]["vigor"], s2["n_t"]["vigor"]) == (3, 5)
    s2 = variant_overlay(config, "stride8", "stage2")["model"]["stage2"]
    assert (s2["l_B"]["vigor"], s2["n_t"]["vigor"]) == (7, 10)
    del config["prepare"]["sizes"]["vigor"]["stage2_aerial_px"]  # the same BEV on 64-px aerials
    s2 = variant_overlay(config, "stride16", "stage2")["model"]["stage2"]
    assert (s2["l_B"]["vigor"], s2["n_t"]["vigor"]) == (3, 2)


def test_l_a_checks_cover_table6_aerial_cross():
    """Table 6's metric-size chain trains stage 2 on aerial_cross, which keeps aerial_px: a CVUSA BEV that fits
    128-px stage-2 aerials but not the 64-px aerial_cross is refused, naming the key and the array; VIGOR, which
    has no such chain, keeps its larger BEV on larger stage-2 aerials."""
    sizes = {"prepare": {"sizes": {"cvusa": {"stage2_aerial_px": 128}}}}
    config = load_config(overrides=copy.deepcopy(sizes))  # the default l_B 16 fits both sides
    assert stage2_aerial_px(config["prepare"]["sizes"]["cvusa"]) == 128
    with pytest.raises(ConfigError, match=r"l_B = 20 exceeds l_A = 16 \(Table 6's aerial_cross 64 px") as err:
        load_config(overrides=copy.deepcopy(sizes) | {"model": {"stage2": {"l_B": {"cvusa": 20}}}})
    assert err.value.key == "model.stage2.l_B.cvusa"
    with pytest.raises(ConfigError, match=r"n_t = 3 > l_A - l_B \+ 1 = 1 \(l_A = 16, l_B = 16\), "
                                          r"Table 6's aerial_cross 64 px") as err:
        load_config(overrides=copy.deepcopy(sizes) | {"model": {"stage2": {"n_t": {"cvusa": 3}}}})
    assert err.value.key == "model.stage2.n_t.cvusa"
    load_config([REPO_ROOT / "config" / "synthetic_fine.yaml"])  # VIGOR: l_B 13, n_t 19 on 128-px aerials
