"""Config validation: the default and overlays are valid; bad keys, types and sizes name the key."""
import json
import subprocess
import sys

import pytest

from cbev.config import REPO_ROOT, load_config
from cbev.errors import ConfigError


@pytest.mark.parametrize("overlay", sorted(p.name for p in (REPO_ROOT / "config").glob("*.yaml")))
def test_shipped_configs_are_valid(overlay):
    """Every shipped overlay validates; one that sets a flavour is named after it (config/spread.yaml, which
    only changes how `compare` judges, keeps the default's)."""
    import yaml

    config = load_config([REPO_ROOT / "config" / overlay])
    raw = yaml.safe_load((REPO_ROOT / "config" / overlay).read_text())
    expected = overlay.removesuffix(".yaml") if "flavour" in raw and overlay != "config.yaml" else "synthetic"
    assert config["flavour"] == expected


@pytest.mark.parametrize("overrides, key, words", [
    ({"prepare": {"bogus": 1}}, "prepare", "unknown key"),
    ({"seed": "zero"}, "seed", "not of type 'integer'"),
    ({"datasets": {"vigor": {"labels": "fixed"}}}, "datasets.vigor.labels", "is not one of"),
    ({"model": {"stage2": {"n_t": {"vigor": 20}}}}, "model.stage2.n_t.vigor", "l_A - l_B + 1"),
    ({"model": {"stage2": {"stride": 16}}}, "model.stage2.l_B.vigor", "exceeds l_A = 4"),
    ({"synthetic": {"vigor": {"style_overrides": {"Boston": {}}}}}, "synthetic.vigor.style_overrides",
     "is not one of"),
    ({"synthetic": {"vigor": {"style_overrides": {"Chicago": {"street_tree_prob": "many"}}}}},
     "synthetic.vigor.style_overrides.Chicago.street_tree_prob", "not of type"),
])
def test_bad_config_names_the_key(overrides, key, words):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=overrides)
    assert err.value.key == key
    assert words in str(err.value)


def test_stride_without_channel_count(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  stage2:\n    stride: 32\n    l_B: {vigor: 2, cvusa: 2, cvact: 2}\n"
                   "    n_t: {vigor: 1, cvusa: 1, cvact: 1}\n")
    with pytest.raises(ConfigError, match="stride 32 has no channel count") as err:
        load_config([bad])
    assert err.value.key == "model.stage2.channels"


def test_cli_reports_config_error_and_exits_nonzero(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  stage1: {epochs: many}\n")
    proc = subprocess.run([sys.executable, "-m", "cbev", "check-config", "--config", str(bad)],
                          capture_output=True, text=True, cwd=REPO_ROOT)
    assert proc.returncode == 2
    assert "train.stage1.epochs" in proc.stderr and "bad.yaml" in proc.stderr
    ok = subprocess.run([sys.executable, "-m", "cbev", "check-config", "--config-json",
                         json.dumps({"seed": 3})], capture_output=True, text=True, cwd=REPO_ROOT)
    assert ok.returncode == 0, ok.stderr


def test_prior_temperature_follows_stage1_unless_set():
    from cbev.config import load_config, prior_temperature

    config = load_config(overrides={"eval": {"prior_temperature": None}})
    assert prior_temperature(config) == config["train"]["stage1"]["temperature"]
    assert load_config(["config/paper.yaml"])["eval"]["prior_temperature"] is None
    assert prior_temperature(load_config(overrides={"eval": {"prior_temperature": 0.2}})) == 0.2


def test_pose_temperature_follows_stage2_unless_set():
    from cbev.config import pose_temperature

    config = load_config(overrides={"eval": {"pose_temperature": None}})
    assert pose_temperature(config) == config["model"]["stage2"]["temperature"]
    paper = load_config(["config/paper.yaml"])
    assert paper["eval"]["pose_temperature"] is None  # the paper reads the pose off at its training temperature
    assert pose_temperature(paper) == paper["model"]["stage2"]["temperature"] == 0.01
    assert pose_temperature(load_config(overrides={"eval": {"pose_temperature": 0.004}})) == 0.004
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"eval": {"pose_temperature": 0.0}})
    assert err.value.key == "eval.pose_temperature"
