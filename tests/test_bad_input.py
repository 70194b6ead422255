"""Bad input through the command line: exit status 2, one line naming the file and the line or key,
and no output written.

Every dataset case damages a copy of a tiny synthetic tree (real VIGOR / CVUSA / CVACT formats) and
runs `python -m cbev prepare` on it as the workflow does; every config case runs
`python -m cbev check-config` or a Snakemake dry run. Each damage function returns where the error
must point ("<file>:<line>" or "<file> [<key>]", or just "<file>" for a broken image) and the
words that say what is wrong.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest
import scipy.io
from PIL import Image

from cbev.data.vigor import CITIES

REPO_ROOT = Path(__file__).resolve().parents[1]
DATASETS = ("vigor", "cvusa", "cvact")

Damage = Callable[[Path, dict], tuple[str, str]]


# ---------------------------------------------------------------- damage helpers

def _label(data: Path, city: str, stem: str = "pano_label_balanced") -> Path:
    return data / "vigor" / "splits__corrected" / city / f"{stem}__corrected.txt"


def _edit_line(path: Path, line: int, edit: Callable[[str], str]) -> None:
    lines = path.read_text(encoding="utf-8").splitlines()
    lines[line - 1] = edit(lines[line - 1])
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _nth(data: Path, pattern: str, n: int = 0) -> Path:
    files = sorted(data.glob(pattern))
    assert len(files) > n, f"the tiny tree has no {pattern} number {n}"
    return files[n]


def _vigor_pano(data: Path, city: str = "NewYork") -> Path:
    return _nth(data, f"vigor/{city}/panorama/*.jpg")


def _vigor_aerial(data: Path, city: str = "Seattle") -> Path:
    # Seattle comes last in the references: never "the dataset's first" aerial sizes are compared to.
    return _nth(data, f"vigor/{city}/satellite/*.png", 4)


def _loadmat(path: Path) -> dict:
    return {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}


# ---------------------------------------------------------------- dataset cases

def missing_root(name: str) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        shutil.rmtree(data / name)
        return f"{data / name} [datasets.{name}.root]", "dataset root does not exist or is not a folder"
    return damage


def null_root_without_world(data: Path, roots: dict) -> tuple[str, str]:
    # root null selects data_dir/synthetic/vigor, which nothing has generated
    roots["vigor"] = None
    return f"{data.parent / 'work' / 'synthetic' / 'vigor'} [datasets.vigor.root]", "does not exist"


def missing_vigor_panorama(data: Path, roots: dict) -> tuple[str, str]:
    path = _vigor_pano(data)
    path.unlink()
    return str(path), "panorama image not found (listed in the vigor labels)"


def missing_vigor_aerial(data: Path, roots: dict) -> tuple[str, str]:
    path = _vigor_aerial(data)
    path.unlink()
    return str(path), "aerial image not found (listed in the vigor labels)"


def missing_cvusa_aerial(data: Path, roots: dict) -> tuple[str, str]:
    path = data / "cvusa" / "bingmap" / "19" / "0000003.jpg"
    path.unlink()
    return str(path), "aerial image not found (listed in the cvusa labels)"


def truncated(kind: str) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        path = _vigor_pano(data) if kind == "panorama" else _vigor_aerial(data)
        raw = path.read_bytes()
        path.write_bytes(raw[: len(raw) // 2])
        return str(path), f"cannot decode {kind} image"
    return damage


def resized_aerial(size: tuple[int, int]) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        path = _vigor_aerial(data)
        Image.open(path).resize(size).save(path)
        if size[0] != size[1]:
            return str(path), f"aerial image is {size[0]} x {size[1]} px, expected a square"
        return str(path), f"aerial image is {size[0]} x {size[1]} px, but the dataset's first one is 32 x 32 px"
    return damage


def resized_panorama(data: Path, roots: dict) -> tuple[str, str]:
    path = _vigor_pano(data)
    Image.open(path).resize((24, 12)).save(path, quality=95)  # still 2:1, but not the dataset's size
    return str(path), "panorama image is 24 x 12 px, but the dataset's first one is 32 x 16 px"


def grayscale(kind: str) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        path = _vigor_pano(data) if kind == "panorama" else _vigor_aerial(data)
        Image.open(path).convert("L").save(path)
        return str(path), f"{kind} image has mode L, expected RGB"
    return damage


def token_count(n: int, city: str, stem: str, line: int) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        path = _label(data, city, stem)
        _edit_line(path, line, lambda s: " ".join((s.split() + ["1.0"])[:n]))
        return f"{path}:{line}", f"expected 13 space-separated tokens (panorama, then 4 x aerial d0 d1), got {n}"
    return damage


def bad_latitude(data: Path, roots: dict) -> tuple[str, str]:
    path = _label(data, "NewYork")

    def edit(text: str) -> str:
        tokens = text.split()
        panoid, _, lon, suffix = tokens[0].split(",")
        return " ".join([f"{panoid},40.7x48,{lon},{suffix}"] + tokens[1:])

    _edit_line(path, 2, edit)
    return f"{path}:2", "panorama latitude '40.7x48' is not a finite number"


def aerial_not_listed(data: Path, roots: dict) -> tuple[str, str]:
    label = _label(data, "NewYork")
    lines = label.read_text(encoding="utf-8").splitlines()
    name = lines[1].split()[4]  # line 2's first semi-positive
    listing = data / "vigor" / "splits__corrected" / "NewYork" / "satellite_list.txt"
    listing.write_text("".join(f"{n}\n" for n in listing.read_text().split() if n != name))
    first = next(i for i, text in enumerate(lines, start=1) if name in text.split())
    return f"{label}:{first}", f"aerial {name} is not in {listing}"


def cvusa_two_columns(data: Path, roots: dict) -> tuple[str, str]:
    path = data / "cvusa" / "splits" / "train-19zl.csv"
    _edit_line(path, 2, lambda s: ",".join(s.split(",")[:2]))
    return f"{path}:2", "expected 3 comma-separated columns (aerial, panorama, annotation), got 2"


def cvusa_path_leaving_the_root(data: Path, roots: dict) -> tuple[str, str]:
    path = data / "cvusa" / "splits" / "train-19zl.csv"
    _edit_line(path, 2, lambda s: s.replace("streetview/panos/", "../../streetview/panos/", 1))
    return f"{path}:2", "leaves the dataset root (absolute or '..')"


def vigor_pano_id_with_a_folder(data: Path, roots: dict) -> tuple[str, str]:
    path = _label(data, "NewYork")
    _edit_line(path, 2, lambda s: "../" + s)
    return f"{path}:2", "is not '<panoid>,<lat>,<lon>,.jpg'"


def cvact_mat(content: bytes) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        path = data / "cvact" / "ACT_data.mat"
        path.write_bytes(content)
        return str(path), "cannot read MATLAB file"
    return damage


def cvact_id_with_a_folder(data: Path, roots: dict) -> tuple[str, str]:
    path = data / "cvact" / "ACT_data.mat"
    mat = _loadmat(path)
    ids = mat["panoIds"].astype(object)
    ids.flat[1] = "../" + str(ids.flat[1]).strip()
    mat["panoIds"] = ids
    scipy.io.savemat(path, mat)
    return f"{path} [panoIds]", "panoIds entry 2"


def cvact_without_val_set_all(data: Path, roots: dict) -> tuple[str, str]:
    path = data / "cvact" / "ACT_data.mat"
    mat = _loadmat(path)
    del mat["valSetAll"]
    scipy.io.savemat(path, mat)
    return f"{path} [valSetAll]", "missing key 'valSetAll'"


def cvact_index_out_of_range(value: int) -> Damage:
    def damage(data: Path, roots: dict) -> tuple[str, str]:
        path = data / "cvact" / "ACT_data.mat"
        mat = _loadmat(path)
        n = len(mat["panoIds"])
        mat["valSet"]["valInd"][0, 0][1, 0] = value  # the second validation index
        scipy.io.savemat(path, mat)
        return f"{path} [valSet.valInd]", f"index {value} (entry 2) outside 1..{n} of panoIds"
    return damage


# Empty splits. VIGOR: a benchmark's split is the union over its cities, so 'same' has an empty
# test split when every city's same-area test file is empty (one empty city is legal). CVUSA: an
# empty val-19zl.csv. CVACT: no test images at all (ids without files are skipped, so a missing
# ANU_data_test folder leaves the 'test' benchmark without test queries).
def vigor_empty_same_area_test(data: Path, roots: dict) -> tuple[str, str]:
    for city in CITIES:
        _label(data, city, "same_area_balanced_test").write_text("")
    return str(data / "vigor"), "benchmark 'same' has an empty test split"


def cvusa_empty_test(data: Path, roots: dict) -> tuple[str, str]:
    (data / "cvusa" / "splits" / "val-19zl.csv").write_text("")
    return str(data / "cvusa"), "benchmark 'main' has an empty test split"


def cvact_without_test_images(data: Path, roots: dict) -> tuple[str, str]:
    shutil.rmtree(data / "cvact" / "ANU_data_test")
    return str(data / "cvact"), "benchmark 'test' has an empty test split"


@dataclass(frozen=True)
class Case:
    id: str
    dataset: str
    damage: Damage
    threads: int = 1


CASES = [
    *(Case(f"missing-root-{name}", name, missing_root(name)) for name in DATASETS),
    Case("null-root-without-synthetic-world", "vigor", null_root_without_world),
    Case("missing-panorama", "vigor", missing_vigor_panorama),
    Case("missing-aerial", "vigor", missing_vigor_aerial),
    Case("missing-aerial-cvusa", "cvusa", missing_cvusa_aerial),
    Case("truncated-jpeg-panorama", "vigor", truncated("panorama")),
    Case("truncated-png-aerial", "vigor", truncated("aerial")),
    Case("truncated-png-aerial-2-threads", "vigor", truncated("aerial"), threads=2),
    Case("aerial-wrong-size", "vigor", resized_aerial((24, 24))),
    Case("aerial-not-square", "vigor", resized_aerial((32, 30))),
    Case("panorama-wrong-size", "vigor", resized_panorama),
    Case("aerial-grayscale", "vigor", grayscale("aerial")),
    Case("panorama-grayscale", "vigor", grayscale("panorama")),
    Case("label-12-tokens", "vigor", token_count(12, "NewYork", "pano_label_balanced", 2)),
    Case("label-14-tokens", "vigor", token_count(14, "Seattle", "same_area_balanced_train", 1)),
    Case("label-bad-latitude", "vigor", bad_latitude),
    Case("label-aerial-not-in-satellite-list", "vigor", aerial_not_listed),
    Case("cvusa-row-with-two-columns", "cvusa", cvusa_two_columns),
    Case("cvusa-path-with-dotdot", "cvusa", cvusa_path_leaving_the_root),
    Case("vigor-pano-id-with-dotdot", "vigor", vigor_pano_id_with_a_folder),
    Case("cvact-mat-empty", "cvact", cvact_mat(b"")),
    Case("cvact-mat-garbage", "cvact", cvact_mat(b"MATLAB 5.0 MAT-file" + bytes(200))),
    Case("cvact-id-with-dotdot", "cvact", cvact_id_with_a_folder),
    Case("cvact-mat-without-valSetAll", "cvact", cvact_without_val_set_all),
    Case("cvact-index-above-range", "cvact", cvact_index_out_of_range(999)),
    Case("cvact-index-zero", "cvact", cvact_index_out_of_range(0)),
    Case("vigor-empty-test-split", "vigor", vigor_empty_same_area_test),
    Case("cvusa-empty-test-split", "cvusa", cvusa_empty_test),
    Case("cvact-empty-test-split", "cvact", cvact_without_test_images),
]


def _prepare(run_cbev, prepare_overlay, tmp_path: Path, dataset: str, roots: dict,
             threads: int = 1) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "work" / "prepared" / dataset
    overlay = prepare_overlay(tmp_path / "work", roots)
    # One thread is the default; `--threads` is given only for more, as it costs a torch import.
    more = ["--threads", str(threads)] if threads > 1 else []
    proc = run_cbev("prepare", "--dataset", dataset, "--out", out, *more,
                    "--config-json", json.dumps(overlay), cwd=tmp_path)
    return proc, out


def _files_outside(folder: Path, keep: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and keep not in p.parents)


@pytest.fixture
def tree(tiny_datasets, tmp_path) -> tuple[Path, dict]:
    """A private copy of the tiny datasets and the roots naming it."""
    data = tmp_path / "datasets"
    shutil.copytree(tiny_datasets, data)
    return data, {name: data / name for name in DATASETS}


@pytest.mark.parametrize("dataset", DATASETS)
def test_undamaged_copy_prepares(tree, tmp_path, run_cbev, prepare_overlay, dataset):
    """The control: the same command on an undamaged copy succeeds and writes every output."""
    data, roots = tree
    proc, out = _prepare(run_cbev, prepare_overlay, tmp_path, dataset, roots)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["queries.csv", "references.csv", "pano.npy", "aerial_stage1.npy", "aerial_stage2.npy",
         "aerial_cross.npy"])


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_dataset_is_refused_without_output(case, tree, tmp_path, run_cbev, prepare_overlay):
    data, roots = tree
    where, words = case.damage(data, roots)
    proc, out = _prepare(run_cbev, prepare_overlay, tmp_path, case.dataset, roots, case.threads)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    error = proc.stderr.strip().splitlines()[-1]
    assert error.startswith(f"cbev prepare: error: {where}: "), error
    assert words in error
    # No output, no temporary file, anywhere outside the dataset copy (an empty folder may remain).
    assert _files_outside(tmp_path, data) == []


def test_cvact_ids_without_files_are_skipped_and_counted(tree, tmp_path, run_cbev, prepare_overlay):
    """CVACT's index lists ids whose images are missing (as the real download does): not an error."""
    data, roots = tree
    _nth(data, "cvact/ANU_data_small/streetview/*.jpg").unlink()
    proc, out = _prepare(run_cbev, prepare_overlay, tmp_path, "cvact", roots)
    assert proc.returncode == 0, proc.stderr
    assert "cvact: skipped 1 ids whose image files are missing" in proc.stdout
    total = len(_loadmat(data / "cvact" / "ACT_data.mat")["panoIds"])
    assert len((out / "queries.csv").read_text().splitlines()) == 1 + total - 1


# ---------------------------------------------------------------- config cases

CONFIG_CASES = {
    "unknown-key": ("prepare:\n  bogus: 1\n", "[prepare]",
                    "unknown key: Additional properties are not allowed ('bogus' was unexpected)"),
    "wrong-type": ("seed: zero\n", "[seed]", "'zero' is not of type 'integer'"),
    "wrong-nested-type": ("train:\n  stage1: {batch_size: 8.5}\n", "[train.stage1.batch_size]",
                          "8.5 is not of type 'integer'"),
    "n_t-too-large": ("model:\n  stage2:\n    n_t: {vigor: 20, cvusa: 1, cvact: 1}\n",
                      "[model.stage2.n_t.vigor]", "n_t = 20 > l_A - l_B + 1 = 10 (l_A = 16, l_B = 7)"),
    "l_B-above-l_A": ("model:\n  stage2:\n    stride: 16\n", "[model.stage2.l_B.vigor]",
                      "l_B = 7 exceeds l_A = 4"),
    "launcher-with-shell": ("train:\n  launcher: 'torchrun ; touch PWNED'\n", "[train.launcher]",
                            "does not match"),
    "stride-without-channels": ("model:\n  stage2:\n    stride: 32\n    l_B: {vigor: 2, cvusa: 2, cvact: 2}\n"
                                "    n_t: {vigor: 1, cvusa: 1, cvact: 1}\n",
                                "[model.stage2.channels]", "stride 32 has no channel count"),
}


@pytest.mark.parametrize("name", list(CONFIG_CASES))
def test_bad_config_is_refused_by_check_config(name, tmp_path, run_cbev):
    text, key, words = CONFIG_CASES[name]
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    proc = run_cbev("check-config", "--config", bad, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    error = proc.stderr.strip().splitlines()[-1]
    assert error.startswith("cbev check-config: error: config.yaml + bad.yaml " + key + ": "), error
    assert words in error


BAD_STYLE = ("synthetic:\n  vigor:\n    style_overrides:\n      Chicago: {tree_prob: 0.5}\n",
             "[synthetic.vigor.style_overrides.Chicago.tree_prob]: no style parameter 'tree_prob'")


def test_bad_style_override_is_refused_by_check_config(tmp_path, run_cbev):
    """The synthetic world's own checks (cbev/data/synthetic) run before any city is built."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(BAD_STYLE[0])
    proc = run_cbev("check-config", "--config", bad, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"config.yaml + bad.yaml {BAD_STYLE[1]}" in proc.stderr.strip().splitlines()[-1], proc.stderr


def test_unparsable_config_names_file_and_line(tmp_path, run_cbev):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: 0\ntrain:\n  stage1: {epochs: [1, 2}\n")
    proc = run_cbev("check-config", "--config", bad, cwd=tmp_path)
    assert proc.returncode == 2
    error = proc.stderr.strip().splitlines()[-1]
    assert error.startswith(f"cbev check-config: error: {bad}:3: not valid YAML"), error


# ---------------------------------------------------------------- Snakemake dry runs

def _dry_run(*args: str) -> subprocess.CompletedProcess:
    """`snakemake -n prepare ...` in the repository; parsing alone must catch the error."""
    return subprocess.run([sys.executable, "-m", "snakemake", "-n", "--nolock", "prepare", *args],
                          capture_output=True, text=True, cwd=REPO_ROOT,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120)


@pytest.mark.parametrize("name, shown", [
    ("n_t-too-large", "[model.stage2.n_t.vigor]"),
    ("wrong-type", "instance['seed']"),  # Snakemake's own schema check names the key so
])
def test_bad_config_fails_the_dry_run(name, shown, tmp_path):
    text, _, words = CONFIG_CASES[name]
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    proc = _dry_run("--configfile", str(bad))
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, output
    assert shown in output and words in output, output
    if shown.startswith("["):  # the project's own checks name the config files too
        assert f"config.yaml + bad.yaml {shown}" in output, output


def test_bad_style_override_fails_the_dry_run(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(BAD_STYLE[0])
    proc = _dry_run("--configfile", str(bad))
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, output
    assert f"config.yaml + bad.yaml {BAD_STYLE[1]}" in output, output


def test_missing_dataset_root_fails_the_dry_run(tmp_path):
    missing = tmp_path / "nonexistent"
    proc = _dry_run("--config", 'datasets={"vigor": {"root": "%s", "labels": "corrected"}}' % missing,
                    f"data_dir={tmp_path / 'work'}")
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, output
    assert f"{missing} [datasets.vigor.root]: dataset root does not exist or is not a folder" in output


def test_root_that_is_not_the_dataset_fails_the_dry_run(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"data_dir: {tmp_path / 'work'}\ndatasets:\n  cvact: {{root: {tmp_path / 'elsewhere'}}}\n")
    proc = _dry_run("--configfile", str(bad))
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, output
    expected = f"{tmp_path / 'elsewhere'} [datasets.cvact.root]: not a cvact dataset: none of ACT_data.mat found"
    assert expected in output


def test_valid_dataset_root_passes_the_dry_run(tiny_datasets, tmp_path):
    """The control: the same dry run with a real-format root plans the prepare jobs, writing nothing."""
    proc = _dry_run("--config", 'datasets={"vigor": {"root": "%s", "labels": "corrected"}}'
                    % (tiny_datasets / "vigor"), f"data_dir={tmp_path / 'work'}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "prepare_dataset" in proc.stdout
    assert not (tmp_path / "work").exists()


def test_image_size_is_checked_from_the_header_before_decoding(tmp_path, monkeypatch):
    """A wrong-size image is refused without decoding its pixels (a huge file costs nothing)."""
    from cbev.data import prepare
    from cbev.errors import DataError

    path = tmp_path / "big.png"
    Image.new("RGB", (640, 320)).save(path)
    decoded = []
    monkeypatch.setattr(Image.Image, "load", lambda self: decoded.append(self) or None)
    with pytest.raises(DataError, match="640 x 320 px, but the dataset's first one is 64 x 32 px"):
        prepare._open_checked(path, prepare.ImageSpec("panorama", square=False, aspect=2.0), (64, 32))
    assert decoded == []
