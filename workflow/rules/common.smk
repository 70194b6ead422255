# Config validation and the helpers the rule files share.
import json
import re
import shlex

from snakemake.utils import validate

from pathlib import Path

from cbev.config import check_consistency, config_source, deep_merge, pretrained_stages, SCHEMA_PATH
from cbev.data.layout import check_roots
from cbev.data.prepare import AERIAL_ARRAYS, ARRAY_NAMES
from cbev.data.registry import names as dataset_names
from cbev.data.synthetic import check_vigor_options
from cbev.report.compare import spread_reference
from cbev.models.weights import weights_file
from cbev.report.table_specs import TABLES
from cbev.experiments import (
    EVALUATED_TABLES,
    ORIENTATIONS,
    aerial_arrays,
    chain_epochs,
    evaluation_jobs,
    pose_only,
    split_setting,
    table_evaluations,
    training_jobs,
    variant_overlay,
)

validate(config, schema=str(SCHEMA_PATH))
# Errors name the config files in merge order: the Snakefile's configfile, then the --configfile ones.
_OVERLAYS = list(workflow.overwrite_configfiles or [])
CONFIG_SOURCE = config_source([f for f in workflow.configfiles if f not in _OVERLAYS] + _OVERLAYS, with_default=False)
check_consistency(config, source=CONFIG_SOURCE)
check_roots(config)  # a dataset layout error surfaces in a dry run, before any job
check_vigor_options(config["synthetic"]["vigor"], source=CONFIG_SOURCE)  # so does a bad synthetic world option

DATA = config["data_dir"]
PREPARED = f"{DATA}/prepared"
DATASETS = list(dataset_names())  # cbev/data/registry.py
ENV = "../envs/cbev.yaml"


def cfg_json(*keys):
    """The config sections a job reads, as JSON; a change elsewhere does not rerun the job."""
    return json.dumps({k: config[k] for k in keys}, sort_keys=True, separators=(",", ":"))


def synthetic_folder(name):
    """The generated dataset folder when the dataset's root is null, else nothing to build."""
    if config["datasets"][name]["root"] is None:
        return [f"{DATA}/synthetic/{name}"]
    return []


def prepare_threads(wildcards):
    """A synthetic dataset prepares in seconds on one thread. More would make it wait until that many
    cores are free at once, while the trainings of the datasets already prepared take them one by one
    (an earlier run prepared CVUSA 12 minutes late). A real dataset takes every core."""
    return 1 if synthetic_folder(wildcards.dataset) else max(1, workflow.cores or 1)


def synthetic_source(wildcards):
    return synthetic_folder(wildcards.dataset)


def dataset_root(name):
    root = config["datasets"][name]["root"]
    return root if root is not None else f"{DATA}/synthetic/{name}"


def prepared(name, filename, base=PREPARED):
    return f"{base}/{name}/{filename}"


def prepared_inputs(name, base=PREPARED):
    """The files `prepare` writes for dataset `name` under `base` (the benchmarks' or the pretraining world's)."""
    return [prepared(name, "queries.csv", base), prepared(name, "references.csv", base)] + [
        prepared(name, f"{a}.npy", base) for a in ARRAY_NAMES
    ]


SEEDS = [int(s) for s in config["seeds"]]


def model_path(train, orientation, stage, variant, seed=None):
    """Stage-1 models exist only as default and metric19; other variants share the default's, and so does
    metric19 where it would train on the default's very arrays. Figures (seed None) use the first seed's models."""
    if stage == "stage1" and variant != "metric19":
        variant = "default"
    if variant == "metric19" and metric_chain_is_default(train):
        variant = "default"
    seed = SEEDS[0] if seed is None else seed
    return f"results/models/{train}/{orientation}/{stage}/{variant}/seed{seed}/model.pt"


def metric_chain_is_default(train):
    """Whether Table 6's metric-size chain (both stages on aerial_cross) of a training setting would train on
    the default chain's bytes: its dataset's three aerial arrays are identical (checkpoint aerial_digests).
    Then its models are the default's, and nothing trains twice."""
    dataset = split_setting(train)[0]
    digests = json.loads(Path(checkpoints.aerial_digests.get(dataset=dataset).output[0]).read_text())
    return len({digests[a] for a in AERIAL_ARRAYS}) == 1


# Scheduling: world generation, preparation and pretraining first (every training waits for them), then
# the trainings that head the longest chains of trainings (a longest-path-first list schedule).
AHEAD_OF_TRAINING = 1000


def train_priority(wildcards):
    return chain_epochs(config, wildcards.train, wildcards.orientation, wildcards.stage, wildcards.variant)


def mining_model(wildcards):
    """Stage 2 mines its hard negatives with the matching stage-1 model."""
    if wildcards.stage != "stage2":
        return []
    return model_path(wildcards.train, wildcards.orientation, "stage1", wildcards.variant, wildcards.seed)


def init_model(wildcards):
    """Unknown-orientation trainings start from their known-orientation twin when the config says so."""
    if wildcards.orientation != "unknown" or not config["train"]["init_unknown_from_known"]:
        return []
    return model_path(wildcards.train, "known", wildcards.stage, wildcards.variant, wildcards.seed)


PRETRAIN = f"{DATA}/pretrain"  # the pretraining world (synthetic stand-in for ImageNet weights) and its arrays


def _job_json(merged, keys, stage=None):
    """The sections of `merged` a job reads, as JSON. A stage-1 training's `train` leaves out stage 2's
    settings, so that changing stage 2 reruns no stage-1 training (nor the world generation)."""
    out = {k: merged[k] for k in keys}
    if stage == "stage1" and "train" in out:
        out["train"] = {k: v for k, v in out["train"].items() if k != "stage2"}
    return json.dumps(out, sort_keys=True, separators=(",", ":"))


def pretrain_config_json(stage, keys=None):
    """A pretraining job's config: the run's, with the pretraining world and pretrain.<stage>'s epochs
    (only `keys` of it: the world's generation and preparation read a few sections)."""
    pre = config["pretrain"]
    merged = deep_merge(
        config,
        {
            "seed": pre["seed"],
            "train": {stage: pre[stage]},
            "datasets": {"vigor": {"root": f"{PRETRAIN}/synthetic/vigor"}},
            "synthetic": {"seed": pre["seed"], "vigor": pre.get("vigor", {})},
        },
    )
    keys = keys or (
        "seed",
        "device",
        "data_dir",
        "datasets",
        "synthetic",
        "protocol",
        "model",
        "train",
        "eval",
        "prepare",
    )
    return _job_json(merged, keys, stage)


def launcher_gpus():
    """GPUs a training job uses: one per process that train.launcher starts (torchrun's --nproc_per_node)."""
    found = re.search(r"--nproc[_-]per[_-]node[= ](\d+)", config["train"]["launcher"])
    return int(found.group(1)) if found else 1


def backbone_weights(wildcards):
    """The local pretrained-weights file the trainings load, when model.backbone.weights_dir is set."""
    path = weights_file(config["model"]["backbone"])
    return [] if path is None else str(path)


def pretrained_model(wildcards):
    """Trainings that start neither from a twin nor from timm's weights start from the pretraining model."""
    stages = pretrained_stages(config["pretrain"], *split_setting(wildcards.train))
    if wildcards.stage not in stages or init_model(wildcards):
        return []
    return f"results/pretrain/{wildcards.stage}/model.pt"


def eval_mem_mb(wildcards):
    """Host memory of an evaluation job. At the paper's sizes its peak is the references' F_A plus their
    matching spectra (about 27 + 26 GB for VIGOR same-area's 90,618 aerials and CVACT-Test's 92,802, half
    that cross-area, 3 GB for CVUSA and CVACT-Val), plus F_B and the embeddings: see the README."""
    if config["flavour"] != "paper":
        return 16000
    return 64000 if wildcards.test.startswith("vigor") or wildcards.test == "cvact-test" else 16000


def stage2_model(wildcards):
    job = EVALS[
        (EVALS.train == wildcards.train)
        & (EVALS.test == wildcards.test)
        & (EVALS.orientation == wildcards.orientation)
        & (EVALS.variant == wildcards.variant)
    ]
    if len(job) and not job.stage2.any():
        return []
    return model_path(wildcards.train, wildcards.orientation, "stage2", wildcards.variant, wildcards.seed)


def variant_config_json(variant, stage, seed, evaluation=False):
    """The sections training and evaluation read, with the variant's overlay and the run's seed. Only an
    evaluation reads `flavour` (its result rows carry it): the seeds flavour reuses the default's trainings."""
    merged = deep_merge(config, variant_overlay(config, variant, stage))
    merged["seed"] = int(seed)
    keys = ("seed", "device", "datasets", "protocol", "model", "train", "eval", "prepare")
    return _job_json(merged, ("flavour",) + keys if evaluation else keys, stage)


def result_labels(train, test):
    """Dataset and split labels of the result rows ('cvusa->cvact' for cross-dataset jobs)."""
    tr, te = split_setting(train), split_setting(test)
    dataset = te[0] if tr[0] == te[0] else f"{tr[0]}->{te[0]}"
    return f"--label-dataset {shlex.quote(dataset)} --label-split {te[1]}"


def eval_csvs(job):
    """One result CSV per seed of an evaluation job."""
    return [f"results/eval/{job.test}/{job.orientation}/{job.train}/{job.variant}/seed{s}.csv" for s in SEEDS]


def table_eval_csvs(number):
    return [p for job in table_evaluations(config, number).itertuples() for p in eval_csvs(job)]


TRAINS = training_jobs(config)
EVALS = evaluation_jobs(config)


def training_logs(wildcards):
    """log.csv of every training of the grid, once each (a metric19 chain that is the default's is not drawn twice)."""
    paths = [
        str(Path(model_path(job.train, job.orientation, job.stage, job.variant, seed)).with_name("log.csv"))
        for job in TRAINS.itertuples()
        for seed in SEEDS
    ]
    return list(dict.fromkeys(paths))


def stage1_logs(wildcards):
    """log.csv of every stage-1 training of the grid (the baselines), once each."""
    return [p for p in training_logs(wildcards) if "/stage1/" in p]


def has_reference():
    """Whether `compare` has something to compare against for this flavour."""
    return config["flavour"] == "paper" or Path(f"tests/expected/{config['flavour']}.csv").exists()


def unseen_city_inputs(wildcards):
    """The pretraining world's prepared arrays, as a validation set of cities no training saw: its
    Chicago- and San Francisco-style cities (the `cross` test split), where the pretraining trains on its
    two other cities only. Refused where that does not hold."""
    if config["datasets"]["vigor"]["root"] is not None:
        raise ValueError("unseen_cities validates the synthetic VIGOR models; datasets.vigor.root is a real dataset")
    pre = config["pretrain"]
    if pre["enabled"] and pre["benchmark"] != "cross":
        raise ValueError(
            f"unseen_cities needs pretrain.benchmark: cross (it is {pre['benchmark']!r}: the pretraining "
            "then trains on the cities this validation would measure)"
        )
    return prepared_inputs("vigor", f"{PRETRAIN}/prepared")
