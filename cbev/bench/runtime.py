"""Runtime of the pipeline on this machine beside the paper's (one H100), and the paper's scalability
estimate ("Runtime and scalability", section 4) recomputed from the measured numbers.

Sections (one row per measurement in runtime.csv: section, name, device, value, unit, paper_value,
ratio = value / paper_value, notes):
- encoders: F_A (aerial 384 x 384) and F_B (VIGOR panorama 384 x 768) per image, ConvNeXt-B of
  config/paper.yaml without pretrained weights, inference mode (on CUDA also under bf16 autocast).
- matching: per candidate at VIGOR's sizes (c 32, l_A 48, l_B 19, n_t 28) and CVUSA's (l_B = l_A = 48,
  n_t = 1), n_theta 1 and 32, one query against k candidates whose aerial spectra are precomputed:
  the Fourier path of cbev.models.matching against direct correlation (F.conv2d with the rotated
  templates), and the FLOP floor (counted as in benchmarks/bench_matching.py, divided by the GEMM rate
  measured in the same run).
- retrieval: streamed stage-1 retrieval against one chunked GEMM of the same size, and its peak memory,
  on a `scale` fraction of VIGOR's 52,605 queries x 90,618 references x 1024 (all references; times
  scaled linearly to all queries).
- training: images per second (panorama + aerial per pair) of one optimizer step of each stage, at the
  paper's sizes and at the synthetic default sizes of config/config.yaml.
- estimate: matching operations, milliseconds per square kilometre and hours for the land area of the
  United States (formula at `scalability_estimate`).

All times are medians of alternating repeats; on a shared machine only ratios measured in the same run
mean much. `rule_wall_times` adds the default run's per-rule wall times from Snakemake's benchmark files.
"""
from __future__ import annotations

import os
import platform
import re
import statistics
import time
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterator

import pandas as pd
import torch
import torch.nn.functional as F
from tabulate import tabulate

from cbev.bench import matching as bm
from cbev.bench.retrieval import PeakRSS, chunked_gemm, unit_vectors
from cbev.config import REPO_ROOT, load_config, stage2_aerial_px
from cbev.errors import DataError
from cbev.host import cpu_facts, describe_cpu
from cbev.eval.retrieval import DEFAULT_MEMORY_BUDGET, choose_chunks, retrieve
from cbev.io import write_csv
from cbev.models.matching import aerial_spectrum, correlate_candidates, match_geometry, rotate_templates, \
    template_spectrum

__all__ = [
    "PAPER", "VIGOR_QUERIES", "VIGOR_REFS", "SEARCH_REGION_M", "US_LAND_KM2", "Settings", "settings_for",
    "machine_info", "time_alternating", "gemm_rate", "measure_encoders", "time_matching", "measure_retrieval",
    "train_step_seconds", "matching_ops_per_km2", "scalability_estimate", "benchmark_templates",
    "rule_wall_times", "run", "write_results", "read_results", "render_markdown",
]

# The paper's numbers (VIGOR, one Nvidia H100): milliseconds per image / per candidate / per km^2.
PAPER = {"F_A_ms": 1.3, "F_B_ms": 4.6, "match_ms": {1: 0.1, 32: 0.3}, "km2_ms": {1: 1.4, 32: 1.6},
         "us_hours": 4.0, "k": 100}
VIGOR_QUERIES = 52_605
VIGOR_REFS = 90_618
EMBED_DIM = 1024
SEARCH_REGION_M = 35.0  # side of one VIGOR search region (the paper's "about 35 m x 35 m")
# Land area of the United States, 9,147,593 km^2: CIA World Factbook, "United States", Geography > Area > land.
US_LAND_KM2 = 9.15e6

MB = 2**20
SECTIONS = {"encoders": "Encoders (per image, inference)", "matching": "Matching per candidate",
            "retrieval": "Stage-1 retrieval", "training": "Training throughput",
            "estimate": "Scalability estimate (paper, section 4)"}
RUNTIME_COLUMNS = ["section", "name", "device", "value", "unit", "paper_value", "ratio", "notes"]


# ---------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Settings:
    """What one run measures and at which sizes (`settings_for` fills it per device and mode)."""

    device: str
    quick: bool = False
    repeat: int = 3
    seed: int = 0
    encoder_batch: int = 4
    encoder_repeat: int = 3
    # Encoders and paper-size training use this config's model (the paper's ConvNeXt-B, unpretrained).
    encoder_config: str = "paper"
    matching_k: int = 100
    matching_database: int = 200
    matching_repeat: int = 5
    retrieval_queries: int = VIGOR_QUERIES
    retrieval_refs: int = VIGOR_REFS
    retrieval_dim: int = EMBED_DIM
    retrieval_scale: float = 0.01
    retrieval_k: int = 100
    train_sizes: tuple[str, ...] = ("paper", "synthetic")
    train_batch: dict = field(default_factory=lambda: {"paper": 2, "synthetic": None})  # None: as configured
    train_steps: int = 2  # the first is a warm-up; the others are timed
    bf16: bool = False  # also time the encoders under bf16 autocast (CUDA)


def settings_for(device: str | torch.device, quick: bool = False, **overrides) -> Settings:
    """Defaults per device: CPU sizes that finish in minutes, CUDA the paper's scale; `quick` runs in seconds.

    quick: the synthetic default model and sizes for encoders and training (batch 4), matching at the
    paper's sizes with k = 10, retrieval on 4096 references x 128 dimensions: for tests and checks.
    """
    device = str(torch.device(device).type)
    if quick:
        base = Settings(device=device, quick=True, repeat=1, encoder_batch=2, encoder_repeat=1,
                        encoder_config="synthetic", matching_k=10, matching_database=20, matching_repeat=1,
                        retrieval_refs=4096, retrieval_dim=128, retrieval_scale=0.002, train_sizes=("synthetic",),
                        train_batch={"synthetic": 4}, train_steps=2)
    elif device == "cuda":
        base = Settings(device=device, repeat=5, encoder_batch=32, encoder_repeat=10, matching_repeat=20,
                        retrieval_scale=1.0, train_batch={"paper": 8, "synthetic": None}, train_steps=4,
                        bf16=True)
    else:
        base = Settings(device=device)
    return replace(base, **overrides)


def load_configs() -> dict[str, dict]:
    """{"synthetic": config/config.yaml, "paper": it with config/paper.yaml on top, backbone unpretrained}."""
    synthetic = load_config()
    paper = load_config([REPO_ROOT / "config" / "paper.yaml"])
    paper["model"]["backbone"]["pretrained"] = False  # timing needs no weights (and no download)
    return {"synthetic": synthetic, "paper": paper}


def _vigor_sizes(config: dict, stage: str = "stage2") -> tuple[int, tuple[int, int]]:
    """VIGOR's aerial side for `stage` and its panorama (height, width) in pixels."""
    sizes = config["prepare"]["sizes"]["vigor"]
    aerial = stage2_aerial_px(sizes) if stage == "stage2" else int(sizes["aerial_px"])
    return aerial, (int(sizes["pano_size"][0]), int(sizes["pano_size"][1]))


# ------------------------------------------------------------------------------------------ timing tools
def machine_info(device: str | torch.device) -> dict[str, str]:
    """The CPU (model, family / model / stepping, caches, vector units), torch threads and version, the
    device, the load average."""
    device = torch.device(device)
    info = {**cpu_facts(), "torch_threads": str(torch.get_num_threads()),
            "torch": torch.__version__, "python": platform.python_version(), "device": device.type,
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", ""),
            "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "")}
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
        info["cuda"] = str(torch.version.cuda)
    try:
        info["load_average"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        pass
    return info


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_alternating(fns: dict[str, Callable[[], object]], repeat: int, device: str | torch.device,
                     warmup: int = 1) -> dict[str, list[float]]:
    """Seconds of each call, `repeat` rounds in which every function runs once (contention hits all alike)."""
    device = torch.device(device)
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    _sync(device)
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            _sync(device)
            t0 = time.perf_counter()
            fn()
            _sync(device)
            times[name].append(time.perf_counter() - t0)
    return times


@contextmanager
def _inference() -> Iterator[None]:
    """torch.inference_mode, then the models' cached grids and DFT matrices are dropped: tensors made in
    inference mode cannot be saved for backward, and a later training step would reuse them."""
    from cbev.models import bev_projection, matching

    try:
        with torch.inference_mode():
            yield
    finally:
        for module in (bev_projection, matching):
            for value in vars(module).values():
                if callable(getattr(value, "cache_clear", None)):
                    value.cache_clear()


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def _runs(values: list[float], scale: float, fmt: str = ".4g") -> str:
    return " ".join(format(v * scale, fmt) for v in values)


def gemm_rate(device: str | torch.device, repeat: int, n: int | None = None) -> float:
    """Float32 GEMM rate (flop/s): median of `repeat` n^3 products (n = 1024 on CPU, 8192 on CUDA)."""
    device = torch.device(device)
    n = n or (8192 if device.type == "cuda" else 1024)
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=g).to(device), torch.randn(n, n, generator=g).to(device)
    times = time_alternating({"mm": lambda: a @ b}, max(1, repeat), device)["mm"]
    return 2.0 * n**3 / _median(times)


# -------------------------------------------------------------------------------------------- encoders
def measure_encoders(model_cfg: dict, aerial_px: int, pano_hw: tuple[int, int], batch: int, repeat: int,
                     device: str | torch.device, seed: int = 0, dataset: str = "vigor",
                     autocast_dtype: torch.dtype | None = None) -> dict:
    """Seconds per image of F_A and F_B (C-BEV's two encoders incl. the BEV projection), inference mode.

    Returns {"F_A": [s per image per run], "F_B": [...], "F_A_shape": (c, l_A, l_A), "F_B_shape": (c, l_B, l_B)}.
    """
    from cbev.models.factory import build_model

    device = torch.device(device)
    with torch.random.fork_rng(devices=[]):  # weight init draws from the global RNG: leave it as it was
        torch.manual_seed(seed)
        model = build_model("stage2", model_cfg, dataset, "unknown").to(device).eval()
    g = torch.Generator().manual_seed(seed)
    aerial = torch.randn(batch, 3, aerial_px, aerial_px, generator=g).to(device)
    pano = torch.randn(batch, 3, *pano_hw, generator=g).to(device)
    amp = torch.autocast(device.type, dtype=autocast_dtype) if autocast_dtype is not None else nullcontext()
    with _inference(), amp:
        f_a = model.encode_aerial(aerial)
        f_b, _ = model.encode_pano(pano)
        times = time_alternating({"F_A": lambda: model.encode_aerial(aerial),
                                  "F_B": lambda: model.encode_pano(pano)}, repeat, device, warmup=0)
    return {"F_A": [t / batch for t in times["F_A"]], "F_B": [t / batch for t in times["F_B"]],
            "F_A_shape": tuple(f_a.shape[1:]), "F_B_shape": tuple(f_b.shape[1:])}


# -------------------------------------------------------------------------------------------- matching
def time_matching(case, k: int, database: int, repeat: int, seed: int,
                  device: str | torch.device) -> dict[str, list[float]]:
    """Seconds per query (one query, k candidates of a database with precomputed spectra) of:

    fft: template_spectrum + correlate_candidates with the candidates' indices, as evaluation runs them
    (the fused kernel where it applies); fft_torch: the same on the PyTorch path; direct: rotate_templates +
    gather + F.conv2d with all rotated templates + crop to the n_t x n_t offsets; fft_template: the
    per-query part of fft; aerial_spectrum: the spectra of the k candidates (paid once per aerial when
    precomputed). Checks first that every path gives the direct volume.
    """
    device = torch.device(device)
    c, l_a, l_b, n_t, n_theta = case.c, case.l_A, case.l_B, case.n_t, case.n_theta
    g = torch.Generator().manual_seed(seed)
    f_aerial = torch.randn(database, c, l_a, l_a, generator=g).to(device)
    f_bev = torch.randn(1, c, l_b, l_b, generator=g).to(device)
    mask = torch.ones(1, 1, l_b, l_b, device=device)
    idx = torch.randperm(database, generator=g)[:k][None].to(device)
    geom = match_geometry(l_a, l_b, n_t)

    def direct() -> torch.Tensor:
        templates, _ = rotate_templates(f_bev, mask, n_theta)
        full = F.conv2d(f_aerial[idx[0]], templates[0])
        o = geom.offset
        return full[..., o:o + n_t, o:o + n_t][None]

    with _inference():
        spectra = aerial_spectrum(f_aerial, l_b, n_t)
        fns = {"fft": lambda: correlate_candidates(spectra, template_spectrum(f_bev, mask, n_theta, l_a, n_t),
                                                   index=idx),
               "fft_torch": lambda: correlate_candidates(
                   spectra, template_spectrum(f_bev, mask, n_theta, l_a, n_t, kernel="torch"), index=idx),
               "direct": direct,
               "fft_template": lambda: template_spectrum(f_bev, mask, n_theta, l_a, n_t),
               "aerial_spectrum": lambda: aerial_spectrum(f_aerial[idx[0]], l_b, n_t)}
        ref = direct()
        for name in ("fft", "fft_torch"):
            err = ((fns[name]() - ref).abs().max() / ref.abs().max()).item()
            # cuDNN convolutions run in TF32 by default (10-bit mantissa); the CPU is float32 throughout.
            if err > (5e-3 if device.type == "cuda" else 1e-4):
                raise RuntimeError(f"{case}: {name} and direct volumes differ by {err:.2e} (relative)")
        return time_alternating(fns, repeat, device)


# ------------------------------------------------------------------------------------------- retrieval
def _chunked_gemm_device(queries: torch.Tensor, references: torch.Tensor, rows: int) -> float:
    """Seconds of the Q x R scores block by block into one buffer on the references' device."""
    block = torch.empty(rows * references.shape[0], device=references.device)
    _sync(references.device)
    start = time.perf_counter()
    for q0 in range(0, queries.shape[0], rows):
        q = queries[q0:q0 + rows]
        torch.mm(q, references.T, out=block[:q.shape[0] * references.shape[0]].view(q.shape[0], -1))
    _sync(references.device)
    return time.perf_counter() - start


def measure_retrieval(n_queries_full: int, n_refs: int, dim: int, k: int, scale: float, repeat: int,
                      seed: int, device: str | torch.device, budget: int = DEFAULT_MEMORY_BUDGET) -> dict:
    """cbev.eval.retrieval.retrieve vs one chunked GEMM on round(scale x n_queries_full) queries x all refs.

    Returns seconds per run of each, the extra peak memory of retrieval (host RSS above the embeddings
    on CPU, CUDA allocator peak on GPU) and the sizes; the caller scales times by n_queries_full / queries.
    """
    if not 0 < scale <= 1:
        raise ValueError(f"scale = {scale} must be in (0, 1]")
    device = torch.device(device)
    g = torch.Generator().manual_seed(seed)
    n_queries = max(1, round(n_queries_full * scale))
    references = unit_vectors(n_refs, dim, g).to(device)
    queries = unit_vectors(n_queries, dim, g).to(device)
    positives = torch.randint(0, n_refs, (n_queries,), generator=g)
    rows, cols = choose_chunks(n_queries, n_refs, 4, budget)
    k = min(k, n_refs)
    gemm_s, retrieve_s, extra, rss_start = [], [], 0, float("nan")
    for _ in range(repeat):
        if device.type == "cpu":
            gemm_s.append(chunked_gemm(queries, references, rows))
            with PeakRSS() as memory:
                t0 = time.perf_counter()
                retrieve(queries, references, positives, k, memory_budget=budget, progress=False)
                retrieve_s.append(time.perf_counter() - t0)
            extra, rss_start = max(extra, memory.peak - memory.start), memory.start
        else:
            gemm_s.append(_chunked_gemm_device(queries, references, rows))
            torch.cuda.reset_peak_memory_stats(device)
            base = torch.cuda.memory_allocated(device)
            _sync(device)
            t0 = time.perf_counter()
            retrieve(queries, references, positives, k, memory_budget=budget, device=device, progress=False)
            _sync(device)
            retrieve_s.append(time.perf_counter() - t0)
            extra = max(extra, torch.cuda.max_memory_allocated(device) - base)
    return {"queries": n_queries, "queries_full": n_queries_full, "refs": n_refs, "dim": dim, "k": k,
            "block_rows": rows, "block_cols": cols, "gemm_s": gemm_s, "retrieve_s": retrieve_s,
            "peak_extra_bytes": extra, "rss_with_embeddings_bytes": rss_start,
            "embeddings_bytes": (n_refs + n_queries) * dim * 4,
            "memory_source": "VmHWM / RSS" if device.type == "cpu" else "torch.cuda.max_memory_allocated"}


# -------------------------------------------------------------------------------------------- training
def train_step_seconds(stage: str, config: dict, aerial_px: int, pano_hw: tuple[int, int], batch: int,
                       steps: int, device: str | torch.device, seed: int = 0, dataset: str = "vigor",
                       orientation: str = "unknown") -> list[float]:
    """Seconds of each of `steps` optimizer steps of `stage` (as cbev.train.trainer.train runs them:
    both encoders, the stage's contrastive loss, backward, AdamW), on random images of the given sizes."""
    from cbev.train.distributed import distributed_symmetric_infonce
    from cbev.models.factory import build_model
    from cbev.train.losses import PairScorer

    device = torch.device(device)
    tcfg = config["train"][stage]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = build_model(stage, config["model"], dataset, orientation).to(device).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg["lr"], weight_decay=tcfg.get("weight_decay", 0.01))
    scorer = PairScorer(stage, model, tcfg.get("temperature", 0.0))
    g = torch.Generator().manual_seed(seed)
    data = {"pano": torch.randn(batch, 3, *pano_hw, generator=g).to(device),
            "aerial": torch.randn(batch, 3, aerial_px, aerial_px, generator=g).to(device)}
    autocast = torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else nullcontext()
    times = []
    for _ in range(steps):
        _sync(device)
        t0 = time.perf_counter()
        with autocast:
            q, a = scorer.encode(data, device)
            loss = distributed_symmetric_infonce(q, a, scorer, label_smoothing=tcfg.get("label_smoothing", 0.1))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return times


# -------------------------------------------------------------------------------------------- estimate
def matching_ops_per_km2(k: int = 100, n_refs: int = VIGOR_REFS, region_m: float = SEARCH_REGION_M) -> float:
    """Reranking matchings per km^2: (1000 m / region)^2 references cover it, each one of a query's k
    candidates k / n_refs of the time."""
    return (1000.0 / region_m) ** 2 * k / n_refs


def scalability_estimate(f_a_ms: float, match_ms: float, ops_per_km2: float = 1.0, extra_ms: float = 0.0,
                         area_km2: float = US_LAND_KM2) -> dict[str, float]:
    """Milliseconds per km^2 and hours for `area_km2` without precomputed aerial embedding maps:

        ms_per_km2 = ops_per_km2 x (F_A + matching + extra)        (per matching operation, in ms)
        hours      = ms_per_km2 x area_km2 / 1000 / 3600

    The paper takes ops_per_km2 ~ 1 and F_A + matching = 1.3 + (0.1 .. 0.3) ms -> 1.4 .. 1.6 ms per km^2,
    9.15e6 km^2 -> 3.6 .. 4.1 h ("about 4 hours"). `extra` is e.g. the aerial spectrum, or F_B for an
    upper bound that also encodes one panorama per operation (F_B is paid per query, not per area).
    """
    ms = ops_per_km2 * (f_a_ms + match_ms + extra_ms)
    return {"ops_per_km2": ops_per_km2, "ms_per_km2": ms, "hours": ms * area_km2 / 1000.0 / 3600.0}


# ---------------------------------------------------------------------------- default run's rule times
_RULE = re.compile(r"^rule\s+(\w+)\s*:", re.M)
_BENCHMARK = re.compile(r"^\s+benchmark:\s*\n\s+f?[\"']([^\"']+)[\"']", re.M)
_WILDCARD = re.compile(r"\{(\w+)(?:,[^}]*)?\}")


def _template_regex(template: str) -> re.Pattern:
    template = template.replace("{{", "{").replace("}}", "}")  # f-strings escape wildcards as {{...}}
    parts, pos = [], 0
    for m in _WILDCARD.finditer(template):
        parts.append(re.escape(template[pos:m.start()]))
        parts.append(".+")
        pos = m.end()
    parts.append(re.escape(template[pos:]))
    return re.compile("".join(parts))


def benchmark_templates(rules_dir: str | Path) -> list[tuple[str, re.Pattern, str]]:
    """(rule, regex of its benchmark file name, literal text before the first wildcard) of every rule
    with a benchmark: in rules_dir/*.smk."""
    out = []
    for path in sorted(Path(rules_dir).glob("*.smk")):
        text = path.read_text(encoding="utf-8")
        starts = list(_RULE.finditer(text))
        for i, m in enumerate(starts):
            end = starts[i + 1].start() if i + 1 < len(starts) else len(text)
            found = _BENCHMARK.search(text, m.end(), end)
            if found:
                name = Path(found.group(1)).name.replace("{{", "{").replace("}}", "}")
                wildcard = _WILDCARD.search(name)
                out.append((m.group(1), _template_regex(name), name[:wildcard.start()] if wildcard else name))
    return out


def _rule_of(filename: str, templates: list[tuple[str, re.Pattern, str]]) -> str:
    """The rule whose benchmark pattern matches `filename` (the longest literal prefix wins); files written
    under an earlier pattern of a rule (other wildcards) go by that prefix; else the file's stem."""
    full = [(len(prefix), rule) for rule, regex, prefix in templates if regex.fullmatch(filename)]
    if full:
        return max(full)[1]
    prefix = [(len(p), rule) for rule, _regex, p in templates if p and filename.startswith(p)]
    return max(prefix)[1] if prefix else Path(filename).stem


def rule_wall_times(bench_dir: str | Path, rules_dir: str | Path = REPO_ROOT / "workflow" / "rules",
                    exclude: tuple[str, ...] = ("bench_runtime",)) -> pd.DataFrame | None:
    """Per rule: jobs, summed wall and CPU seconds, largest max RSS (MB) from Snakemake's benchmark TSVs.

    A file's repeats (several rows) count as their mean. None when the folder is absent or empty.
    Rules named in `exclude` (this benchmark's own) are left out.
    """
    bench_dir = Path(bench_dir)
    files = sorted(bench_dir.glob("*.tsv")) if bench_dir.is_dir() else []
    if not files:
        return None
    templates = benchmark_templates(rules_dir)
    rows = []
    for path in files:
        try:
            frame = pd.read_csv(path, sep="\t")
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise DataError(f"not a Snakemake benchmark file ({exc.__class__.__name__})", path=path) from None
        if "s" not in frame.columns or frame.empty:
            raise DataError("no 's' column (seconds) or no row", path=path, line=1, key="s")
        rule = _rule_of(path.name, templates)
        if rule in exclude:
            continue
        mean = frame.apply(pd.to_numeric, errors="coerce").mean()
        rows.append({"rule": rule, "s": mean["s"], "cpu_time": mean.get("cpu_time", float("nan")),
                     "max_rss": mean.get("max_rss", float("nan"))})
    if not rows:
        return None
    frame = pd.DataFrame(rows)
    out = frame.groupby("rule", sort=False).agg(jobs=("s", "size"), wall_s=("s", "sum"),
                                                cpu_s=("cpu_time", "sum"), max_rss_mb=("max_rss", "max"))
    out = out.sort_values("wall_s", ascending=False, kind="stable").reset_index()
    total = pd.DataFrame([{"rule": "total", "jobs": int(out.jobs.sum()), "wall_s": out.wall_s.sum(),
                           "cpu_s": out.cpu_s.sum(), "max_rss_mb": out.max_rss_mb.max()}])
    return pd.concat([out, total], ignore_index=True)


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# ----------------------------------------------------------------------------------------------- run
@dataclass
class Results:
    """One run's measurements (runtime.csv), matching details (matching.csv) and machine (machine.csv)."""

    runtime: pd.DataFrame
    matching: pd.DataFrame
    machine: dict[str, str]


def _row(section: str, name: str, value: float, unit: str, device: str, paper: float | None = None,
         notes: str = "") -> dict:
    paper = float("nan") if paper is None else float(paper)
    ratio = value / paper if paper == paper and paper != 0 else float("nan")
    return {"section": section, "name": name, "device": device, "value": float(value), "unit": unit,
            "paper_value": paper, "ratio": ratio, "notes": notes}


def run(settings: Settings, progress: Callable[[str], None] | None = None) -> Results:
    """Measure every section at `settings`; `progress` receives one line per step."""
    say = progress or (lambda _msg: None)
    device = torch.device(settings.device)
    dev = device.type
    configs = load_configs()
    rows: list[dict] = []
    machine = machine_info(device)
    machine.update({f"setting_{k}": str(v) for k, v in asdict(settings).items()})
    paper_sized = settings.encoder_config == "paper"

    # 1. encoders
    enc_cfg = configs[settings.encoder_config]
    aerial_px, pano_hw = _vigor_sizes(enc_cfg)
    say(f"encoders: {enc_cfg['model']['backbone']['name']} aerial {aerial_px}, panorama {pano_hw}")
    encoder_ms: dict[str, float] = {}
    for label, dtype in [("float32", None)] + ([("bf16", torch.bfloat16)] if settings.bf16 else []):
        enc = measure_encoders(enc_cfg["model"], aerial_px, pano_hw, settings.encoder_batch,
                               settings.encoder_repeat, device, settings.seed, autocast_dtype=dtype)
        for key, size, paper in (("F_A", f"aerial {aerial_px}x{aerial_px}", PAPER["F_A_ms"]),
                                 ("F_B", f"panorama {pano_hw[0]}x{pano_hw[1]}", PAPER["F_B_ms"])):
            ms = _median(enc[key]) * 1e3
            encoder_ms.setdefault(key, ms)  # the estimate uses float32
            shape = "x".join(map(str, enc[f"{key}_shape"]))
            rows.append(_row("encoders", f"{key} {size} ({label})", ms, "ms/image", dev,
                             paper if paper_sized else None,
                             f"{enc_cfg['model']['backbone']['name']}, batch {settings.encoder_batch}, "
                             f"output {shape}; runs {_runs(enc[key], 1e3)} ms"))

    # 2. matching
    rate = gemm_rate(device, settings.matching_repeat)
    say(f"matching: GEMM {rate / 1e9:.1f} GFLOP/s")
    rows.append(_row("matching", "float32 GEMM rate", rate / 1e9, "GFLOP/s", dev, None,
                     "n^3 matmul, median; the FLOP floors below divide by it"))
    match_rows, match_ms, spectrum_ms = [], {}, float("nan")
    k = settings.matching_k
    for case in bm.CASES:
        say(f"matching: {case.name} n_theta={case.n_theta}")
        times = time_matching(case, k, settings.matching_database, settings.matching_repeat, settings.seed, device)
        ms = {name: _median(t) * 1e3 / k for name, t in times.items()}
        floor = bm.floor_flops(case)
        native = device.type == "cpu" and bm.uses_native(case)
        kernel = "fused native kernel" if native else "PyTorch path"
        flops = {"fft": bm.executed_flops(case, native), "fft_torch": bm.executed_flops(case, False),
                 "direct": bm.direct_flops(case), "fft_template": float("nan"), "aerial_spectrum": float("nan")}
        label = f"{case.name} n_theta={case.n_theta}"
        geometry = f"c {case.c}, l_A {case.l_A}, l_B {case.l_B}, n_t {case.n_t}, k {k}"
        for method, t in times.items():
            match_rows.append({"case": label, "n_theta": case.n_theta, "c": case.c, "l_A": case.l_A,
                               "l_B": case.l_B, "n_t": case.n_t, "k": k, "method": method,
                               "ms_per_candidate": ms[method], "gflop_per_candidate": flops[method] / 1e9,
                               "runs_ms_per_candidate": _runs(t, 1e3 / k)})
        floor_ms = floor / rate * 1e3
        match_rows.append({"case": label, "n_theta": case.n_theta, "c": case.c, "l_A": case.l_A, "l_B": case.l_B,
                           "n_t": case.n_t, "k": k, "method": "floor", "ms_per_candidate": floor_ms,
                           "gflop_per_candidate": floor / 1e9, "runs_ms_per_candidate": ""})
        paper = PAPER["match_ms"].get(case.n_theta) if case.name == "vigor" else None
        rows += [
            _row("matching", f"{label} fft", ms["fft"], "ms/candidate", dev, paper,
                 f"{geometry}; {kernel}; runs {_runs(times['fft'], 1e3 / k)}"),
            _row("matching", f"{label} fft_torch", ms["fft_torch"], "ms/candidate", dev, None,
                 f"the PyTorch path (batched GEMMs); runs {_runs(times['fft_torch'], 1e3 / k)}"),
            _row("matching", f"{label} direct", ms["direct"], "ms/candidate", dev, None,
                 f"F.conv2d with the n_theta = {case.n_theta} rotated templates; "
                 f"runs {_runs(times['direct'], 1e3 / k)}"),
            _row("matching", f"{label} floor", floor_ms, "ms/candidate", dev, None,
                 f"{floor / 1e6:.4g} MFLOP at the GEMM rate"),
            _row("matching", f"{label} fft/direct", ms["fft"] / ms["direct"], "ratio", dev, None, "same run"),
            _row("matching", f"{label} fft_torch/direct", ms["fft_torch"] / ms["direct"], "ratio", dev, None,
                 "same run"),
            _row("matching", f"{label} fft/floor", ms["fft"] / floor_ms, "ratio", dev, None, "same run"),
        ]
        if case.name == "vigor":
            match_ms[case.n_theta] = ms["fft"]
            if case.n_theta == 1:
                spectrum_ms = ms["aerial_spectrum"]
    rows.append(_row("matching", "vigor aerial spectrum", spectrum_ms, "ms/aerial", dev, None,
                     "rfft2 of one F_A, paid once per aerial when precomputed"))

    # 3. retrieval
    say(f"retrieval: scale {settings.retrieval_scale} of {settings.retrieval_queries} x {settings.retrieval_refs}")
    ret = measure_retrieval(settings.retrieval_queries, settings.retrieval_refs, settings.retrieval_dim,
                            settings.retrieval_k, settings.retrieval_scale, settings.repeat, settings.seed, device)
    full = ret["queries_full"] / ret["queries"]
    r_s, g_s = _median(ret["retrieve_s"]), _median(ret["gemm_s"])
    sizes = f"{ret['queries']} of {ret['queries_full']} queries x {ret['refs']} refs x {ret['dim']}, k {ret['k']}"
    gemm_tflops = 2.0 * ret["queries"] * ret["refs"] * ret["dim"] / g_s / 1e12
    rows += [
        _row("retrieval", "retrieval (run)", r_s, "s", dev, None, f"{sizes}; runs {_runs(ret['retrieve_s'], 1)}"),
        _row("retrieval", "chunked GEMM (run)", g_s, "s", dev, None,
             f"{ret['block_rows']} query rows per block, {gemm_tflops:.3g} TFLOP/s; runs {_runs(ret['gemm_s'], 1)}"),
        _row("retrieval", "retrieval/GEMM", r_s / g_s, "ratio", dev, None, "same run"),
        _row("retrieval", "retrieval, all queries (linear)", r_s * full, "s", dev, None,
             f"run x {full:.4g} = {ret['queries_full']} / {ret['queries']}"),
        _row("retrieval", "GEMM, all queries (linear)", g_s * full, "s", dev, None, f"run x {full:.4g}"),
        _row("retrieval", "peak memory above the embeddings", ret["peak_extra_bytes"] / MB, "MB", dev, None,
             f"{ret['memory_source']}; embeddings {ret['embeddings_bytes'] / MB:.0f} MB; a full score matrix "
             f"would be {ret['queries_full'] * ret['refs'] * 4 / MB:.0f} MB"),
    ]

    # 4. training
    for size in settings.train_sizes:
        cfg = configs[size]
        for stage in ("stage1", "stage2"):
            a_px, p_hw = _vigor_sizes(cfg, stage)
            batch = settings.train_batch.get(size) or int(cfg["train"][stage]["batch_size"])
            say(f"training: {stage} at {size} sizes, batch {batch}")
            times = train_step_seconds(stage, cfg, a_px, p_hw, batch, settings.train_steps, device, settings.seed)
            timed = times[1:] or times
            step = _median(timed)
            rows.append(_row("training", f"{stage} {size} sizes", 2 * batch / step, "images/s", dev, None,
                             f"{cfg['model']['backbone']['name']}, aerial {a_px}, panorama {p_hw[0]}x{p_hw[1]}, "
                             f"batch {batch} pairs (2 images each), step {step:.3g} s; steps "
                             f"{_runs(times, 1, '.3g')} s (first = warm-up)"))

    # 5. estimate
    ops = matching_ops_per_km2(PAPER["k"], VIGOR_REFS, SEARCH_REGION_M)
    rows.append(_row("estimate", "matching operations per km^2", ops, "1/km^2", dev, 1.0,
                     f"(1000 m / {SEARCH_REGION_M:g} m)^2 x {PAPER['k']} / {VIGOR_REFS}; the paper: "
                     f"(1000/35)^2 x 0.1 % = {(1000 / 35) ** 2 * 1e-3:.2f} ~ 1"))
    sizes_note = "" if paper_sized else "; quick run: synthetic encoder sizes, not comparable"
    for n_theta in sorted(match_ms):
        est = scalability_estimate(encoder_ms["F_A"], match_ms[n_theta], 1.0, spectrum_ms)
        exact = est["ms_per_km2"] * ops
        formula = (f"1 op x (F_A {encoder_ms['F_A']:.4g} + aerial spectrum {spectrum_ms:.3g} + matching "
                   f"{match_ms[n_theta]:.4g}) ms")
        rows.append(_row("estimate", f"time per km^2, n_theta={n_theta}", est["ms_per_km2"], "ms/km^2", dev,
                         PAPER["km2_ms"].get(n_theta),
                         f"{formula}; x {ops:.3f} ops with the exact count: {exact:.4g} ms{sizes_note}"))
        rows.append(_row("estimate", f"US land area, n_theta={n_theta}", est["hours"], "h", dev, PAPER["us_hours"],
                         f"{US_LAND_KM2:.3g} km^2 x {est['ms_per_km2']:.4g} ms; the paper: about 4 h "
                         f"(1.4 .. 1.6 ms -> 3.6 .. 4.1 h){sizes_note}"))
        upper = scalability_estimate(encoder_ms["F_A"], match_ms[n_theta], 1.0, spectrum_ms + encoder_ms["F_B"])
        rows.append(_row("estimate", f"time per km^2 incl. F_B per op, n_theta={n_theta}", upper["ms_per_km2"],
                         "ms/km^2", dev, None,
                         f"upper bound: + F_B {encoder_ms['F_B']:.4g} ms per op ({upper['hours']:.3g} h for the "
                         f"US); F_B is paid per query, not per area, and the paper's 1.4 .. 1.6 ms leave it out"))
    return Results(pd.DataFrame(rows, columns=RUNTIME_COLUMNS), pd.DataFrame(match_rows), machine)


# ------------------------------------------------------------------------------------------ files, table
def write_results(results: Results, out_dir: str | Path) -> list[Path]:
    """runtime.csv, matching.csv and machine.csv in out_dir (each written atomically)."""
    out_dir = Path(out_dir)
    paths = [out_dir / "runtime.csv", out_dir / "matching.csv", out_dir / "machine.csv"]
    write_csv(results.runtime, paths[0])
    write_csv(results.matching, paths[1])
    write_csv(pd.DataFrame(sorted(results.machine.items()), columns=["key", "value"]), paths[2])
    return paths


def read_results(out_dir: str | Path) -> Results:
    """The files `write_results` wrote; a missing file or column raises DataError naming it."""
    out_dir = Path(out_dir)
    frames = {}
    for name, columns in (("runtime", RUNTIME_COLUMNS), ("matching", ["case", "method", "ms_per_candidate"]),
                          ("machine", ["key", "value"])):
        path = out_dir / f"{name}.csv"
        if not path.is_file():
            raise DataError("benchmark result missing (run benchmarks/bench_runtime.py --out-dir first)", path=path)
        frame = pd.read_csv(path, keep_default_na=name != "machine")
        missing = [c for c in columns if c not in frame.columns]
        if missing:
            raise DataError(f"missing column(s) {', '.join(missing)}", path=path, line=1, key=missing[0])
        frames[name] = frame
    frames["runtime"]["notes"] = frames["runtime"]["notes"].fillna("")
    machine = dict(zip(frames["machine"]["key"].astype(str), frames["machine"]["value"].astype(str)))
    return Results(frames["runtime"], frames["matching"], machine)


def _num(value: float, fmt: str = ".4g") -> str:
    return "" if value != value else format(value, fmt)


def _flop_table(matching: pd.DataFrame) -> str:
    rows, nan, methods = [], float("nan"), ("floor", "fft", "fft_torch", "direct")
    for case, part in matching.groupby("case", sort=False):
        by = part.set_index("method")
        floor, fft, fft_torch, direct = (by["ms_per_candidate"].get(m, nan) for m in methods)
        rows.append([case, *(_num(by["gflop_per_candidate"].get(m, nan) * 1e3) for m in methods),
                     _num(floor), _num(fft), _num(fft_torch), _num(direct), _num(fft / floor, ".3g"),
                     _num(direct / fft, ".3g"), _num(direct / fft_torch, ".3g")])
    return tabulate(rows, headers=["case", "floor MFLOP", "fft executed MFLOP", "fft_torch executed MFLOP",
                                   "direct MFLOP", "floor ms", "fft ms", "fft_torch ms", "direct ms", "fft/floor",
                                   "direct/fft", "direct/fft_torch"],
                    tablefmt="github", disable_numparse=True)


def render_markdown(results: Results, rule_times: pd.DataFrame | None, bench_dir: str | Path) -> str:
    """tables/runtime.md: one table per section, the FLOP floors, the machine, the default run's rule times."""
    m = results.machine
    device = m.get("gpu", "CPU") if m.get("device") == "cuda" else "CPU"
    quick = m.get("setting_quick") == "True"
    out = ["# Runtime and scalability", "",
           f"Measured on {device} ({describe_cpu(m)}; {m.get('torch_threads', '?')} "
           f"torch threads, torch {m.get('torch', '?')}); the paper's numbers are from one Nvidia H100. "
           "Times are medians of alternating repeats; the machine may be shared, so compare ratios measured "
           "in the same run." + (" **Quick run: reduced sizes, not the paper's.**" if quick else ""), ""]
    runtime = results.runtime
    for section, title in SECTIONS.items():
        part = runtime[runtime.section == section]
        if part.empty:
            continue
        table = [[r.name, _num(r.value), r.unit, _num(r.paper_value), _num(r.ratio, ".3g"), r.notes]
                 for r in part.itertuples()]
        out += [f"## {title}", "", tabulate(table, headers=["measurement", "ours", "unit", "paper",
                                                             "ours/paper", "notes"],
                                            tablefmt="github", disable_numparse=True), ""]
        if section == "matching" and not results.matching.empty:
            out += ["### FLOP floors", "",
                    "Floor: the real flops the Fourier method cannot avoid per candidate, divided by the float32 "
                    "GEMM rate measured in this run: the channel contraction, 8 c flops (one complex "
                    "multiply-add) per frequency over n (n/2 + 1) frequencies of the n x n FFT grid for each "
                    "slice, or for each pair of slices 180 degrees apart when n_theta is even (their spectra "
                    "are conjugates up to a phase), plus the inverse FFTs at 5 M log2 M flops per complex "
                    "length-M transform (n/2 + 1 column transforms per rotation, then n_t real row transforms "
                    "at half that); the per-query template FFTs are left out. The inner-product path (n_t = 1) "
                    "counts 2 c l_B^2 n_theta, direct correlation 2 c l_B^2 (l_A - l_B + 1)^2 n_theta. "
                    "'executed' counts the multiply-adds each implementation runs, padding included "
                    "(benchmarks/bench_matching.py); 'fft' is what evaluation runs (the fused kernel on the "
                    "CPU for n_theta >= 4), 'fft_torch' the PyTorch path.", "",
                    _flop_table(results.matching), ""]
        if section == "estimate":
            out += ["ms per km^2 = ops per km^2 x (F_A + aerial spectrum + matching per candidate), with the "
                    "paper's ops ~ 1 (aerial embedding maps not precomputed; F_B is computed once per query). "
                    f"Hours = ms per km^2 x {US_LAND_KM2:.3g} km^2 (land area of the United States, CIA World "
                    "Factbook: 9,147,593 km^2) / 3.6e6. The paper: 1.4 .. 1.6 ms per km^2, about 4 hours.", ""]
    out += ["## Default run: wall time per rule", ""]
    if rule_times is None:
        out += [tabulate([[f"{bench_dir} absent or empty: no per-rule times (they appear after "
                           "`snakemake -j2 tables`)"]], headers=["note"], tablefmt="github"), ""]
    else:
        table = [[r.rule, int(r.jobs), _num(r.wall_s, ".1f"), _hms(r.wall_s), _num(r.cpu_s, ".1f"),
                  _num(r.max_rss_mb, ".0f")] for r in rule_times.itertuples()]
        out += [f"Sums of Snakemake's benchmark files in {bench_dir} (one per job); with parallel jobs the "
                "total exceeds the run's elapsed time.", "",
                tabulate(table, headers=["rule", "jobs", "wall s", "h:m:s", "cpu s", "max RSS MB"],
                         tablefmt="github", disable_numparse=True), ""]
    out += ["## Machine", "", tabulate(sorted(m.items()), headers=["key", "value"], tablefmt="github",
                                       disable_numparse=True), ""]
    return "\n".join(out)
