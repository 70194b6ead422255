"""The runtime benchmark's pieces: FLOP floors and the paper's estimate against hand-computed values, the
per-rule wall times of Snakemake benchmark files, and benchmarks/gpu_check.sh --quick writing its CSVs,
Markdown table and DAG dry run.
No timing is asserted (times depend on the machine and its load)."""
import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cbev.bench import runtime
from cbev.config import REPO_ROOT
from cbev.errors import DataError
from cbev.models import native_matching
from cbev.models.matching import match_geometry


@pytest.fixture(scope="module")
def bench_matching():
    from cbev.bench import matching

    return matching


def test_flop_floor_hand_computed(bench_matching):
    """VIGOR: span 28 + 19 - 1 = 46 -> DFT size 46, 46 x 24 frequencies."""
    case = bench_matching.Case
    assert match_geometry(48, 19, 28).fft_size == 46
    one = bench_matching.floor_flops(case("vigor", 32, 48, 19, 28, 1))
    # contraction 8 c n_theta n (n/2 + 1) + column iFFTs (n/2 + 1) 5 n log2 n + row iFFTs n_t 2.5 n log2 n
    assert one == pytest.approx(8 * 32 * 46 * 24 + 24 * 5 * 46 * math.log2(46) + 28 * 2.5 * 46 * math.log2(46))
    assert one == pytest.approx(330899.9315, rel=1e-9)
    # Even n_theta: slices 180 degrees apart share one contraction (16 pairs), every slice its inverse FFTs.
    contraction = 8 * 32 * 46 * 24
    assert bench_matching.floor_flops(case("vigor", 32, 48, 19, 28, 32)) == pytest.approx(
        16 * contraction + 32 * (330899.9315 - contraction), rel=1e-9)
    # Executed by the fused kernel at n_theta = 32: contraction of 16 pairs, 28 rows x 32 product columns of
    # the row synthesis, columns step over 24 kx with 28 output columns padded to 32.
    assert bench_matching.executed_flops(case("vigor", 32, 48, 19, 28, 32), True) == \
        16 * contraction + 8 * 32 * 28 * 46 * 24 + 4 * 32 * 28 * 24 * 32
    # PyTorch path: contraction and the two complex GEMMs of the kept window, 8 n_theta n_t nx (n + n_t).
    assert bench_matching.executed_flops(case("vigor", 32, 48, 19, 28, 32), False) == \
        32 * contraction + 8 * 32 * 28 * 24 * (46 + 28)
    # Direct correlation: 2 c l_B^2 per offset, (48 - 19 + 1)^2 = 900 offsets per rotation.
    assert bench_matching.direct_flops(case("vigor", 32, 48, 19, 28, 1)) == 20_793_600
    # CVUSA (l_B = l_A, n_t = 1): one inner product of 32 x 48 x 48 values per rotation.
    assert bench_matching.floor_flops(case("cvusa", 32, 48, 48, 1, 32)) == 32 * 147_456


def test_paper_estimate_arithmetic():
    """The paper: (1000 m / 35 m)^2 x 0.1 % ~ 1 matching per km^2; 1.3 + 0.1 .. 0.3 ms -> 1.4 .. 1.6 ms; ~4 h."""
    assert runtime.matching_ops_per_km2(100, 90_618, 35.0) == pytest.approx(0.900844, rel=1e-6)
    assert runtime.matching_ops_per_km2(1, 1000, 35.0) == pytest.approx(0.816327, rel=1e-6)  # the paper's 0.1 %
    low, high = runtime.scalability_estimate(1.3, 0.1), runtime.scalability_estimate(1.3, 0.3)
    assert low["ms_per_km2"] == pytest.approx(1.4) and high["ms_per_km2"] == pytest.approx(1.6)
    assert low["hours"] == pytest.approx(3.558333, rel=1e-6)   # 1.4e-3 s x 9.15e6 / 3600
    assert high["hours"] == pytest.approx(4.066667, rel=1e-6)
    other = runtime.scalability_estimate(1.3, 0.1, ops_per_km2=0.5, extra_ms=0.6, area_km2=1e6)
    assert other["ms_per_km2"] == pytest.approx(1.0) and other["hours"] == pytest.approx(1e3 / 3600)


def test_time_alternating_calls_in_rounds():
    calls = []
    times = runtime.time_alternating({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")},
                                     repeat=3, device="cpu", warmup=1)
    assert calls == ["a", "b"] * 4
    assert [len(t) for t in times.values()] == [3, 3] and all(t >= 0 for t in times["a"] + times["b"])


RULES = '''
rule train:
    output:
        "m/{train}_{stage}.pt",
    log:
        "logs/train_{train}.log",
    benchmark:
        "results/benchmarks/train_{train}_{stage}_seed{seed}.tsv"
    shell:
        "true"


rule figure_pose_maps:
    benchmark:
        "results/benchmarks/figure_pose_maps.tsv"
    shell:
        "true"


rule figure:
    benchmark:
        f"results/benchmarks/figure_{{name}}.tsv"
    shell:
        "true"
'''
HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"


def _tsv(path: Path, *rows: tuple[float, float, float]) -> None:
    path.write_text(HEADER + "".join(f"{s}\t0:00:00\t{rss}\t1\t1\t1\t0\t0\t50\t{cpu}\n" for s, rss, cpu in rows))


def test_rule_wall_times(tmp_path):
    rules = tmp_path / "rules"
    rules.mkdir()
    (rules / "x.smk").write_text(RULES)
    bench = tmp_path / "benchmarks"
    bench.mkdir()
    _tsv(bench / "train_vigor-same_stage1_seed0.tsv", (10.0, 100.0, 8.0))
    _tsv(bench / "train_vigor-same_stage2_seed0.tsv", (20.0, 300.0, 16.0), (30.0, 100.0, 24.0))  # 2 repeats: mean
    _tsv(bench / "train_vigor-same_stage1.tsv", (5.0, 50.0, 4.0))  # an earlier pattern of the same rule
    _tsv(bench / "figure_pose_maps.tsv", (2.0, 80.0, 1.0))        # literal beats figure_{name}
    _tsv(bench / "figure_dataset_maps.tsv", (1.0, 70.0, 1.0))
    _tsv(bench / "bench_runtime.tsv", (99.0, 10.0, 99.0))         # the benchmark's own: left out
    _tsv(bench / "other.tsv", (3.0, 60.0, 2.0))
    table = runtime.rule_wall_times(bench, rules, exclude=("bench_runtime",)).set_index("rule")
    assert list(table.index) == ["train", "other", "figure_pose_maps", "figure", "total"]
    assert table.loc["train"].tolist() == pytest.approx([3, 10 + 25 + 5, 8 + 20 + 4, 200])
    assert table.loc["figure_pose_maps", "wall_s"] == 2.0 and table.loc["figure", "wall_s"] == 1.0
    assert table.loc["total"].tolist() == pytest.approx([6, 46.0, 36.0, 200])

    assert runtime.rule_wall_times(tmp_path / "absent", rules) is None
    (bench / "broken.tsv").write_text("x\ty\n1\t2\n")
    with pytest.raises(DataError, match="broken.tsv"):
        runtime.rule_wall_times(bench, rules)


def test_machine_info_reads_cpuinfo():
    info = runtime.machine_info("cpu")
    assert info["device"] == "cpu" and int(info["torch_threads"]) >= 1
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
                 if line.startswith("model name")]
        if names:
            assert info["cpu"] == names[0]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One `benchmarks/gpu_check.sh --quick --dag dry` run (bench_runtime.py at reduced sizes, doctor, the
    smoke DAG dry-run) on the CPU: bench_runtime.py's module and the folder holding the script's output."""
    spec = importlib.util.spec_from_file_location("bench_runtime", REPO_ROOT / "benchmarks" / "bench_runtime.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    tmp = tmp_path_factory.mktemp("bench")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(["bash", str(REPO_ROOT / "benchmarks" / "gpu_check.sh"), "--quick", "--dag", "dry",
                           "--out", str(tmp / "bench")], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    return cli, tmp


def test_gpu_check_writes_its_folder(quick_run):
    _, tmp = quick_run
    out = tmp / "bench"
    assert {"doctor.txt", "runtime.md", "runtime.csv", "matching.csv", "machine.csv", "dag.txt"} <= \
        {p.name for p in out.iterdir()}
    assert "device" in (out / "doctor.txt").read_text()
    dag = (out / "dag.txt").read_text().splitlines()
    assert dag[0].startswith("snakemake tables --workflow-profile workflow/profiles/ci -n ") and \
        dag[0].endswith("--config device=cpu")
    assert int(dag[1].removeprefix("wall_s: ")) >= 0
    assert "This was a dry-run" in (out / "dag.log").read_text()  # the DAG resolved in the scratch copy


def test_gpu_check_rejects_a_bad_option(tmp_path):
    done = subprocess.run(["bash", str(REPO_ROOT / "benchmarks" / "gpu_check.sh"), "--dag", "maybe"],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "--dag must be full, dry or none, not 'maybe'" in done.stderr


def test_quick_run_writes_results(quick_run):
    _, tmp = quick_run
    frame = pd.read_csv(tmp / "bench" / "runtime.csv")
    assert list(frame.columns) == runtime.RUNTIME_COLUMNS
    assert set(frame.section) == set(runtime.SECTIONS)
    assert (frame.device == "cpu").all() and frame.value.notna().all() and (frame.value >= 0).all()
    assert (frame[frame.unit.isin(["s", "ms/image", "ms/candidate", "ms/aerial", "images/s"])].value > 0).all()
    paper = frame[frame.paper_value.notna()]
    assert (paper.ratio - paper.value / paper.paper_value).abs().max() < 1e-9
    get = frame.set_index("name").value
    # The estimate is recomputed from this run's own numbers: F_A + aerial spectrum + matching, x 1 op.
    f_a = frame[frame.name.str.startswith("F_A ")].value.iloc[0]
    for n_theta in (1, 32):
        ms = f_a + get["vigor aerial spectrum"] + get[f"vigor n_theta={n_theta} fft"]
        assert get[f"time per km^2, n_theta={n_theta}"] == pytest.approx(ms, rel=1e-9)
        assert get[f"US land area, n_theta={n_theta}"] == pytest.approx(ms * 9.15e6 / 3.6e6, rel=1e-9)
        for method in ("fft", "fft_torch"):
            assert get[f"vigor n_theta={n_theta} {method}/direct"] == pytest.approx(
                get[f"vigor n_theta={n_theta} {method}"] / get[f"vigor n_theta={n_theta} direct"], rel=1e-9)
    assert get["matching operations per km^2"] == pytest.approx(0.900844, rel=1e-6)
    matching = pd.read_csv(tmp / "bench" / "matching.csv")
    assert set(matching.method) == {"fft", "fft_torch", "direct", "fft_template", "aerial_spectrum", "floor"}
    assert len(matching) == 6 * 4  # 4 cases (VIGOR, CVUSA x n_theta 1, 32)
    # The fused kernel runs where evaluation would use it (VIGOR sizes with n_theta = 32 on the CPU, where it
    # can be built); n_theta = 1 keeps the PyTorch path.
    notes = frame.set_index("name").notes
    used = native_matching.compiler() is not None and native_matching.enabled()  # AVX-512 (or CBEV_NATIVE=1)
    assert ("fused native kernel" in notes["vigor n_theta=32 fft"]) == used
    assert "PyTorch path" in notes["vigor n_theta=1 fft"]
    machine = pd.read_csv(tmp / "bench" / "machine.csv", keep_default_na=False).set_index("key").value
    assert machine["device"] == "cpu" and machine["setting_quick"] == "True"


def test_quick_run_markdown_and_rerender(quick_run):
    cli, tmp = quick_run
    text = (tmp / "bench" / "runtime.md").read_text()
    for title in list(runtime.SECTIONS.values()) + ["FLOP floors", "Default run: wall time per rule", "Machine"]:
        assert f"## {title}" in text or f"### {title}" in text
    assert "absent or empty: no per-rule times" in text and "Quick run" in text
    # Re-rendered from the CSVs alone: the same table.
    assert cli.main(["--from-csv", str(tmp / "bench"), "--rule-benchmarks", str(tmp / "bench" / "rules"),
                     "--markdown", str(tmp / "again.md")]) == 0
    assert (tmp / "again.md").read_text() == text


def test_read_results_names_missing_file(tmp_path):
    with pytest.raises(DataError, match="runtime.csv"):
        runtime.read_results(tmp_path)
