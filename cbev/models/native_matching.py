"""The fused CPU kernel of BEV matching (csrc/match_kernel.cpp): build, load, and the tensors it reads.

The kernel is compiled on first use with the system's C++ compiler (`$CXX`, else g++, c++ or clang++) for
this machine's CPU and cached under `$CBEV_CACHE_DIR` (default `~/.cache/cbev`), keyed by the source, the
command and the CPU, so a cache shared between different machines stays correct. Compilation takes a few
seconds and happens once per cache. Where no compiler works, matching falls back to the PyTorch path with
one warning. `CBEV_NATIVE=0` turns the kernel off; `CBEV_NATIVE=1` makes its absence an error.

It scores (query, aerial) pairs with float32 spectra on the CPU and has no backward: `cbev.models.matching`
uses it only where no gradient is recorded, and is the reference the tests hold it to.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

SOURCE = Path(__file__).with_name("csrc") / "match_kernel.cpp"
_FLAGS = ["-O3", "-march=native", "-ffp-contract=fast", "-fopenmp", "-fPIC", "-shared", "-std=c++17"]
MAX_COLUMNS = 64   # n_theta (padded to 16) and n_t (padded to 16) the kernel is instantiated for
PAIRS_PER_BLOCK = 8  # pairs of one query that share a template column in L2 (fastest measured at paper sizes)
# Below 4 slices the rotations padded to a vector of 16 cost more than the fused loops save (measured at the
# paper's and the synthetic sizes): matching with kernel "auto" then keeps to the PyTorch path.
AUTO_MIN_THETA = 4

__all__ = ["NativeUnavailable", "compiler", "build", "enabled", "library", "supports", "half_mode", "NativeTemplates",
           "native_templates", "pack_dft", "pack_constants", "match_pairs"]


class NativeUnavailable(RuntimeError):
    """The kernel could not be built or loaded (the message says why)."""


def _setting() -> str:
    value = os.environ.get("CBEV_NATIVE", "auto").strip().lower()
    if value not in ("0", "1", "auto"):
        raise ValueError(f"environment variable CBEV_NATIVE = {value!r} must be 0, 1 or auto")
    return value


def cache_dir() -> Path:
    root = os.environ.get("CBEV_CACHE_DIR") or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cbev"
    return Path(root) / "native"


def compiler() -> str | None:
    """The C++ compiler the kernel is built with: $CXX, else the first of g++, c++, clang++ on the PATH."""
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _cpu_key() -> str:
    """What -march=native depends on: the architecture and the CPU's feature flags."""
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    return f"{platform.machine()} {flags.strip()}"


def build(out_dir: Path | None = None) -> Path:
    """Compile the kernel (if not cached) and return the shared library's path; raises NativeUnavailable."""
    cxx = compiler()
    if cxx is None:
        raise NativeUnavailable("no C++ compiler found (set CXX)")
    key = hashlib.sha256("\0".join([SOURCE.read_text(), cxx, *_FLAGS, _cpu_key()]).encode()).hexdigest()[:16]
    out_dir = out_dir or cache_dir()
    lib = out_dir / f"match_kernel-{key}.so"
    if lib.exists():
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=lib.name + ".", suffix=".tmp", dir=out_dir)
    os.close(fd)
    try:
        proc = subprocess.run([cxx, *_FLAGS, str(SOURCE), "-o", tmp], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise NativeUnavailable(f"{cxx} failed on {SOURCE} (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
        os.replace(tmp, lib)  # atomic: concurrent builders each install a complete library
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NativeUnavailable(f"compiling {SOURCE} with {cxx} failed: {exc}") from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


_P, _I64, _I = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int


@functools.lru_cache(maxsize=1)
def _load() -> ctypes.CDLL | NativeUnavailable:
    try:
        lib = ctypes.CDLL(str(build()))
    except (NativeUnavailable, OSError) as exc:
        return exc if isinstance(exc, NativeUnavailable) else NativeUnavailable(str(exc))
    fn = lib.cbev_match_pairs
    fn.argtypes = [_P, _I64, _P, _P, _I64, _P, _I64, _P, _P, _P, _P, _I, _I, _I, _I, _I, _I, _I]
    fn.restype = _I
    fn = lib.cbev_template_spectra
    fn.argtypes = [_P, _I64, _I, _I, _I, _I, _P, _P, _I, _I, _P]
    fn.restype = _I
    return lib


def library() -> ctypes.CDLL:
    """The loaded kernel; raises NativeUnavailable when it cannot be built."""
    lib = _load()
    if isinstance(lib, NativeUnavailable):
        raise lib
    return lib


def enabled() -> bool:
    """Whether matching may use the kernel: CBEV_NATIVE is not 0 and the kernel builds (one warning if not;
    an error under CBEV_NATIVE=1)."""
    setting = _setting()
    if setting == "0":
        return False
    lib = _load()
    if isinstance(lib, NativeUnavailable):
        if setting == "1":
            raise lib
        _warn_once(str(lib))
        return False
    return True


@functools.lru_cache(maxsize=1)
def _warn_once(reason: str) -> None:
    warnings.warn(f"the fused matching kernel is not available, matching uses the PyTorch path: {reason}",
                  RuntimeWarning, stacklevel=3)


def _pad(x: int, to: int) -> int:
    return -(-x // to) * to


def half_mode(n_theta: int) -> bool:
    """180-degree pairs of slices share one contraction (needs n_theta / 2 a multiple of the vector width)."""
    return n_theta % 32 == 0


def supports(n_theta: int, n_t: int) -> bool:
    """Sizes the kernel handles (it holds rotations and output columns in registers, at most 64 each)."""
    return 1 <= n_theta <= MAX_COLUMNS and 1 <= n_t <= MAX_COLUMNS


@dataclass
class NativeTemplates:
    """Template spectra in the kernel's layout: data (Q, nx, 2, n, c, mt) float32 (kx, plane, ky, channel,
    slice), planes Re / Im of conj(t^) (full mode) or of t^ for the first n_theta / 2 slices (half mode)."""

    data: Tensor
    half: bool
    columns: int  # mt

    def __len__(self) -> int:
        return self.data.shape[0]


def native_templates(rot: Tensor, n_theta: int, n: int, dft: tuple[Tensor, Tensor]) -> NativeTemplates:
    """Spectra of rotated templates rot (Q, n_rot, c, l, l) zero-padded to n x n, for the kernel.

    n_rot is n_theta, or n_theta / 2 in half mode; dft = `pack_dft` of the DFT matrices.
    """
    q, n_rot, c, l, _ = rot.shape
    nx, half, mt = n // 2 + 1, half_mode(n_theta), _pad(n_rot, 16)
    ex, ey = dft
    r = rot.detach().to(torch.float32).contiguous()
    out = torch.empty(q, nx, 2, n, c, mt)
    if library().cbev_template_spectra(r.data_ptr(), q, n_rot, c, l, n, ex.data_ptr(), ey.data_ptr(), mt,
                                       int(half), out.data_ptr()):
        raise ValueError(f"the template kernel does not support {n_rot} slices padded to {mt}")
    return NativeTemplates(out, half, mt)


def pack_dft(ex: Tensor, ey: Tensor) -> tuple[Tensor, Tensor]:
    """The template kernel's DFT matrices from exp(+2 pi i k x / n), ex (n // 2 + 1, l) and ey (n, l)
    (complex): planar (2, nx, l) and (2, n padded to 4, l), the padding zero."""
    n, l = ey.shape
    ey_pad = torch.zeros(2, _pad(n, 4), l)
    ey_pad[0, :n], ey_pad[1, :n] = ey.real, ey.imag
    return torch.stack([ex.real, ex.imag]).to(torch.float32).contiguous(), ey_pad


def pack_constants(e: Tensor, g: Tensor, l_B: int) -> tuple[Tensor, Tensor, Tensor]:
    """The kernel's constants from the partial inverse DFT matrices E (n_t, n) and G (nx, n_t) (complex):
    planar rows (2, rp, n) and columns (2, nx, qp; imaginary plane negated), zero-padded, and the half-mode
    phase exp(2 pi i (ky + kx)(l_B - 1) / n) as (nx, n, 2)."""
    n_t, n = e.shape
    nx, rp, qp = n // 2 + 1, _pad(n_t, 4), _pad(n_t, 16)
    rows = torch.zeros(2, rp, n)
    rows[0, :n_t], rows[1, :n_t] = e.real, e.imag
    cols = torch.zeros(2, nx, qp)
    cols[0, :, :n_t], cols[1, :, :n_t] = g.real, -g.imag
    k = torch.arange(n, dtype=torch.float64)
    kx = torch.arange(nx, dtype=torch.float64)
    w = torch.exp(2j * math.pi * (kx[:, None] + k[None, :]) * (l_B - 1) / n)
    return rows, cols, torch.view_as_real(w.to(torch.complex64)).contiguous()


def match_pairs(aerial: Tensor, aerial_index: Tensor, query_index: Tensor, templates: NativeTemplates,
                constants: tuple[Tensor, Tensor, Tensor], n_t: int, n_theta: int) -> Tensor:
    """Score volumes (J, n_theta, n_t, n_t) of pairs (query_index[j], aerial_index[j]).

    aerial: complex64 (A, n * nx, c) aerial spectra in (ky, kx) order; pairs of one query adjacent;
    constants: `pack_constants` of the geometry. The kernel spreads the pairs over PyTorch's OpenMP threads.
    """
    a = torch.view_as_real(aerial.detach().contiguous())
    n, c = templates.data.shape[3], templates.data.shape[4]
    rows, cols, phase = constants
    t = templates.data.contiguous()
    ai = aerial_index.to(torch.int64).contiguous()
    qi = query_index.to(torch.int64).contiguous()
    if a.dim() != 4 or a.shape[1:] != (n * (n // 2 + 1), c, 2):
        raise ValueError(f"aerial spectra must be (A, {n * (n // 2 + 1)}, {c}) for these templates, "
                         f"got {tuple(aerial.shape)}")
    if ai.shape != qi.shape or ai.dim() != 1:
        raise ValueError(f"aerial_index {tuple(ai.shape)} and query_index {tuple(qi.shape)} must be equal 1-D")
    # The kernel reads through these indices unchecked: out-of-range ones must stop here.
    for name, index, size in (("aerial_index", ai, a.shape[0]), ("query_index", qi, t.shape[0])):
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= size):
            raise IndexError(f"{name} reaches {int(index.min())} .. {int(index.max())}, outside 0 .. {size - 1}")
    out = torch.empty(ai.numel(), n_theta, n_t, n_t)
    if ai.numel() and library().cbev_match_pairs(
            a.data_ptr(), a[0].numel(), ai.data_ptr(), qi.data_ptr(), ai.numel(), t.data_ptr(), t[0].numel(),
            phase.data_ptr(), rows.data_ptr(), cols.data_ptr(), out.data_ptr(), c, n, n_t, n_theta,
            templates.columns, int(templates.half), PAIRS_PER_BLOCK):
        raise ValueError(f"the matching kernel does not support n = {n}, n_t = {n_t}, n_theta = {n_theta}, "
                         f"{templates.columns} template columns")
    return out
