"""config/README.md: every configuration key documented, rendered from the schema, and current."""
import copy

import pytest

from cbev.config import REPO_ROOT, load_config, load_schema
from cbev.report.config_doc import render_config_doc, schema_keys


def _leaves(node, path=""):
    if isinstance(node, dict) and node:
        for key, value in node.items():
            yield from _leaves(value, f"{path}.{key}" if path else str(key))
    else:
        yield path


def test_the_committed_reference_is_the_rendered_one():
    text = render_config_doc(load_schema(), load_config(), load_config([REPO_ROOT / "config" / "paper.yaml"]))
    committed = (REPO_ROOT / "config" / "README.md").read_text(encoding="utf-8")
    assert committed == text, "config/README.md is stale: python -m cbev config-doc --out config/README.md"


@pytest.mark.parametrize("overlay", sorted(p.name for p in (REPO_ROOT / "config").glob("*.yaml")))
def test_every_key_of_every_shipped_config_has_a_row(overlay):
    rows = {path for path, _ in schema_keys(load_schema())}
    config = load_config([REPO_ROOT / "config" / overlay])
    for leaf in _leaves(config):
        parts = leaf.split(".")
        assert any(".".join(parts[:i]) in rows for i in range(1, len(parts) + 1)), leaf


def test_a_key_without_a_description_is_an_error_naming_it():
    schema = copy.deepcopy(load_schema())
    schema["properties"]["eval"]["properties"]["rerank_chunk"].pop("description")
    with pytest.raises(ValueError, match="'eval.rerank_chunk'"):
        list(schema_keys(schema))
    text = render_config_doc(load_schema(), {"eval": {"k": 7}}, {"eval": {"k": 100}})
    assert "| `eval.k` | `7` | `100` |" in text
    assert "| `eval.ks` |  |  |" in text  # no value in either config, no schema default
