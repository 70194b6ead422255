"""Stage-1 retrieval's benchmark pieces: unit-vector embeddings, the plain chunked GEMM it is compared
with, a per-step breakdown and the process's peak resident memory (benchmarks/bench_retrieval.py and
cbev.bench.runtime use them)."""
from __future__ import annotations

import threading
import time

import psutil
import torch

from cbev.eval.retrieval import _block_topk, _count_greater_inplace

MB = 2**20


def _status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


class PeakRSS:
    """Peak resident set size during a block: the kernel's VmHWM after a reset, else a 20 ms sampler.

    The sampler is only a fallback: on 2 cores its wake-ups would slow the timed threads.
    """

    def __enter__(self) -> "PeakRSS":
        self.start = psutil.Process().memory_info().rss
        try:  # writing 5 resets VmHWM to the current RSS (Linux >= 4.0)
            with open("/proc/self/clear_refs", "w") as handle:
                handle.write("5")
            self.kernel = _status_kb("VmHWM") is not None
        except OSError:
            self.kernel = False
        self.sampled = self.start
        self._stop = threading.Event()
        self._thread = None if self.kernel else threading.Thread(target=self._sample, daemon=True)
        if self._thread is not None:
            self._thread.start()
        return self

    def _sample(self) -> None:
        process = psutil.Process()
        while not self._stop.wait(0.02):
            self.sampled = max(self.sampled, process.memory_info().rss)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak = _status_kb("VmHWM") * 1024 if self.kernel else self.sampled


def unit_vectors(n: int, dim: int, generator: torch.Generator) -> torch.Tensor:
    out = torch.randn(n, dim, generator=generator)
    return out.div_(out.norm(dim=1, keepdim=True))


def chunked_gemm(queries: torch.Tensor, references: torch.Tensor, rows: int) -> float:
    """Seconds for Q x R scores computed block by block into one reused buffer, nothing else."""
    block = torch.empty(rows * references.shape[0])
    start = time.perf_counter()
    for q0 in range(0, queries.shape[0], rows):
        q = queries[q0:q0 + rows]
        torch.mm(q, references.T, out=block[:q.shape[0] * references.shape[0]].view(q.shape[0], -1))
    return time.perf_counter() - start


def breakdown(queries: torch.Tensor, references: torch.Tensor, rows: int, k: int) -> dict[str, float]:
    """Seconds of each step on one block of `rows` queries (GEMM, top-k, rank count)."""
    q = queries[:rows]
    scores = torch.empty(q.shape[0], references.shape[0])
    t0 = time.perf_counter()
    torch.mm(q, references.T, out=scores)
    t1 = time.perf_counter()
    _block_topk(scores, k, fallback_rows=rows)
    t2 = time.perf_counter()
    _count_greater_inplace(scores, scores[:, 0].clone())
    t3 = time.perf_counter()
    return {"block_rows": q.shape[0], "block_gemm_s": t1 - t0, "block_topk_s": t2 - t1, "block_rank_s": t3 - t2}


