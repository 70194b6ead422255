"""The pretraining stand-in (config `pretrain`): which trainings start from it, and what it loads."""
from __future__ import annotations

import re

import pytest
import yaml
import torch
from test_workflow import _snakemake

from cbev.config import REPO_ROOT, load_config
from cbev.errors import CbevError, ConfigError
from cbev.models.factory import build_model
from cbev.train.trainer import _load_init


def _stage2(config: dict, stride: int):
    model = {**config["model"], "stage2": {**config["model"]["stage2"], "stride": stride}}
    return build_model("stage2", model, "vigor", "known")


def test_pretrained_weights_fill_the_backbones_and_leave_other_heads_fresh(tmp_path):
    config = load_config()
    torch.manual_seed(0)
    source = _stage2(config, 4).state_dict()
    path = tmp_path / "model.pt"
    torch.save({"model": source, "stage": "stage2"}, path)
    torch.manual_seed(1)
    target = _stage2(config, 8)  # another stride: other lateral convs and another channel count
    fresh = {k: v.clone() for k, v in target.state_dict().items()}
    _load_init(target, path, "stage2", torch.device("cpu"), partial=True)
    loaded = target.state_dict()
    fits = {k for k in loaded if k in source and source[k].shape == loaded[k].shape}
    assert {k for k in loaded if ".backbone." in k} <= fits
    assert all(torch.equal(loaded[k], source[k]) for k in fits)
    heads = set(loaded) - fits
    assert "bev.feature_head.weight" in heads  # 16 -> 8 channels at stride 8
    assert all(torch.equal(loaded[k], fresh[k]) for k in heads)


def test_pretrained_weights_of_another_backbone_are_an_error(tmp_path):
    config = load_config()
    other = {**config["model"], "backbone": {**config["model"]["backbone"], "dims": [8, 16, 32, 48]}}
    path = tmp_path / "model.pt"
    torch.save({"model": build_model("stage2", other, "vigor", "known").state_dict(), "stage": "stage2"}, path)
    with pytest.raises(CbevError, match="backbone"):
        _load_init(_stage2(config, 4), path, "stage2", torch.device("cpu"), partial=True)


def test_pretraining_world_must_not_be_the_benchmark_world():
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"pretrain": {"seed": 0}})
    assert err.value.key == "pretrain.seed"


def _plan(*extra: str) -> str:
    out = _snakemake(["-n", "--forceall", "--nolock", "-p", "tables", *extra], REPO_ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_trainings_from_scratch_start_from_the_pretraining_models(tmp_path):
    both = tmp_path / "both.yaml"
    both.write_text("pretrain: {stages: [stage1, stage2]}\n")
    plan = _plan("--configfile", str(both))
    commands = [c for c in plan.split("\n\n") if " -m cbev train " in c]
    # Pretraining runs on its own world, on that world's cross-area training cities.
    pre = [c for c in commands if "--out results/pretrain/" in c]
    assert len(pre) == 2 and all("--prepared data/pretrain/prepared/vigor --benchmark cross" in c for c in pre)
    for command in commands:
        if "--out results/pretrain/" in command:
            continue
        stage = re.search(r" -m cbev train (stage\d)", command).group(1)
        if "--orientation unknown" in command:  # starts from its known-orientation twin instead
            assert "--pretrained-model" not in command and "--init-model" in command
        else:
            assert f"--pretrained-model results/pretrain/{stage}/model.pt" in command


def test_pretrain_stages_chooses_which_stage_starts_from_a_pretraining_model(tmp_path):
    only2 = tmp_path / "only2.yaml"
    only2.write_text("pretrain: {stages: [stage2]}\n")
    commands = [c for c in _plan("--configfile", str(only2)).split("\n\n") if " -m cbev train " in c]
    assert [c for c in commands if "--out results/pretrain/" in c] == \
        [c for c in commands if "--out results/pretrain/stage2" in c] != []
    known = [c for c in commands if "--orientation known" in c and "--out results/models/" in c]
    assert all(("--pretrained-model results/pretrain/stage2/model.pt" in c) == (" train stage2 " in c)
               for c in known)
    assert any(" train stage1 " in c for c in known) and "results/pretrain/stage1" not in "".join(commands)


def test_pretrain_stages_per_dataset(tmp_path):
    per = tmp_path / "per.yaml"
    per.write_text("pretrain: {stages: {vigor: [stage1, stage2], vigor-cross: [stage2], cvusa: [stage2], "
                   "cvact: []}}\n")
    commands = [c for c in _plan("--configfile", str(per)).split("\n\n") if " -m cbev train " in c]
    known = [c for c in commands if "--orientation known" in c and "--out results/models/" in c]
    wanted = {"vigor-same": {"stage1", "stage2"}, "vigor-cross": {"stage2"}, "cvusa-main": {"stage2"},
              "cvact-val": set()}
    for command in known:
        setting = re.search(r"--out results/models/([\w-]+)/", command).group(1)
        stage = re.search(r" -m cbev train (stage\d)", command).group(1)
        assert ("--pretrained-model" in command) == (stage in wanted[setting]), command[:200]
        if stage in wanted[setting]:
            assert f"--pretrained-model results/pretrain/{stage}/model.pt" in command
    assert {re.search(r"--out results/models/([\w-]+)/", c).group(1) for c in known} == set(wanted)


@pytest.mark.parametrize("stages, key, words", [
    ("[]", "pretrain.stages", "should be non-empty"),
    ("{vigor: [stage1], mars: [stage2]}", "pretrain.stages", "'mars' was unexpected"),
    ("{vigor: [stage3], cvusa: [], cvact: []}", "pretrain.stages.vigor.0", "'stage3' is not one of"),
    ("stage1", "pretrain.stages", "is not of type 'array' or 'object'"),
])
def test_pretrain_stages_that_are_not_stages_are_an_error(stages, key, words):
    """The error says what is wrong within the form the value has (a list, or a map per dataset), not
    only that it matches neither."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"pretrain": {"stages": yaml.safe_load(stages)}})
    assert err.value.key == key and words in str(err.value)
    assert "any of the given schemas" not in str(err.value)


def test_without_pretraining_no_training_waits_for_it(tmp_path):
    off = tmp_path / "off.yaml"
    off.write_text("pretrain: {enabled: false}\n")
    plan = _plan("--configfile", str(off))
    assert "--pretrained-model" not in plan and "results/pretrain/" not in plan
    # The paper config starts from timm's ImageNet weights instead.
    paper = load_config(["config/paper.yaml"])
    assert paper["model"]["backbone"]["pretrained"] and not paper["pretrain"]["enabled"]
