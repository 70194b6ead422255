"""Reranking cost of BEV matching: Fourier-domain score volumes vs. direct correlation (F.conv2d), per candidate.

One query against k candidates (default 100) whose aerial spectra are precomputed, at the paper's sizes:
VIGOR (c = 32, l_A = 48, l_B = 19, n_t = 28) and CVUSA / CVACT (c = 32, l_A = l_B = 48, n_t = 1, the
inner-product path), each with n_theta = 1 and 32, float32 on 2 threads. Timed per query, divided by k:
  fft           template_spectrum (rotations + transform of the query's BEV), then correlate_candidates
                with the candidates' indices (gathers their spectra chunk by chunk)
  direct        rotate_templates, gathering the candidates' aerial maps, F.conv2d with all rotated templates, crop
  fft_template  the per-query part of fft alone (included in fft)
The methods alternate --repeat times; the median (and the minimum) wall time is reported, every run is in
the CSV, and so is the median process CPU time (both threads), which other processes on a shared machine
inflate much less. Only ratios measured in the same run are meaningful.

Flops per candidate. Floor: what the Fourier method cannot avoid, divided by the sgemm rate measured in
the same run (one 1024^3 float32 matmul): the channel contraction, 8 c n_theta real flops per frequency
(a complex multiply-add is 8 real flops) over N (N/2 + 1) frequencies, plus inverse FFTs at 5 M log2 M
flops per complex length-M transform, N/2 + 1 column transforms and n_t half-cost real row transforms per
rotation; the per-query template transform is left out. Executed (fft rows): the contraction plus the two
complex GEMMs that synthesise the kept window, 8 n_theta n_t (N/2 + 1) (N + n_t). The inner-product path
counts 2 c l_B^2 n_theta; direct correlation 2 c l_B^2 (l_A - l_B + 1)^2 n_theta.

    python benchmarks/bench_matching.py --csv out.csv
"""
from __future__ import annotations

import os

# Spinning OpenMP threads at each barrier (libgomp's default) steal the time slices of the thread they wait
# for when other processes share the cores; the many small GEMMs then stall for whole scheduler slices.
# Sleeping at barriers keeps both methods' timings reproducible on a shared machine. It must be set before
# torch loads, so only when run as a script (importing this file as a module changes nothing).
if __name__ == "__main__":
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import torch
import torch.nn.functional as F
from tabulate import tabulate

from cbev.io import write_csv
from cbev.malloc import keep_freed_memory
from cbev.models.matching import (aerial_spectrum, correlate_candidates, match_geometry, rotate_templates,
                                  template_spectrum)


@dataclass(frozen=True)
class Case:
    name: str
    c: int
    l_A: int
    l_B: int
    n_t: int
    n_theta: int


CASES = [Case("vigor", 32, 48, 19, 28, 1), Case("vigor", 32, 48, 19, 28, 32),
         Case("cvusa", 32, 48, 48, 1, 1), Case("cvusa", 32, 48, 48, 1, 32)]


def floor_flops(case: Case) -> float:
    """Unavoidable real flops per candidate of the Fourier (or inner-product) method, as counted above."""
    g = match_geometry(case.l_A, case.l_B, case.n_t)
    if g.inner:
        return 2.0 * case.c * case.l_B ** 2 * case.n_theta
    n = g.fft_size
    nx = n // 2 + 1
    contraction = 8.0 * case.c * case.n_theta * n * nx
    ffts = case.n_theta * (nx * 5 * n * math.log2(n) + case.n_t * 2.5 * n * math.log2(n))
    return contraction + ffts


def executed_flops(case: Case) -> float:
    """Real flops per candidate of the GEMMs correlate_candidates runs (contraction, row and column synthesis)."""
    g = match_geometry(case.l_A, case.l_B, case.n_t)
    if g.inner:
        return 2.0 * case.c * case.l_B ** 2 * case.n_theta
    n = g.fft_size
    nx = n // 2 + 1
    return 8.0 * case.n_theta * (case.c * n * nx + case.n_t * n * nx + case.n_t * nx * case.n_t)


def direct_flops(case: Case) -> float:
    return 2.0 * case.c * case.l_B ** 2 * (case.l_A - case.l_B + 1) ** 2 * case.n_theta


def gemm_rate(repeat: int) -> float:
    """Measured float32 GEMM rate (flop/s) on this machine, median of `repeat` 1024^3 products."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    a @ b
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2.0 * 1024 ** 3 / statistics.median(times)


def run_case(case: Case, k: int, database: int, repeat: int, seed: int) -> dict[str, list[float]]:
    """Seconds per query of each method, `repeat` alternating runs."""
    g = torch.Generator().manual_seed(seed)
    f_aerial = torch.randn(database, case.c, case.l_A, case.l_A, generator=g)
    f_bev = torch.randn(1, case.c, case.l_B, case.l_B, generator=g)
    mask = torch.ones(1, 1, case.l_B, case.l_B)
    idx = torch.randperm(database, generator=g)[:k][None]  # (1, K) candidates of the query
    spectra = aerial_spectrum(f_aerial, case.l_B, case.n_t)  # precomputed once per aerial
    geom = match_geometry(case.l_A, case.l_B, case.n_t)

    def fft() -> torch.Tensor:
        tmpl = template_spectrum(f_bev, mask, case.n_theta, case.l_A, case.n_t)
        return correlate_candidates(spectra, tmpl, index=idx)

    def direct() -> torch.Tensor:
        templates, _ = rotate_templates(f_bev, mask, case.n_theta)
        full = F.conv2d(f_aerial[idx[0]], templates[0])
        o = geom.offset
        return full[..., o:o + case.n_t, o:o + case.n_t][None]

    def template_only() -> object:
        return template_spectrum(f_bev, mask, case.n_theta, case.l_A, case.n_t)

    with torch.no_grad():
        ref, out = direct(), fft()  # warm-up and a correctness check of the timed code
        err = (out - ref).abs().max().item() / ref.abs().max().item()
        if err > 1e-4:
            raise RuntimeError(f"{case}: Fourier and direct volumes differ by {err:.2e} (relative)")
        times: dict[str, list[float]] = {}
        for _ in range(repeat):
            for name, fn in (("fft", fft), ("direct", direct), ("fft_template", template_only)):
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                times.setdefault(name, []).append(time.perf_counter() - t0)
                times.setdefault(name + "_cpu", []).append(time.process_time() - c0)
    return times


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=100, help="candidates per query (k)")
    parser.add_argument("--database", type=int, default=200, help="aerials with precomputed spectra")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", help="also write the results here")
    args = parser.parse_args(argv)
    keep_freed_memory()  # large temporaries would page-fault afresh on every call
    torch.set_num_threads(args.threads)

    rate = gemm_rate(args.repeat)
    rows = []
    for case in CASES:
        times = run_case(case, args.candidates, args.database, args.repeat, args.seed)
        med = {name: statistics.median(ts) * 1e3 / args.candidates for name, ts in times.items()}
        best = {name: min(ts) * 1e3 / args.candidates for name, ts in times.items()}
        floor_f = floor_flops(case)
        flops = {"fft": executed_flops(case), "direct": direct_flops(case), "fft_template": float("nan")}
        common = dict(case=f"{case.name} n_theta={case.n_theta}", n_theta=case.n_theta, c=case.c, l_A=case.l_A,
                      l_B=case.l_B, n_t=case.n_t, candidates=args.candidates)
        for method in ("fft", "direct", "fft_template"):
            direct = method == "direct"
            rows.append(dict(common, method=method, ms_per_candidate=med[method], min_ms_per_candidate=best[method],
                             cpu_ms_per_candidate=med[method + "_cpu"], ms_per_query=med[method] * args.candidates,
                             direct_over_fft=med["direct"] / med["fft"] if direct else float("nan"),
                             direct_over_fft_cpu=med["direct_cpu"] / med["fft_cpu"] if direct else float("nan"),
                             gflops_per_candidate=flops[method] / 1e9,
                             runs_ms_per_candidate=" ".join(f"{t * 1e3 / args.candidates:.4g}" for t in times[method])))
        floor_ms = floor_f / rate * 1e3
        rows.append(dict(common, method="floor", ms_per_candidate=floor_ms, min_ms_per_candidate=floor_ms,
                         cpu_ms_per_candidate=float("nan"), ms_per_query=floor_ms * args.candidates,
                         direct_over_fft=float("nan"), direct_over_fft_cpu=float("nan"),
                         gflops_per_candidate=floor_f / 1e9, runs_ms_per_candidate=""))
    frame = pd.DataFrame(rows)
    shown = frame[["case", "method", "ms_per_candidate", "min_ms_per_candidate", "cpu_ms_per_candidate",
                   "direct_over_fft", "direct_over_fft_cpu", "gflops_per_candidate"]]
    load = open("/proc/loadavg").read().split()[0] if Path("/proc/loadavg").exists() else "?"
    print(f"float32, {args.threads} threads, k = {args.candidates} candidates, median (and min) of {args.repeat} "
          f"alternating runs; sgemm {rate / 1e9:.1f} GFLOP/s measured now (floor = counted flops / this rate); "
          f"load average {load}")
    print("fft = template spectrum + candidate gather + correlate, per query / k; fft_template = its per-query part; "
          "cpu = process CPU time; gflops = executed (fft, direct) or counted floor")
    print(tabulate(shown, headers="keys", tablefmt="github", showindex=False, floatfmt=".4g"))
    if args.csv:
        write_csv(frame, args.csv)


if __name__ == "__main__":
    main()
