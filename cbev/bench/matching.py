"""BEV matching cost per candidate: the cases at the paper's sizes, FLOP counts, and the timed methods.

What benchmarks/bench_matching.py runs and cbev.bench.runtime reuses. Flops per candidate. Floor: what the
Fourier method cannot avoid (the channel contraction, 8 c flops per frequency over N (N/2 + 1)
frequencies for each slice, or for each pair of slices 180 degrees apart when n_theta is even, plus
inverse FFTs at 5 M log2 M flops per complex length-M transform, N/2 + 1 column transforms and n_t
half-cost real row transforms per slice; the per-query template transform left out). Executed: the
multiply-adds the implementation runs, padding included. The inner-product path counts 2 c l_B^2 n_theta;
direct correlation 2 c l_B^2 (l_A - l_B + 1)^2 n_theta.
"""
from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from cbev.models import native_matching
from cbev.models.matching import (aerial_spectrum, correlate_candidates, match_geometry, rotate_templates,
                                  template_spectrum, use_native)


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
    contracted = case.n_theta // 2 if case.n_theta % 2 == 0 else case.n_theta
    contraction = 8.0 * case.c * contracted * n * nx
    ffts = case.n_theta * (nx * 5 * n * math.log2(n) + case.n_t * 2.5 * n * math.log2(n))
    return contraction + ffts


def _pad(x: int, to: int) -> int:
    return -(-x // to) * to


def executed_flops(case: Case, native: bool) -> float:
    """Real flops per candidate that correlate_candidates executes (padding included), fused kernel or not."""
    g = match_geometry(case.l_A, case.l_B, case.n_t)
    if g.inner:
        return 2.0 * case.c * case.l_B ** 2 * case.n_theta
    n, nt = g.fft_size, case.n_t
    nx = n // 2 + 1
    if not native:
        return 8.0 * case.n_theta * (case.c * n * nx + nt * n * nx + nt * nx * nt)
    half = native_matching.half_mode(case.n_theta)
    columns = case.n_theta if half else _pad(case.n_theta, 16)  # product columns of the kernel
    contracted = columns // 2 if half else columns
    return (8.0 * case.c * contracted * n * nx + 8.0 * columns * _pad(nt, 4) * n * nx
            + 4.0 * _pad(case.n_theta, 8) * nt * nx * _pad(nt, 16))


def uses_native(case: Case) -> bool:
    """Whether `fft` (template_spectrum's default kernel) runs the fused kernel for this case on the CPU."""
    geometry = match_geometry(case.l_A, case.l_B, case.n_t)
    return use_native("auto", geometry, case.n_theta, torch.float32, torch.device("cpu"))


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

    def fft_torch() -> torch.Tensor:
        tmpl = template_spectrum(f_bev, mask, case.n_theta, case.l_A, case.n_t, kernel="torch")
        return correlate_candidates(spectra, tmpl, index=idx)

    def direct() -> torch.Tensor:
        templates, _ = rotate_templates(f_bev, mask, case.n_theta)
        full = F.conv2d(f_aerial[idx[0]], templates[0])
        o = geom.offset
        return full[..., o:o + case.n_t, o:o + case.n_t][None]

    def template_only() -> object:
        return template_spectrum(f_bev, mask, case.n_theta, case.l_A, case.n_t)

    with torch.no_grad():
        ref = direct()
        for fn in (fft, fft_torch):  # warm-up and a correctness check of the timed code
            err = (fn() - ref).abs().max().item() / ref.abs().max().item()
            if err > 1e-4:
                raise RuntimeError(f"{case}: {fn.__name__} and direct volumes differ by {err:.2e} (relative)")
        times: dict[str, list[float]] = {}
        for _ in range(repeat):
            for name, fn in (("fft", fft), ("fft_torch", fft_torch), ("direct", direct),
                             ("fft_template", template_only)):
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                times.setdefault(name, []).append(time.perf_counter() - t0)
                times.setdefault(name + "_cpu", []).append(time.process_time() - c0)
    return times


