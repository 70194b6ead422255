"""Streamed stage-1 retrieval vs. one plain chunked GEMM of the same size, and its peak memory.

Defaults are VIGOR's sizes (52,605 queries, 90,618 references, 1024-D float32 unit vectors) on 2 CPU threads.
--scale keeps that fraction of the queries (the references stay whole, so every block has its real shape);
times are also extrapolated linearly to the full query count. GEMM and retrieval runs alternate --repeat
times and the fastest of each is reported (all runs are listed too). Peak memory is the process's resident-set peak
(VmHWM, reset after the embeddings exist) minus the resident size with the embeddings allocated.

    python benchmarks/bench_retrieval.py --scale 0.1 --csv out.csv
"""
from __future__ import annotations

import argparse
import time

import pandas as pd
import torch
from tabulate import tabulate

from cbev.bench.retrieval import MB, PeakRSS, breakdown, chunked_gemm, unit_vectors
from cbev.eval.retrieval import DEFAULT_MEMORY_BUDGET, choose_chunks, retrieve
from cbev.io import write_csv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=52605)
    parser.add_argument("--refs", type=int, default=90618)
    parser.add_argument("--dim", type=int, default=1024)
    parser.add_argument("--k", type=int, default=100)
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the queries to run")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--budget-mb", type=float, default=DEFAULT_MEMORY_BUDGET / MB)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="alternating runs of each; the fastest is kept")
    parser.add_argument("--csv", help="write the results row to this CSV file")
    args = parser.parse_args()
    if not 0 < args.scale <= 1:
        parser.error("--scale must be in (0, 1]")
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")

    torch.set_num_threads(args.threads)
    generator = torch.Generator().manual_seed(args.seed)
    n_queries = max(1, round(args.queries * args.scale))
    references = unit_vectors(args.refs, args.dim, generator)
    queries = unit_vectors(n_queries, args.dim, generator)
    positives = torch.randint(0, args.refs, (n_queries,), generator=generator)
    embeddings_bytes = (references.numel() + queries.numel()) * 4
    budget = int(args.budget_mb * MB)
    rows, cols = choose_chunks(n_queries, args.refs, 4, budget)

    parts = breakdown(queries, references, rows, args.k)
    # Alternate the two and keep each one's fastest run: the cores are shared, so contention comes and goes.
    gemm_times, retrieve_times, extra = [], [], 0
    for _ in range(args.repeat):
        gemm_times.append(chunked_gemm(queries, references, rows))
        with PeakRSS() as memory:
            start = time.perf_counter()
            retrieve(queries, references, positives, args.k, memory_budget=budget, progress=False)
            retrieve_times.append(time.perf_counter() - start)
        extra = max(extra, memory.peak - memory.start)
    gemm_s, retrieve_s = min(gemm_times), min(retrieve_times)

    full = args.queries / n_queries
    row = {
        "queries_run": n_queries, "queries_full": args.queries, "refs": args.refs, "dim": args.dim, "k": args.k,
        "threads": args.threads, "budget_mb": args.budget_mb, "block_rows": rows, "block_cols": cols,
        "repeat": args.repeat, "retrieve_s": retrieve_s, "gemm_s": gemm_s, "ratio": retrieve_s / gemm_s,
        "retrieve_runs_s": " ".join(f"{t:.3f}" for t in retrieve_times),
        "gemm_runs_s": " ".join(f"{t:.3f}" for t in gemm_times),
        "retrieve_full_s": retrieve_s * full, "gemm_full_s": gemm_s * full,
        "embeddings_mb": embeddings_bytes / MB, "rss_with_embeddings_mb": memory.start / MB,
        "peak_extra_mb": extra / MB, "peak_source": "VmHWM" if memory.kernel else "sampled",
        "brute_force_matrix_mb": args.queries * args.refs * 4 / MB,
        **parts,
    }
    print(tabulate([(key, f"{value:.4g}" if isinstance(value, float) else value) for key, value in row.items()],
                   headers=["quantity", "value"]))
    print(f"\nretrieval / GEMM time: {row['ratio']:.3f}; peak memory above the embeddings: "
          f"{row['peak_extra_mb']:.0f} MB (a full score matrix would be {row['brute_force_matrix_mb']:.0f} MB)")
    if n_queries < args.queries:
        print(f"ran {n_queries} of {args.queries} queries; *_full_s scale the times by {full:.3f}")
    if args.csv:
        write_csv(pd.DataFrame([row]), args.csv)


if __name__ == "__main__":
    main()
