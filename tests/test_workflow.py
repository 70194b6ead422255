"""The workflow end to end: the smoke DAG from a clean copy (tables, figures, comparison), and dry runs
that plan only what a target needs."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cbev.config import REPO_ROOT, load_config

TABLES = [f"table{n}.{ext}" for n in range(1, 8) for ext in ("md", "tex")]


def _env() -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _clean_copy(dest: Path) -> Path:
    """The repository's files as a fresh clone would have them (no data, results or logs)."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO_ROOT,
                            capture_output=True, text=True, check=True).stdout.split("\n")
    for name in filter(None, listed):
        src = REPO_ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def _snakemake(args: list[str], cwd: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "snakemake", *args], cwd=cwd, env=_env(),
                          capture_output=True, text=True, **kw)


def _planned_jobs(target: str, cwd: Path = REPO_ROOT, extra=()) -> dict[str, int]:
    proc = _snakemake(["-n", "--forceall", "--nolock", target, *extra], cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    stats = re.search(r"Job stats:\n.*?\n-+\s+-+\n(.*?)\n\s*\n", proc.stdout + proc.stderr, re.S)
    assert stats, proc.stdout[-2000:]
    jobs = {}
    for line in stats.group(1).splitlines():
        name, count = line.split()
        jobs[name] = int(count)
    return jobs


@pytest.mark.slow
def test_smoke_dag_end_to_end(tmp_path):
    """`snakemake -j2 tables compare --workflow-profile workflow/profiles/ci` from a clean copy."""
    work = _clean_copy(tmp_path / "repo")
    proc = _snakemake(["-j2", "tables", "compare", "--workflow-profile", "workflow/profiles/ci"], work,
                      timeout=1200)
    assert proc.returncode == 0, (proc.stdout[-3000:] + proc.stderr[-3000:])
    for name in TABLES:
        text = (work / "tables" / name).read_text()
        assert "synthetic" in text or name.startswith("table5")  # our rows say what they measured
    compare = (work / "tables" / "compare.md").read_text()
    assert compare.startswith("**compare PASS")
    for figure in ("vigor_samples.png", "summary_bars.png", "reranking_examples.pdf", "pose_maps.png",
                   "bev_illustration.png", "dataset_maps.png", "training_curves.png"):
        assert (work / "figures" / figure).stat().st_size > 1000
    # CVACT's three aerial arrays are one array here (73 m aerials at the cross-dataset pixel size): Table 6's
    # metric-size chain uses the default's models; CVUSA's differ, and its chain trains (compare PASS above:
    # every Table 6 row is there and equal to the expected numbers).
    digests = {d: json.loads((work / "results" / "data" / "aerial_digests" / f"{d}.json").read_text())
               for d in ("cvact", "cvusa")}
    assert len(set(digests["cvact"].values())) == 1 and len(set(digests["cvusa"].values())) == 3
    models = work / "results" / "models"
    assert not list(models.glob("cvact-val/*/*/metric19")) and len(list(models.glob("cvusa-main/*/*/metric19"))) == 4
    # Changing a stage-2 setting reruns the stage-2 trainings and what follows, not the worlds, their
    # preparation or any stage-1 training (each job's params hold only the config it reads).
    overlay = work / "stage2_epochs.yaml"
    overlay.write_text("train:\n  stage2:\n    epochs: 3\n")
    plan = _snakemake(["-n", "tables", "--workflow-profile", "workflow/profiles/ci", "--configfile",
                       "config/smoke.yaml", str(overlay)], work, timeout=300)
    assert plan.returncode == 0, plan.stderr[-3000:]
    planned = plan.stdout + plan.stderr
    assert "stage=stage2" in planned
    for untouched in ("stage=stage1", "rule synthesize", "rule prepare", "localrule synthesize"):
        assert untouched not in planned, untouched
    # More seeds in another flavour (as config/synthetic_seeds.yaml adds them) train only the new seeds:
    # trainings do not read `flavour`, evaluations do (their rows carry it).
    seeds = work / "seeds.yaml"
    seeds.write_text("flavour: synthetic_seeds\nseeds: [0, 1]\n")
    plan = _snakemake(["-n", "tables", "--workflow-profile", "workflow/profiles/ci", "--configfile",
                       "config/smoke.yaml", str(seeds)], work, timeout=300)
    assert plan.returncode == 0, plan.stderr[-3000:]
    trained = re.findall(r"wildcards: train=\S+ orientation=\S+ stage=\S+ variant=\S+ seed=(\d+)",
                         (plan.stdout + plan.stderr).replace(",", ""))
    assert trained and set(trained) == {"1"}, trained
    assert "rule evaluate" in plan.stdout + plan.stderr


ODD_NAME = "run data (2021) $(touch PWNED)"


def test_paths_with_spaces_parentheses_and_command_substitution(tiny_datasets, tmp_path):
    """A data_dir and a dataset root with a space, parentheses and `$(...)` reach every job intact
    (each interpolated path is shell-quoted): a real prepare job and the sample figure run."""
    work = _clean_copy(tmp_path / "repo")
    root = tmp_path / f"VIGOR {ODD_NAME}"
    shutil.copytree(tiny_datasets / "vigor", root)
    data_dir = tmp_path / ODD_NAME
    overlay = tmp_path / "odd.yaml"
    overlay.write_text(f"data_dir: '{data_dir}'\ndatasets:\n  vigor: {{root: '{root}', labels: corrected}}\n")
    targets = [f"{data_dir}/prepared/vigor/references.csv", "figures/vigor_samples.png"]
    proc = _snakemake(["-j1", *targets, "--configfile", "config/smoke.yaml", str(overlay)], work, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (data_dir / "prepared" / "vigor" / "pano.npy").stat().st_size > 0
    assert (work / "figures" / "vigor_samples.png").stat().st_size > 1000
    assert not list(tmp_path.rglob("PWNED")), "a path's $(...) was executed by the shell"


def test_after_snakemake_is_killed_unlock_and_rerun_reproduce_the_outputs(tmp_path):
    """kill -9 of Snakemake itself (and its job) mid-run leaves its lock: the same command then refuses
    with a hint at --unlock; after `snakemake --unlock` it finishes with the bytes of an uninterrupted run."""
    target = ["data/prepared/cvusa/references.csv", "--configfile", "config/smoke.yaml"]
    clean = _clean_copy(tmp_path / "clean")
    assert _snakemake(["-j1", *target], clean, timeout=600).returncode == 0
    work = _clean_copy(tmp_path / "killed")
    proc = subprocess.Popen([sys.executable, "-m", "snakemake", "-j1", *target], cwd=work, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while not (work / "logs" / "synthesize_cvusa.log").exists():  # killed while its first job runs
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    refused = _snakemake(["-j1", *target], work, timeout=600)
    assert refused.returncode != 0 and "--unlock" in refused.stdout + refused.stderr
    assert _snakemake(["--unlock", *target], work, timeout=120).returncode == 0
    rerun = _snakemake(["-j1", *target], work, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    for name in ("queries.csv", "references.csv", "pano.npy", "aerial_stage1.npy"):
        path = Path("data/prepared/cvusa") / name
        assert (work / path).read_bytes() == (clean / path).read_bytes(), name


PRETRAIN_RULES = ("synthesize_pretrain_world", "prepare_pretrain_world", "pretrain")


@pytest.mark.parametrize("target, allowed, forbidden", [
    ("ablation_stride", {"synthesize", "prepare_dataset", "train", "evaluate", *PRETRAIN_RULES}, {"render_table"}),
    ("ablation_boundary", {"synthesize", "prepare_dataset", "train", "evaluate", *PRETRAIN_RULES},
     {"render_table"}),
    ("table5", {"synthesize", "prepare_dataset", "side_lengths", "render_table", "table5"}, {"train"}),
    ("prepare", {"synthesize", "prepare_dataset", "prepare"}, {"train", "evaluate"}),
    ("baselines", {"synthesize", "prepare_dataset", "aerial_digests", "train", *PRETRAIN_RULES}, {"evaluate"}),
    ("unseen_cities", {"synthesize", "prepare_dataset", "train", "evaluate_unseen_cities", *PRETRAIN_RULES},
     {"evaluate", "render_table"}),
])
def test_targets_plan_only_what_they_need(target, allowed, forbidden):
    jobs = _planned_jobs(target)
    assert set(jobs) - {"total", target} <= allowed, jobs
    assert not (set(jobs) & forbidden), jobs


def test_stride_ablation_trains_only_stage2_vigor_models():
    proc = _snakemake(["-n", "--forceall", "--nolock", "ablation_stride", "--quiet", "rules"], REPO_ROOT)
    assert proc.returncode == 0
    out = _snakemake(["-n", "--forceall", "--nolock", "ablation_stride"], REPO_ROOT).stdout
    trained = set(re.findall(r"results/models/([a-z]+-[a-z]+)/\w+/(stage\d)/(\w+)/seed\d+/model\.pt", out))
    stage2_variants = {v for _, s, v in trained if s == "stage2"}
    assert {t for t, _, _ in trained} <= {"vigor-same", "vigor-cross"}
    assert stage2_variants == {"stride8", "stride16"}  # the default stride 4 is not trained again
    assert _planned_jobs("ablation_stride")["prepare_dataset"] == 1  # only VIGOR


def test_seeds_flavour_runs_every_job_once_per_seed():
    one = _planned_jobs("tables")
    three = _planned_jobs("tables", extra=["--configfile", "config/synthetic_seeds.yaml"])
    assert three["train"] == 3 * one["train"] and three["evaluate"] == 3 * one["evaluate"]
    assert three["render_table"] == one["render_table"]  # one table each, mean ± std over the seeds
    assert one["baselines"] == three["baselines"] == 1 and one["claims"] == 1


def test_paper_evaluations_ask_for_the_memory_their_references_need(tiny_datasets, tmp_path):
    """With config/paper.yaml, VIGOR and CVACT-Test evaluations request 64 GB (F_A plus its spectra at the
    paper's sizes), CVUSA 16 GB; the synthetic flavour 16 GB."""
    roots = {"vigor": {"root": str(tiny_datasets / "vigor"), "labels": "corrected"},
             "cvusa": {"root": str(tiny_datasets / "cvusa")}, "cvact": {"root": str(tiny_datasets / "cvact")}}
    overlay = tmp_path / "roots.yaml"
    overlay.write_text(json.dumps({"datasets": roots, "data_dir": str(tmp_path / "work")}))

    def mem(target: str, *configs: str) -> int:
        proc = _snakemake(["-n", "--nolock", target, "--configfile", *configs], REPO_ROOT)
        assert proc.returncode == 0, proc.stderr[-2000:]
        jobs = (proc.stdout + proc.stderr).split("rule evaluate:")[1]
        return int(re.search(r"mem_mb=(\d+)", jobs).group(1))

    paper = ("config/paper.yaml", str(overlay))
    assert mem("results/eval/vigor-same/known/vigor-same/default/seed0.csv", *paper) == 64000
    assert mem("results/eval/cvact-test/known/cvact-val/default/seed0.csv", *paper) == 64000
    assert mem("results/eval/cvusa-main/known/cvusa-main/default/seed0.csv", *paper) == 16000
    assert mem("results/eval/vigor-same/known/vigor-same/default/seed0.csv", str(overlay)) == 16000


def test_slurm_profile_places_cpu_and_gpu_rules_and_counts_the_launchers_gpus(tiny_datasets, tmp_path):
    """A dry run of the paper config through workflow/profiles/slurm: preprocessing on the CPU partition,
    trainings on the GPU partition with one GPU per torchrun process, evaluations with one GPU."""
    roots = {"vigor": {"root": str(tiny_datasets / "vigor"), "labels": "corrected"},
             "cvusa": {"root": str(tiny_datasets / "cvusa")}, "cvact": {"root": str(tiny_datasets / "cvact")}}
    overlay = tmp_path / "cluster.yaml"
    overlay.write_text(json.dumps({"datasets": roots, "data_dir": str(tmp_path / "work"),
                                   "train": {"launcher": "torchrun --standalone --nproc_per_node 4"}}))
    proc = _snakemake(["-n", "--nolock", "table1", "--workflow-profile", "workflow/profiles/slurm",
                       "--configfile", "config/paper.yaml", str(overlay)], REPO_ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    jobs = re.findall(r"^rule (\w+):\n(.*?)(?=^rule |\Z)", proc.stdout + proc.stderr, re.S | re.M)
    resources = {}
    for rule, body in jobs:
        found = re.search(r"resources: (.*)", body)
        resources.setdefault(rule, []).append(found.group(1) if found else "")
    assert resources["train"] and all("slurm_partition=gpu" in r and "gpu=4" in r for r in resources["train"])
    assert all("slurm_partition=gpu" in r and "gpu=1" in r for r in resources["evaluate"])
    assert all("slurm_partition=cpu" in r and "gpu=" not in r for r in resources["prepare_dataset"])


def test_every_table_of_the_specs_has_its_target_rule_and_no_other():
    """`snakemake tableN` exists for each table spec (Snakemake targets are rule names, so these few rules
    are written out; the table numbers everywhere else come from the specs and the experiment grid)."""
    from cbev.experiments import EVALUATED_TABLES, table_evaluations
    from cbev.report.table_specs import TABLES

    text = (REPO_ROOT / "workflow" / "rules" / "report.smk").read_text()
    assert sorted(int(n) for n in re.findall(r"^rule table(\d+):", text, flags=re.M)) == sorted(TABLES)
    config = load_config()
    assert set(EVALUATED_TABLES) == set(TABLES) - {5}  # Table 5 is computed from the prepared data
    for number in EVALUATED_TABLES:
        assert len(table_evaluations(config, number)) > 0
    with pytest.raises(ValueError, match="table 5 has no evaluation jobs"):
        table_evaluations(config, 5)


def test_unseen_city_validation_refuses_a_pretraining_that_saw_those_cities():
    """The pretraining world's test-style cities validate cross-area models only while no training used them."""
    proc = _snakemake(["-n", "--nolock", "unseen_cities", "--config", "pretrain={'benchmark': 'same'}"], REPO_ROOT)
    assert proc.returncode != 0
    assert "pretrain.benchmark: cross" in proc.stdout + proc.stderr
    assert _planned_jobs("unseen_cities")["evaluate_unseen_cities"] == 2  # known and unknown orientation


def _planned_blocks(target: str) -> list[dict[str, str]]:
    """The dry run's job blocks as {field: value} (rule, input, output, priority, ...)."""
    out = _snakemake(["-n", "--forceall", "--nolock", target], REPO_ROOT).stdout
    blocks = []
    for chunk in re.split(r"\n(?=(?:local)?(?:rule|checkpoint) \w+:)", out):
        head = re.match(r"(?:local)?(?:rule|checkpoint) (\w+):", chunk)
        if head:
            fields = dict(re.findall(r"^\s+(\w+): (.*)$", chunk, re.M))
            blocks.append({"rule": head.group(1), **fields})
    return blocks


def test_trainings_heading_the_longest_chains_come_first():
    """Each training's priority is the epoch count of the longest chain of trainings in the planned DAG that
    starts with it; world generation, preparation and pretraining come before any training."""
    from cbev.config import stage_epochs

    config = load_config()
    blocks = _planned_blocks("tables")
    trains = {}
    for b in blocks:
        if b["rule"] == "train":
            model = next(p for p in b["output"].split(", ") if p.endswith("model.pt"))
            trains[model] = b
    assert len(trains) > 20

    def longest(model: str) -> int:
        train, orientation, stage = re.search(r"models/([\w-]+)/(\w+)/(stage\d)/", model).groups()
        from_known = orientation == "unknown" and config["train"]["init_unknown_from_known"]
        dataset, benchmark = train.split("-", 1)
        own = stage_epochs(config["train"][stage], dataset, from_known, benchmark)
        after = [m for m, other in trains.items() if model in other["input"].split(", ")]
        return own + max((longest(m) for m in after), default=0)

    for model, b in trains.items():
        assert int(b.get("priority", 0)) == longest(model), model
    top = max(trains, key=lambda m: int(trains[m]["priority"]))
    assert "/cvusa-main/known/stage1/" in top  # its 44 stage-1 epochs lead the longest chain
    ahead = [int(b.get("priority", 0)) for b in blocks
             if b["rule"] in ("synthesize", "prepare_dataset", "synthesize_pretrain_world", "prepare_pretrain_world",
                              "pretrain")]
    # 3 worlds, 3 preparations, the pretraining world and its preparation, and the two pretraining models
    # (stage 2; stage 1 for VIGOR's baseline, pretrain.stages)
    assert len(ahead) == 10 and min(ahead) > max(int(b["priority"]) for b in trains.values())
