"""Reranking cost of BEV matching: Fourier-domain score volumes vs. direct correlation (F.conv2d), per candidate.

One query against k candidates (default 100) whose aerial spectra are precomputed, at the paper's sizes:
VIGOR (c = 32, l_A = 48, l_B = 19, n_t = 28) and CVUSA / CVACT (c = 32, l_A = l_B = 48, n_t = 1, the
inner-product path), each with n_theta = 1 and 32, float32 on 2 threads. Timed per query, divided by k:
  fft           template_spectrum (rotations + transform of the query's BEV), then correlate_candidates
                with the candidates' indices: what evaluation runs (the fused kernel where it is available)
  fft_torch     the same through the PyTorch path (batched GEMMs; what training and GPUs run)
  direct        rotate_templates, gathering the candidates' aerial maps, F.conv2d with all rotated templates, crop
  fft_template  the per-query part of fft alone (included in fft)
The methods alternate --repeat times; the median (and the minimum) wall time is reported, every run is in
the CSV, and so is the median process CPU time (all threads), which other processes on a shared machine
inflate much less. Only ratios measured in the same run are meaningful.

Flops per candidate. Floor: what the Fourier method cannot avoid, divided by the sgemm rate measured in
the same run (one 1024^3 float32 matmul): the channel contraction, 8 c flops (a complex multiply-add) per
frequency over N (N/2 + 1) frequencies for each slice, or for each pair of slices 180 degrees apart when
n_theta is even (a turned real template's spectrum is the conjugate of the unturned one's, up to a phase),
plus inverse FFTs at 5 M log2 M flops per complex length-M transform, N/2 + 1 column transforms and n_t
half-cost real row transforms per slice; the per-query template transform is left out. Executed: the
multiply-adds the implementation runs, padding included (fused kernel: contraction, n_t-row synthesis,
column synthesis; PyTorch path: the contraction GEMM and the two complex GEMMs of the kept window,
8 n_theta n_t (N/2 + 1) (N + n_t)). The inner-product path counts 2 c l_B^2 n_theta; direct correlation
2 c l_B^2 (l_A - l_B + 1)^2 n_theta.

    python benchmarks/bench_matching.py --csv out.csv
"""
from __future__ import annotations

import os

# Spinning OpenMP threads at each barrier (libgomp's default) steal the time slices of the thread they wait
# for when other processes share the cores; the many small GEMMs then stall for whole scheduler slices.
# Sleeping at barriers keeps both methods' timings reproducible on a shared machine. It must be set before
# torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import statistics  # noqa: E402
from pathlib import Path  # noqa: E402

import pandas as pd  # noqa: E402
import torch  # noqa: E402
from tabulate import tabulate  # noqa: E402

from cbev.bench.matching import (CASES, direct_flops, executed_flops, floor_flops, gemm_rate,  # noqa: E402
                                 run_case, uses_native)
from cbev.host import describe_cpu  # noqa: E402
from cbev.io import write_csv  # noqa: E402
from cbev.malloc import keep_freed_memory  # noqa: E402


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
    host = describe_cpu()
    for case in CASES:
        times = run_case(case, args.candidates, args.database, args.repeat, args.seed)
        med = {name: statistics.median(ts) * 1e3 / args.candidates for name, ts in times.items()}
        best = {name: min(ts) * 1e3 / args.candidates for name, ts in times.items()}
        floor_f = floor_flops(case)
        native = uses_native(case)
        flops = {"fft": executed_flops(case, native), "fft_torch": executed_flops(case, False),
                 "direct": direct_flops(case), "fft_template": float("nan")}
        common = dict(case=f"{case.name} n_theta={case.n_theta}", n_theta=case.n_theta, c=case.c, l_A=case.l_A,
                      l_B=case.l_B, n_t=case.n_t, candidates=args.candidates, host=host)
        for method in ("fft", "fft_torch", "direct", "fft_template"):
            timed = method in ("fft", "fft_torch")
            rows.append(dict(common, method=method, kernel=("native" if native else "torch") if method == "fft"
                             else "torch" if method == "fft_torch" else "",
                             ms_per_candidate=med[method], min_ms_per_candidate=best[method],
                             cpu_ms_per_candidate=med[method + "_cpu"], ms_per_query=med[method] * args.candidates,
                             direct_over=med["direct"] / med[method] if timed else float("nan"),
                             direct_over_cpu=med["direct_cpu"] / med[method + "_cpu"] if timed else float("nan"),
                             gflops_per_candidate=flops[method] / 1e9,
                             runs_ms_per_candidate=" ".join(f"{t * 1e3 / args.candidates:.4g}" for t in times[method])))
        floor_ms = floor_f / rate * 1e3
        rows.append(dict(common, method="floor", kernel="", ms_per_candidate=floor_ms, min_ms_per_candidate=floor_ms,
                         cpu_ms_per_candidate=float("nan"), ms_per_query=floor_ms * args.candidates,
                         direct_over=float("nan"), direct_over_cpu=float("nan"),
                         gflops_per_candidate=floor_f / 1e9, runs_ms_per_candidate=""))
    frame = pd.DataFrame(rows)
    shown = frame[["case", "method", "kernel", "ms_per_candidate", "min_ms_per_candidate", "cpu_ms_per_candidate",
                   "direct_over", "direct_over_cpu", "gflops_per_candidate"]]
    load = open("/proc/loadavg").read().split()[0] if Path("/proc/loadavg").exists() else "?"
    print(f"float32, {args.threads} threads, k = {args.candidates} candidates, median (and min) of {args.repeat} "
          f"alternating runs; sgemm {rate / 1e9:.1f} GFLOP/s measured now (floor = counted flops / this rate); "
          f"load average {load}")
    print(f"host: {host}")
    print("fft = template spectrum + correlate with the candidates' indices, per query / k (kernel: fused native "
          "kernel or PyTorch path); fft_torch = the same on the PyTorch path; fft_template = the per-query part; "
          "direct_over = direct time / this method's; cpu = process CPU time; gflops = executed or counted floor")
    print(tabulate(shown, headers="keys", tablefmt="github", showindex=False, floatfmt=".4g"))
    if args.csv:
        write_csv(frame, args.csv)


if __name__ == "__main__":
    main()
