# Config validation and the helpers the rule files share.
import json

from snakemake.utils import validate

from cbev.config import check_consistency, SCHEMA_PATH
from cbev.data.layout import check_roots


validate(config, schema=str(SCHEMA_PATH))
check_consistency(config, source="config")
check_roots(config)  # a dataset layout error surfaces in a dry run, before any job

DATA = config["data_dir"]
PREPARED = f"{DATA}/prepared"
DATASETS = ["vigor", "cvusa", "cvact"]
ENV = "../envs/cbev.yaml"


def cfg_json(*keys):
    """The config sections a job reads, as JSON; a change elsewhere does not rerun the job."""
    return json.dumps({k: config[k] for k in keys}, sort_keys=True, separators=(",", ":"))


def synthetic_folder(name):
    """The generated dataset folder when the dataset's root is null, else nothing to build."""
    if config["datasets"][name]["root"] is None:
        return [f"{DATA}/synthetic/{name}"]
    return []


def synthetic_source(wildcards):
    return synthetic_folder(wildcards.dataset)


def dataset_root(name):
    root = config["datasets"][name]["root"]
    return root if root is not None else f"{DATA}/synthetic/{name}"


def prepared(name, filename):
    return f"{PREPARED}/{name}/{filename}"
