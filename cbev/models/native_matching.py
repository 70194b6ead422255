"""The fused CPU kernel of BEV matching (csrc/match_kernel.cpp): build, load, and the tensors it reads.

The kernel is compiled on first use with the system's C++ compiler (`$CXX`, which may hold a command such
as "ccache g++", else g++, c++ or clang++) for this machine's CPU and cached in `<cache>/native`, where
<cache> is `$CBEV_CACHE_DIR`, else `$XDG_CACHE_HOME/cbev`, else `~/.cache/cbev`. The file name is keyed by
the source, the compiler command and version, the flags and the CPU's features; a cached library that
does not load (say, built against another libc on a shared home) is rebuilt once. Compilation takes a
few seconds. Where no compiler works, matching with kernel "auto" falls back to the PyTorch path with
one warning. Kernel "auto" uses it only on CPUs with AVX-512 (`wide_vectors`). `CBEV_NATIVE=0` keeps
kernel "auto" on the PyTorch path; `CBEV_NATIVE=1` uses the kernel on any CPU and makes a kernel that
cannot be built an error. An explicit kernel="native" always uses the kernel (or raises).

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
import shlex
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


def compiler() -> list[str] | None:
    """The C++ compiler command the kernel is built with: $CXX (split like a shell word list), else the
    first of g++, c++, clang++ on the PATH; None when there is none (or $CXX names a missing program)."""
    if os.environ.get("CXX"):
        try:
            cmd = shlex.split(os.environ["CXX"])
        except ValueError:  # e.g. an unbalanced quote: no usable compiler, like a missing program
            return None
        path = shutil.which(cmd[0]) if cmd else None
        return [path, *cmd[1:]] if path else None
    for name in ("g++", "c++", "clang++"):
        if shutil.which(name):
            return [shutil.which(name)]
    return None


def _version(cmd: list[str]) -> str:
    try:
        out = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return "?"
    return out.splitlines()[0] if out else "?"


@functools.lru_cache(maxsize=1)  # read once: `enabled` asks for every matching call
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
        raise NativeUnavailable(f"no C++ compiler found (CXX = {os.environ['CXX']!r} is not a program or a word list)"
                                if os.environ.get("CXX") else "no C++ compiler found (set CXX)")
    blob = "\0".join([SOURCE.read_text(), *cxx, _version(cxx), *_FLAGS, _cpu_key()])
    out_dir = out_dir or cache_dir()
    lib = out_dir / f"match_kernel-{hashlib.sha256(blob.encode()).hexdigest()[:16]}.so"
    if lib.exists():
        _check_trusted(out_dir)
        _check_trusted(lib)
        return lib
    try:
        out_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        _check_trusted(out_dir)
        fd, tmp = tempfile.mkstemp(prefix=lib.name + ".", suffix=".tmp", dir=out_dir)
        os.close(fd)
    except OSError as exc:
        raise NativeUnavailable(f"cannot write the kernel's cache {out_dir}: {exc}") from exc
    try:
        proc = subprocess.run([*cxx, *_FLAGS, str(SOURCE), "-o", tmp], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise NativeUnavailable(f"{' '.join(cxx)} failed on {SOURCE} (exit {proc.returncode}):\n"
                                    f"{proc.stderr[-2000:]}")
        with open(tmp, "rb") as f:
            if f.read(4) not in _LIBRARY_MAGIC:  # exit 0 but no shared library (an empty or foreign file)
                raise NativeUnavailable(f"{' '.join(cxx)} exited 0 on {SOURCE} but wrote no shared library")
        os.replace(tmp, lib)  # atomic: concurrent builders each install a complete library
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NativeUnavailable(f"compiling {SOURCE} with {' '.join(cxx)} failed: {exc}") from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


_LIBRARY_MAGIC = (b"\x7fELF", b"\xcf\xfa\xed\xfe", b"\xce\xfa\xed\xfe")  # ELF, Mach-O 64 / 32 bit


def _check_trusted(path: Path) -> None:
    """Code loaded into every job must be ours: owned by this user and writable by nobody else (a shared
    CBEV_CACHE_DIR would otherwise let another user replace the library)."""
    st = path.stat()
    if st.st_uid != os.getuid() or st.st_mode & 0o022:
        raise NativeUnavailable(f"refusing the kernel cache {path}: owned by uid {st.st_uid} with mode "
                                f"{st.st_mode & 0o777:o} (it must be yours and not group- or world-writable)")


_P, _I64, _I = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int


@functools.lru_cache(maxsize=1)
def _load() -> ctypes.CDLL | NativeUnavailable:
    try:
        path = build()
        try:
            lib = ctypes.CDLL(str(path))
        except OSError:  # a cached library this machine cannot load: build it afresh once
            path.unlink(missing_ok=True)
            lib = ctypes.CDLL(str(build()))
    except (NativeUnavailable, OSError) as exc:
        return exc if isinstance(exc, NativeUnavailable) else NativeUnavailable(f"loading the kernel failed: {exc}")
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


def wide_vectors() -> bool:
    """Whether this CPU has AVX-512, whose 32 registers of 16 floats hold the kernel's vectors. With AVX2 each
    vector takes two of 16 registers and the kernel spills: on an AMD EPYC (family 25, model 1) it ran 4-5 x
    slower than the PyTorch path (2.06 against 0.42 ms per candidate at VIGOR sizes, n_theta 32), where
    AVX-512 hosts run it 13-25 x faster than conv2d (measured, README)."""
    return " avx512f " in f" {_cpu_key()} "


def enabled() -> bool:
    """Whether matching with kernel "auto" may use the kernel: CBEV_NATIVE is 1, or it is auto and the CPU has
    AVX-512 (`wide_vectors`); and the kernel builds (one warning if not; an error under CBEV_NATIVE=1)."""
    setting = _setting()
    if setting == "0" or (setting == "auto" and not wide_vectors()):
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
    r = rot.detach().to("cpu", torch.float32).contiguous()
    out = torch.empty(q, nx, 2, n, c, mt, dtype=torch.float32, device="cpu")
    if (ex.shape != (2, nx, l) or ey.shape != (2, _pad(n, 4), l) or ex.dtype != torch.float32
            or ey.dtype != torch.float32):
        raise ValueError(f"dft must be pack_dft's (2, {nx}, {l}) and (2, {_pad(n, 4)}, {l}) float32, "
                         f"got {tuple(ex.shape)} {ex.dtype} and {tuple(ey.shape)} {ey.dtype}")
    _check(library().cbev_template_spectra(r.data_ptr(), q, n_rot, c, l, n, ex.data_ptr(), ey.data_ptr(), mt,
                                           int(half), out.data_ptr()), f"{n_rot} slices padded to {mt}")
    return NativeTemplates(out, half, mt)


def _check(code: int, sizes: str) -> None:
    """The kernel's return code: 0 done, 1 sizes it was not built for, 2 out of memory."""
    if code == 2:
        raise MemoryError("the matching kernel could not allocate its work buffers")
    if code:
        raise ValueError(f"the matching kernel does not support {sizes}")


def pack_dft(ex: Tensor, ey: Tensor) -> tuple[Tensor, Tensor]:
    """The template kernel's DFT matrices from exp(+2 pi i k x / n), ex (n // 2 + 1, l) and ey (n, l)
    (complex): planar (2, nx, l) and (2, n padded to 4, l), the padding zero."""
    n, l = ey.shape
    ey_pad = torch.zeros(2, _pad(n, 4), l, dtype=torch.float32, device="cpu")
    ey_pad[0, :n], ey_pad[1, :n] = ey.real, ey.imag
    return torch.stack([ex.real, ex.imag]).to("cpu", torch.float32).contiguous(), ey_pad


def pack_constants(e: Tensor, g: Tensor, l_B: int) -> tuple[Tensor, Tensor, Tensor]:
    """The kernel's constants from the partial inverse DFT matrices E (n_t, n) and G (nx, n_t) (complex):
    planar rows (2, rp, n) and columns (2, nx, qp; imaginary plane negated), zero-padded, and the half-mode
    phase exp(2 pi i (ky + kx)(l_B - 1) / n) as (nx, n, 2)."""
    n_t, n = e.shape
    nx, rp, qp = n // 2 + 1, _pad(n_t, 4), _pad(n_t, 16)
    f32 = dict(dtype=torch.float32, device="cpu")
    rows = torch.zeros(2, rp, n, **f32)
    rows[0, :n_t], rows[1, :n_t] = e.real, e.imag
    cols = torch.zeros(2, nx, qp, **f32)
    cols[0, :, :n_t], cols[1, :, :n_t] = g.real, -g.imag
    k = torch.arange(n, dtype=torch.float64, device="cpu")
    kx = torch.arange(nx, dtype=torch.float64, device="cpu")
    w = torch.exp(2j * math.pi * (kx[:, None] + k[None, :]) * (l_B - 1) / n)
    return rows, cols, torch.view_as_real(w.to(torch.complex64)).contiguous()


def match_pairs(aerial: Tensor, aerial_index: Tensor, query_index: Tensor, templates: NativeTemplates,
                constants: tuple[Tensor, Tensor, Tensor], n_t: int, n_theta: int) -> Tensor:
    """Score volumes (J, n_theta, n_t, n_t) of pairs (query_index[j], aerial_index[j]).

    aerial: complex64 (A, n * nx, c) aerial spectra in (ky, kx) order; pairs of one query adjacent;
    constants: `pack_constants` of the geometry. The kernel spreads the pairs over PyTorch's OpenMP threads.
    """
    if aerial.dtype != torch.complex64 or aerial.device.type != "cpu":
        raise ValueError(f"templates prepared for the native kernel need complex64 aerial spectra on the CPU, "
                         f"got {aerial.dtype} on {aerial.device}")
    a = torch.view_as_real(aerial.detach().contiguous())
    t = templates.data.contiguous()
    if t.dim() != 6 or t.dtype != torch.float32 or t.device.type != "cpu" or t.shape[5] != templates.columns:
        raise ValueError(f"templates must be native_templates' (Q, nx, 2, n, c, {templates.columns}) float32 on "
                         f"the CPU, got {tuple(t.shape)} {t.dtype} on {t.device}")
    n, c = t.shape[3], t.shape[4]
    rows, cols, phase = constants
    nx, rp, qp = n // 2 + 1, _pad(n_t, 4), _pad(n_t, 16)
    for name, x, shape in (("rows", rows, (2, rp, n)), ("columns", cols, (2, nx, qp)), ("phase", phase, (nx, n, 2))):
        if x.shape != shape or x.dtype != torch.float32 or x.device.type != "cpu" or not x.is_contiguous():
            raise ValueError(f"constants: {name} must be contiguous float32 {shape} on the CPU for n = {n}, "
                             f"n_t = {n_t}, got {tuple(x.shape)} {x.dtype}")
    if a.dim() != 4 or a.shape[1:] != (n * nx, c, 2):
        raise ValueError(f"aerial spectra must be (A, {n * nx}, {c}) for these templates, got {tuple(aerial.shape)}")
    ai = aerial_index.to("cpu", torch.int64).contiguous()
    qi = query_index.to("cpu", torch.int64).contiguous()
    if ai.shape != qi.shape or ai.dim() != 1:
        raise ValueError(f"aerial_index {tuple(ai.shape)} and query_index {tuple(qi.shape)} must be equal 1-D")
    # The kernel reads through these indices unchecked: out-of-range ones must stop here.
    for name, index, size in (("aerial_index", ai, a.shape[0]), ("query_index", qi, t.shape[0])):
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= size):
            raise IndexError(f"{name} reaches {int(index.min())} .. {int(index.max())}, outside 0 .. {size - 1}")
    out = torch.empty(ai.numel(), n_theta, n_t, n_t, dtype=torch.float32, device="cpu")
    if ai.numel():
        _check(library().cbev_match_pairs(
            a.data_ptr(), a[0].numel(), ai.data_ptr(), qi.data_ptr(), ai.numel(), t.data_ptr(), t[0].numel(),
            phase.data_ptr(), rows.data_ptr(), cols.data_ptr(), out.data_ptr(), c, n, n_t, n_theta,
            templates.columns, int(templates.half), PAIRS_PER_BLOCK),
            f"n = {n}, n_t = {n_t}, n_theta = {n_theta}, {templates.columns} template columns")
    return out
