"""The dataset registry: every per-dataset part of the suite follows it, and a fourth dataset is one entry."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from cbev.cli import build_parser
from cbev.config import load_config, load_schema
from cbev.data import registry
from cbev.data.index import DatasetIndex
from cbev.data.layout import check_roots
from cbev.data.prepare import load_index, prepare_dataset
from cbev.data.synthetic import generate_all
from cbev.errors import DataError

from test_synthetic import MICRO


def _per_dataset_maps(node, path=""):
    """(key, names) of every schema object keyed by datasets (two registered names or more among its keys;
    pretrain's lone `vigor` overrides the VIGOR-like pretraining world)."""
    if isinstance(node, dict):
        props = node.get("properties")
        if isinstance(props, dict) and len(set(props) & set(registry.names())) >= 2:
            yield path, set(props)
        for key, value in node.items():
            yield from _per_dataset_maps(value, f"{path}.{key}" if path else key)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _per_dataset_maps(value, f"{path}[{i}]")


def test_every_per_dataset_map_of_the_schema_names_every_registered_dataset():
    maps = list(_per_dataset_maps(load_schema()))
    # l_B and n_t use per_dataset_int; the training's per-dataset values the per_setting $defs
    assert {p for p, _ in maps} >= {"properties.datasets", "properties.synthetic", "$defs.per_dataset_int",
                                    "$defs.per_setting_int", "$defs.per_setting_bool"}
    for path, keys in maps:
        assert set(registry.names()) <= keys, f"schema {path} lacks {set(registry.names()) - keys}"


def test_the_default_config_has_a_section_for_every_dataset():
    config = load_config()
    for section in (config["datasets"], config["synthetic"], config["prepare"]["sizes"],
                    config["model"]["stage2"]["l_B"], config["model"]["stage2"]["n_t"]):
        assert set(registry.names()) <= set(section)


def test_recognise_picks_the_most_specific_marker(tmp_path):
    written = generate_all(tmp_path, MICRO, 0)
    for name, root in written.items():
        assert registry.recognise(root).name == name  # a CVUSA root has a `splits` folder, as VIGOR's
    with pytest.raises(DataError, match="not a VIGOR / CVUSA / CVACT root"):
        registry.recognise(tmp_path)
    with pytest.raises(DataError, match="unknown dataset 'kitti'"):
        registry.entry("kitti")


# A fourth dataset for the test below: CVACT's synthetic files under another name and marker.
def write_toy(out_dir, cfg, seed):
    from cbev.data.synthetic.cvact_writer import write_cvact

    written = write_cvact(Path(out_dir) / "_toy_tmp", cfg, seed)
    target = Path(out_dir) / "toy"
    shutil.move(str(written), target)
    shutil.rmtree(Path(out_dir) / "_toy_tmp")
    (target / "TOY_README.txt").write_text("a toy dataset\n")
    return target


def load_toy(root):
    from cbev.data.cvact import load_cvact

    index = load_cvact(root)
    return DatasetIndex(name="toy", root=index.root, benchmarks=index.benchmarks, queries=index.queries,
                        references=index.references)


def test_a_fourth_dataset_is_one_registry_entry(tmp_path, monkeypatch):
    toy = registry.DatasetEntry("toy", "Toy", ("val", "test"), ("TOY_README.txt",), "test_registry:load_toy",
                                "test_registry:write_toy")
    monkeypatch.setitem(registry.REGISTRY, "toy", toy)
    assert registry.names()[-1] == "toy"
    assert "toy" in build_parser().parse_args(["synth", "--dataset", "toy", "--out", "x/toy"]).dataset
    root = generate_all(tmp_path / "synthetic", {**MICRO, "toy": MICRO["cvact"]}, 0)["toy"]
    assert registry.recognise(root).name == "toy"
    config = load_config()
    config["datasets"]["toy"] = {"root": str(root)}
    config["prepare"]["sizes"]["toy"] = {"aerial_px": 16, "pano_size": [16, 32], "stage2_m_per_px": 4.0}
    config["prepare"]["val_fraction"] = 0.0
    check_roots(config)  # its marker is there
    assert load_index("toy", root, config).name == "toy"
    index = prepare_dataset("toy", config, tmp_path / "prepared" / "toy")
    assert len(index.queries) == MICRO["cvact"]["n_train"] + MICRO["cvact"]["n_val"] + MICRO["cvact"]["n_test"]
    assert (tmp_path / "prepared" / "toy" / "aerial_stage2.npy").is_file()
    (root / "TOY_README.txt").unlink()
    with pytest.raises(DataError, match="not a toy dataset") as err:
        check_roots(config)
    assert err.value.key == "datasets.toy.root"
