"""The fused CPU matching kernel: the PyTorch path as its reference, when it is used, how it is built."""
from __future__ import annotations

import math
import shutil
import sys
import warnings

import pytest
import torch

from cbev.models import matching, native_matching
from cbev.models.matching import (aerial_spectrum, correlate_candidates, correlate_pairwise, score_volume,
                                  score_volume_pairwise, template_spectrum)


# Tests of the kernel itself need a compiler to build it (CI has one); without one, matching falls back to the
# PyTorch path, which the fallback tests below check.
needs_compiler = pytest.mark.skipif(native_matching.compiler() is None, reason="no C++ compiler to build the kernel")


def _maps(seed: int, q: int, a: int, c: int, l_A: int, l_B: int):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(a, c, l_A, l_A, generator=g), torch.randn(q, c, l_B, l_B, generator=g),
            (torch.rand(q, 1, l_B, l_B, generator=g) > 0.3).float())


@needs_compiler
@pytest.mark.parametrize("l_A,l_B,n_t,n_theta,c", [
    (48, 19, 28, 32, 8),   # the paper's VIGOR geometry (fewer channels): 180-degree pairs
    (20, 8, 9, 32, 3),     # pairs with an even template and odd n_t
    (24, 9, 8, 16, 5),     # the synthetic default's geometry, all slices contracted
    (40, 6, 33, 3, 2),     # three output vectors per row, odd n_theta
    (30, 7, 12, 20, 3),    # two vectors of slices, all contracted
    (26, 6, 10, 48, 2),    # three vectors of slices (48 is not a multiple of 32: no pairing)
    (70, 5, 64, 64, 2),    # the largest sizes: four vectors of output columns and of paired slices
    (60, 4, 52, 7, 2),     # four output vectors, the last one partial
])
def test_native_equals_torch_path(l_A, l_B, n_t, n_theta, c):
    f_aerial, f_bev, mask = _maps(0, 3, 7, c, l_A, l_B)
    spectra = aerial_spectrum(f_aerial, l_B, n_t)
    native = template_spectrum(f_bev, mask, n_theta, l_A, n_t, kernel="native")
    gemm = template_spectrum(f_bev, mask, n_theta, l_A, n_t, kernel="torch")
    assert native.native is not None and native.native.half == (n_theta % 32 == 0) and gemm.native is None
    idx = torch.tensor([[6, 0, 2, 2, 5], [1, 3, 4, 0, 6], [5, 5, 5, 1, 2]])
    for out, ref in ((correlate_candidates(spectra, native, index=idx), correlate_candidates(spectra, gemm, index=idx)),
                     (correlate_candidates(spectra[idx], native), correlate_candidates(spectra[idx], gemm)),
                     (correlate_pairwise(spectra, native), correlate_pairwise(spectra, gemm))):
        torch.testing.assert_close(out, ref, rtol=0, atol=2e-6 * ref.abs().max().item())


@needs_compiler
@pytest.mark.parametrize("n_theta", [32, 12])  # paired and unpaired slices
def test_results_do_not_depend_on_the_thread_count(n_theta):
    f_aerial, f_bev, mask = _maps(1, 2, 9, 4, 30, 11)
    threads = torch.get_num_threads()
    try:
        out = []
        for n in (1, 2, 3):
            torch.set_num_threads(n)
            out.append(score_volume_pairwise(f_aerial, f_bev, mask, n_theta, 12, kernel="native"))
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(o, out[0]) for o in out[1:])


@needs_compiler
@pytest.mark.skipif(not sys.platform.startswith("linux") or "OpenMP" not in torch.__config__.parallel_info(),
                    reason="reads /proc/self/maps; needs a PyTorch built with OpenMP")
def test_the_kernel_shares_torchs_openmp_runtime():
    # One libgomp in the process: the kernel's threads are PyTorch's threads, not a second pool.
    native_matching.library()
    with open("/proc/self/maps") as f:
        runtimes = {line.split()[-1] for line in f if "libgomp" in line or "libomp" in line or "libiomp" in line}
    assert len(runtimes) == 1, runtimes


@needs_compiler
def test_default_dtype_does_not_reach_the_kernel():
    # The kernel reads float32: constants and outputs are float32 whatever the default dtype.
    f_aerial, f_bev, mask = _maps(6, 2, 3, 3, 20, 7)
    ref = score_volume_pairwise(f_aerial, f_bev, mask, 8, 9, kernel="torch")
    default = torch.get_default_dtype()
    matching._native_constants.cache_clear()
    matching._native_dft.cache_clear()
    try:
        torch.set_default_dtype(torch.float64)
        out = score_volume_pairwise(f_aerial, f_bev, mask, 8, 9, kernel="native")
    finally:
        torch.set_default_dtype(default)
        matching._native_constants.cache_clear()
        matching._native_dft.cache_clear()
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, ref, rtol=0, atol=2e-6 * ref.abs().max().item())


@needs_compiler
@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:FutureWarning")  # inside torch's dual_level
def test_forward_mode_gradients_keep_the_pytorch_path(monkeypatch):
    from torch.autograd import forward_ad
    monkeypatch.setattr(native_matching, "wide_vectors", lambda: True)  # a CPU with AVX-512
    f_aerial, f_bev, mask = _maps(7, 1, 2, 2, 16, 5)
    g = matching.match_geometry(16, 5, 6)
    with torch.no_grad(), forward_ad.dual_level():
        # (grid_sample, which rotates the templates, has no forward-mode derivative in PyTorch: only the
        # decision is checked on the template side.)
        dual = forward_ad.make_dual(f_bev, torch.ones_like(f_bev))
        assert not matching.use_native("auto", g, 8, torch.float32, torch.device("cpu"), dual, mask)
        assert matching.use_native("auto", g, 8, torch.float32, torch.device("cpu"), f_bev, mask)
        a = forward_ad.make_dual(f_aerial[:1], torch.ones_like(f_aerial[:1]))
        vol = score_volume(a, f_bev[:1], mask[:1], 8, 6)
        tangent = forward_ad.unpack_dual(vol).tangent
        assert tangent is not None and tangent.abs().sum() > 0


@needs_compiler
def test_auto_uses_the_kernel_only_without_gradients(monkeypatch):
    monkeypatch.setattr(native_matching, "wide_vectors", lambda: True)  # a CPU with AVX-512
    f_aerial, f_bev, mask = _maps(2, 2, 2, 3, 16, 5)
    with torch.no_grad():
        assert template_spectrum(f_bev, mask, 8, 16, 6).native is not None
    b = f_bev.clone().requires_grad_()
    assert template_spectrum(b, mask, 8, 16, 6).native is None
    a = f_aerial.clone().requires_grad_()
    score_volume(a, f_bev, mask, 8, 6).sum().backward()  # the aerial side alone needs the gradient
    assert a.grad is not None and a.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="no backward"):
        template_spectrum(b, mask, 8, 16, 6, kernel="native")
    with pytest.raises(ValueError, match="record no gradient"):
        correlate_pairwise(aerial_spectrum(a, 5, 6), template_spectrum(f_bev, mask, 8, 16, 6, kernel="native"))
    # Sizes it is not built for, other dtypes and the inner-product case go to the PyTorch path.
    assert template_spectrum(f_bev, mask, 65, 16, 6).native is None
    assert template_spectrum(f_bev, mask, 2, 16, 6).native is None  # few slices: the PyTorch path is faster
    assert template_spectrum(f_bev, mask, 2, 16, 6, kernel="native").native is not None
    assert template_spectrum(f_bev.double(), mask, 8, 16, 6).native is None
    assert template_spectrum(f_bev, mask, 8, 16, 1).native is None
    with pytest.raises(ValueError, match="n_theta and n_t up to 64"):
        template_spectrum(f_bev, mask, 65, 16, 6, kernel="native")
    with pytest.raises(ValueError, match="must be 'auto', 'native' or 'torch'"):
        template_spectrum(f_bev, mask, 8, 16, 6, kernel="fast")


@needs_compiler
def test_native_templates_need_cpu_float32_spectra_and_valid_indices():
    f_aerial, f_bev, mask = _maps(3, 1, 2, 2, 12, 5)
    tmpl = template_spectrum(f_bev, mask, 4, 12, 4, kernel="native")
    with pytest.raises(ValueError, match="complex64 aerial spectra on the CPU"):
        correlate_pairwise(aerial_spectrum(f_aerial.double(), 5, 4), tmpl)
    # The kernel reads through the indices unchecked: out-of-range ones stop before it, as in the PyTorch path.
    spectra = aerial_spectrum(f_aerial, 5, 4)
    for bad in ([[0, 2]], [[-1, 0]]):
        with pytest.raises(IndexError, match="aerial_index reaches"):
            correlate_candidates(spectra, tmpl, index=torch.tensor(bad))


def test_cbev_native_0_turns_the_kernel_off(monkeypatch):
    _, f_bev, mask = _maps(4, 1, 1, 2, 12, 5)
    monkeypatch.setenv("CBEV_NATIVE", "0")
    assert template_spectrum(f_bev, mask, 4, 12, 4).native is None
    monkeypatch.setenv("CBEV_NATIVE", "yes")
    with pytest.raises(ValueError, match="CBEV_NATIVE"):
        template_spectrum(f_bev, mask, 4, 12, 4)


@pytest.fixture
def fresh_build(monkeypatch, tmp_path):
    """A private cache and no loaded library; the real one is restored afterwards."""
    monkeypatch.setenv("CBEV_CACHE_DIR", str(tmp_path))
    native_matching._load.cache_clear()
    native_matching._warn_once.cache_clear()
    yield tmp_path
    native_matching._load.cache_clear()
    native_matching._warn_once.cache_clear()


@needs_compiler
def test_build_is_cached_and_leaves_no_temporaries(fresh_build):
    lib = native_matching.build()
    assert lib.parent == fresh_build / "native" and lib.stat().st_size > 0
    mtime = lib.stat().st_mtime_ns
    assert native_matching.build() == lib and lib.stat().st_mtime_ns == mtime
    assert [p.name for p in lib.parent.iterdir()] == [lib.name]


@needs_compiler
def test_a_cached_library_that_does_not_load_is_rebuilt(fresh_build):
    lib = native_matching.build()
    lib.write_bytes(b"not a shared library")
    native_matching._load.cache_clear()
    assert native_matching.library() is not None
    assert lib.read_bytes()[:4] == b"\x7fELF"


def test_cxx_may_hold_a_command(monkeypatch):
    monkeypatch.setenv("CXX", "true --some-flag")
    assert native_matching.compiler() == [shutil.which("true"), "--some-flag"]
    monkeypatch.setenv("CXX", "no-such-compiler-here")
    assert native_matching.compiler() is None
    with pytest.raises(native_matching.NativeUnavailable, match="CXX = 'no-such-compiler-here' is not a program"):
        native_matching.build()


def test_cxx_with_an_unbalanced_quote_falls_back(fresh_build, monkeypatch):
    monkeypatch.setattr(native_matching, "wide_vectors", lambda: True)  # where "auto" would build it
    monkeypatch.setenv("CXX", "g++ '-O2")
    assert native_matching.compiler() is None
    with pytest.warns(RuntimeWarning, match="PyTorch path"):
        assert not native_matching.enabled()  # auto: a warning, never a crash


def test_a_compiler_that_writes_nothing_installs_nothing(fresh_build, monkeypatch):
    monkeypatch.setenv("CXX", "true")  # exits 0, writes no library
    with pytest.raises(native_matching.NativeUnavailable, match="exited 0 .* wrote no shared library"):
        native_matching.build()
    assert list((fresh_build / "native").iterdir()) == []


@needs_compiler
def test_a_cache_that_others_can_write_is_refused(fresh_build):
    lib = native_matching.build()
    assert native_matching.build() == lib  # the control: our own 0600 library in our 0700 folder
    lib.chmod(0o666)
    with pytest.raises(native_matching.NativeUnavailable, match="refusing the kernel cache .* mode 666"):
        native_matching.build()
    lib.chmod(0o600)
    lib.parent.chmod(0o777)  # a folder where anyone could swap the file
    with pytest.raises(native_matching.NativeUnavailable, match="refusing the kernel cache"):
        native_matching.build()
    lib.parent.chmod(0o700)


def test_a_failing_compiler_falls_back_with_one_warning(fresh_build, monkeypatch):
    monkeypatch.setattr(native_matching, "wide_vectors", lambda: True)  # where "auto" would build it
    _, f_bev, mask = _maps(5, 1, 1, 2, 12, 5)
    monkeypatch.setenv("CXX", "false")  # a compiler that always fails
    with pytest.warns(RuntimeWarning, match="PyTorch path") as record:
        assert template_spectrum(f_bev, mask, 4, 12, 4).native is None
        assert template_spectrum(f_bev, mask, 4, 12, 4).native is None
    assert len([w for w in record if "PyTorch path" in str(w.message)]) == 1
    assert list((fresh_build / "native").iterdir()) == []  # no half-written library
    monkeypatch.setenv("CBEV_NATIVE", "1")
    with pytest.raises(native_matching.NativeUnavailable, match="false failed on .*match_kernel.cpp"):
        template_spectrum(f_bev, mask, 4, 12, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(native_matching.NativeUnavailable):
            template_spectrum(f_bev, mask, 4, 12, 4, kernel="native")


def test_native_constants_follow_the_inverse_matrices():
    # The kernel's padded planar constants hold the PyTorch path's partial inverse DFT matrices.
    rows, cols, phase = matching._native_constants(46, 19, 28)
    e, g = matching._inverse_matrices(46, 28, torch.complex64, torch.device("cpu"))
    assert rows.shape == (2, 28, 46) and cols.shape == (2, 24, 32) and phase.shape == (24, 46, 2)
    assert rows.dtype == cols.dtype == phase.dtype == torch.float32
    # The half-mode phase w = exp(2 pi i (ky + kx)(l_B - 1) / n), stored (kx, ky, re/im).
    kx, ky = 5, 17
    angle = 2 * math.pi * (ky + kx) * 18 / 46
    assert abs(complex(*phase[kx, ky].tolist()) - complex(math.cos(angle), math.sin(angle))) < 1e-6
    torch.testing.assert_close(torch.complex(rows[0], rows[1]), e)
    torch.testing.assert_close(torch.complex(cols[0, :, :28], -cols[1, :, :28]), g)
    assert cols[:, :, 28:].abs().max() == 0


@needs_compiler
def test_auto_keeps_the_pytorch_path_without_avx512_unless_forced(monkeypatch):
    _, f_bev, mask = _maps(4, 1, 1, 2, 12, 5)
    monkeypatch.setattr(native_matching, "wide_vectors", lambda: False)
    with torch.no_grad():
        assert template_spectrum(f_bev, mask, 8, 12, 4).native is None
        monkeypatch.setenv("CBEV_NATIVE", "1")
        assert template_spectrum(f_bev, mask, 8, 12, 4).native is not None
