"""Configuration: YAML files merged in order, validated against the workflow's JSON schema."""
from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path
from typing import Any, Iterable

import yaml

from cbev.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parents[1]


def checkout_path(relative: str) -> Path:
    """A file of the repository (config, schema, published numbers): in the package's own checkout (an
    editable install), else in the working directory (an installed package run from a checkout, as the
    workflow runs it); the package's own path when neither has it, for the error to name."""
    own = REPO_ROOT / relative
    if own.exists():
        return own
    here = Path.cwd() / relative
    return here if here.exists() else own


SCHEMA_PATH = checkout_path("workflow/schemas/config.schema.yaml")
DEFAULT_CONFIG = checkout_path("config/config.yaml")
# Table 6 (cross-dataset): the datasets whose metric-size chain (baseline*, C-BEV*) trains on aerial_cross.
METRIC_SIZE_DATASETS = ("cvusa", "cvact")


def deep_merge(base: dict, overlay: dict) -> dict:
    """Return `base` updated recursively by `overlay` (the way Snakemake merges config files)."""
    out = copy.deepcopy(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def read_yaml(path: str | Path) -> dict:
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as handle:
            data = yaml.safe_load(handle)
    except FileNotFoundError:
        raise ConfigError("config file not found", path=path) from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise ConfigError(f"not valid YAML ({exc.__class__.__name__})", path=path,
                          line=None if line is None else line + 1) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError("top level must be a mapping", path=path)
    return data


def load_schema() -> dict:
    """The config schema (workflow/schemas/config.schema.yaml) as a dict."""
    with open(SCHEMA_PATH, encoding="utf-8") as handle:
        return yaml.safe_load(handle)


def validate(config: dict, source: str = "config", consistency: bool = True) -> dict:
    """Validate against the schema and the cross-key rules; raise ConfigError naming the key."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(load_schema())
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if errors:
        err, message = _explained(errors[0])
        key = ".".join(str(p) for p in err.absolute_path) or "<top level>"
        if err.validator == "additionalProperties":
            message = f"unknown key: {message}"
        raise ConfigError(message, path=source, key=key)
    if consistency:
        check_consistency(config, source)
    return config


def _explained(err):
    """(error, message) of a schema error. A oneOf / anyOf error ("is not valid under any of the given
    schemas") is replaced by the failure within the alternative of the value's own type, so that the
    message says what is wrong (and the key may name the item); where no alternative has its type, the
    message names the types allowed."""
    if err.validator not in ("oneOf", "anyOf") or not err.context:
        return err, err.message
    own_type = [e for e in err.context if not (e.validator == "type" and not e.relative_path)]
    if own_type:
        return _explained(min(own_type, key=lambda e: [str(p) for p in e.relative_path]))
    types = [repr(e.validator_value) for e in err.context]
    return err, f"{err.instance!r} is not of type {' or '.join(dict.fromkeys(types))}"


def check_consistency(config: dict, source: str = "config") -> None:
    """Rules a JSON schema cannot express (sizes that must agree with each other)."""
    for name, sizes in config["prepare"]["sizes"].items():
        if name == "vigor" and sizes["pano_size"][1] != 2 * sizes["pano_size"][0]:
            raise ConfigError("VIGOR panoramas are 2:1 (width = 2 x height)", path=source,
                              key=f"prepare.sizes.{name}.pano_size")
    if "temperature" not in config["train"]["stage1"]:
        raise ConfigError("stage 1 needs its temperature", path=source, key="train.stage1.temperature")
    if "temperature" in config["train"]["stage2"]:
        raise ConfigError("stage 2's temperature is model.stage2.temperature", path=source,
                          key="train.stage2.temperature")
    s2 = config["model"]["stage2"]
    if s2.get("pano_max_stride", 32) < s2["pano_stride"]:
        raise ConfigError(f"the deepest stage fused into F_P (stride {s2['pano_max_stride']}) is below F_P's "
                          f"stride {s2['pano_stride']}", path=source, key="model.stage2.pano_max_stride")
    pre = config["pretrain"]
    if pre["enabled"]:
        if config["model"]["backbone"]["pretrained"]:
            raise ConfigError("pretrain.enabled and model.backbone.pretrained both set the initial weights",
                              path=source, key="pretrain.enabled")
        if pre["seed"] == config["synthetic"]["seed"]:
            raise ConfigError("the pretraining world must differ from the benchmark world (seeds are equal)",
                              path=source, key="pretrain.seed")
        for stage in ("stage1", "stage2"):
            unknown = set(pre[stage]) - set(config["train"][stage])
            if unknown:
                raise ConfigError(f"not a train.{stage} key: {sorted(unknown)[0]}", path=source,
                                  key=f"pretrain.{stage}")
    if config["model"].get("stage1_dims") is not None and config["model"]["backbone"]["pretrained"]:
        raise ConfigError("pretrained weights come with their own widths: model.stage1_dims needs "
                          "model.backbone.pretrained false", path=source, key="model.stage1_dims")
    s2 = config["model"]["stage2"]
    if str(s2["stride"]) not in s2["channels"]:
        raise ConfigError(f"stride {s2['stride']} has no channel count", path=source,
                          key="model.stage2.channels")
    for name, sizes in config["prepare"]["sizes"].items():
        # Stage 2 sees the stage-2 aerials and, in Table 6's metric-size chain, aerial_cross (aerial_px).
        sides = {stage2_aerial_px(sizes): "stage-2 aerial"}
        if name in METRIC_SIZE_DATASETS:
            sides.setdefault(int(sizes["aerial_px"]), "Table 6's aerial_cross")
        l_b, n_t = s2["l_B"][name], s2["n_t"][name]
        for px, what in sides.items():
            l_a = px // s2["stride"]
            if l_b > l_a:
                raise ConfigError(f"l_B = {l_b} exceeds l_A = {l_a} ({what} {px} px / stride {s2['stride']})",
                                  path=source, key=f"model.stage2.l_B.{name}")
            if n_t > l_a - l_b + 1:
                raise ConfigError(f"n_t = {n_t} > l_A - l_B + 1 = {l_a - l_b + 1} (l_A = {l_a}, l_B = {l_b}), "
                                  f"{what} {px} px", path=source, key=f"model.stage2.n_t.{name}")


def load_config(paths: Iterable[str | Path] = (), overrides: dict | None = None,
                with_default: bool = True, consistency: bool = True) -> dict:
    """Merge the default config, the given YAML files and `overrides`; validate the result.

    `consistency=False` skips the checks across sections: the workflow passes each job only the
    sections it reads (on top of the defaults), having checked the whole config when it was parsed.
    """
    if with_default and not DEFAULT_CONFIG.exists():
        raise ConfigError("default config not found: run from a checkout of the repository (an installed package "
                          "reads config/, workflow/schemas/ and results/published.csv from the working directory)",
                          path=DEFAULT_CONFIG)
    paths = list(paths)
    config: dict[str, Any] = read_yaml(DEFAULT_CONFIG) if with_default else {}
    for path in paths:
        config = deep_merge(config, read_yaml(path))
    if overrides:
        config = deep_merge(config, overrides)
    return validate(config, source=config_source(paths, bool(overrides), with_default), consistency=consistency)


def config_source(paths: Iterable[str | Path] = (), overrides: bool = False, with_default: bool = True) -> str:
    """How errors name a merged config: its files in order ('config.yaml + my.yaml'), then 'overrides'."""
    names = ([DEFAULT_CONFIG.name] if with_default else []) + [Path(p).name for p in paths]
    return " + ".join(names + (["overrides"] if overrides else [])) or "config"


def config_hash(section: Any) -> str:
    """Short stable hash of a (part of a) config, recorded in every result row."""
    blob = json.dumps(section, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def per_dataset(value: Any, dataset: str, default: Any, benchmark: str | None = None) -> Any:
    """A value set once for all datasets, or a map with one per dataset (`default` for a prepared folder
    named after none of them); a map's `<dataset>-<benchmark>` key (`vigor-cross`) overrides its dataset's."""
    if not isinstance(value, dict):
        return value
    if benchmark is not None and f"{dataset}-{benchmark}" in value:
        return value[f"{dataset}-{benchmark}"]
    return value.get(dataset, default)


def pretrained_stages(pretrain: dict, dataset: str, benchmark: str | None = None) -> list[str]:
    """The stages whose trainings on `dataset` (and `benchmark`) start from a pretraining model
    (`pretrain.stages`, see `per_dataset`); none where pretraining is off."""
    if not pretrain["enabled"]:
        return []
    return list(per_dataset(pretrain["stages"], dataset, [], benchmark))


def stage2_aerial_px(sizes: dict) -> int:
    """Side of a dataset's stage-2 aerials in pixels (`prepare.sizes.<dataset>`): `stage2_aerial_px`, else
    `aerial_px` (stage 1's, and Table 6's metric-size array's)."""
    return int(sizes.get("stage2_aerial_px") or sizes["aerial_px"])


def stage_epochs(stage_cfg: dict, dataset: str, from_known: bool = False, benchmark: str | None = None) -> int:
    """`train.stageN.epochs` for `dataset` (a folder named after no dataset gets the largest count);
    `unknown_epochs` instead, where set, for an unknown-orientation training that starts from its
    known-orientation twin (`from_known`)."""
    value = stage_cfg["epochs"]
    if from_known and stage_cfg.get("unknown_epochs") is not None:
        value = stage_cfg["unknown_epochs"]
    return int(per_dataset(value, dataset, max(value.values()) if isinstance(value, dict) else value, benchmark))


def prior_temperature(config: dict, stage1_model: str | Path | None = None) -> float:
    """Temperature of the stage-1 log prior, by `eval.prior_temperature`: a number; null, the temperature
    stage 1 was trained at; "validation", the one fitted on the validation queries when stage 1 finished
    (stored in its model.pt; the training temperature where it has none, e.g. no validation queries)."""
    value = config["eval"].get("prior_temperature")
    trained = float(config["train"]["stage1"]["temperature"])
    if value is None:
        return trained
    if value == "validation":
        if stage1_model is None:
            raise ConfigError("eval.prior_temperature 'validation' needs the stage-1 model",
                              key="eval.prior_temperature")
        import torch

        fitted = torch.load(stage1_model, map_location="cpu", weights_only=True).get("prior_temperature")
        return trained if fitted is None else float(fitted)
    return float(value)


def pose_temperature(config: dict) -> float:
    """Temperature of the softmax over the pose hypotheses whose weighted mean is the pose
    (`eval.pose_temperature`): a number, or null for the one stage 2 trains at (the paper's readout)."""
    value = config.get("eval", {}).get("pose_temperature")
    return float(config["model"]["stage2"]["temperature"] if value is None else value)
