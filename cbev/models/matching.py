"""BEV matching: the score volume of every rotation and translation of a BEV template over an aerial map.

Conventions (cbev/geo.py): slice i of a volume is the camera heading theta_i = i * 360 / n_theta degrees
clockwise from north; the BEV template (camera frame, forward = up) is rotated clockwise as displayed by
theta_i about its centre ((l_B - 1) / 2) and cross-correlated with the north-up aerial map. Translation
index (i, j) is the valid correlation offset (i + o, j + o) with o = (l_A - l_B + 1 - n_t) // 2: rows run
south, columns east. Scores are raw inner products of the masked template with the aerial map.

All rotations are evaluated at once in the Fourier domain. Only the part of the aerial map that the kept
offsets o .. o + n_t - 1 touch (n = n_t + l_B - 1 cells per axis) is transformed, so circular correlation
of length n equals valid correlation there. Per frequency, the channel contraction sum_c A_c conj(T_c) of
all candidates and rotations is one real GEMM (candidates x 2c) @ (2c x 2 n_theta) on the interleaved
real and imaginary parts (see TemplateSpectra). The kept n_t x n_t window is synthesised by two complex
GEMMs with partial inverse DFT matrices (rows, then the Hermitian half of the columns), which at these
sizes beats inverse FFTs of the whole n x n map; the templates are transformed by GEMMs as well, straight
into the contraction's layout. When n_t == 1 a single offset is scored without any transform: one GEMM of
flattened maps.

Callers that score one aerial against many queries precompute `aerial_spectrum` once per aerial and
`template_spectrum` once per query, then call `correlate_pairwise` or `correlate_candidates`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, TypeVar

import torch
import torch.nn.functional as F
from torch import Tensor

from cbev.models import native_matching

_T = TypeVar("_T")

__all__ = [
    "MatchGeometry", "match_geometry", "rotation_angles", "rotate_templates",
    "AerialSpectra", "TemplateSpectra", "aerial_spectrum", "template_spectrum",
    "correlate_pairwise", "correlate_candidates",
    "score_volume", "score_volume_pairwise", "score_volume_candidates", "use_native",
]


@dataclass(frozen=True)
class MatchGeometry:
    """Sizes of one matching problem: aerial side l_A, BEV side l_B, n_t translations per axis."""

    l_A: int
    l_B: int
    n_t: int
    use_fft: bool = True

    @property
    def offset(self) -> int:
        """Valid-correlation offset o of translation index 0 (centres the n_t x n_t grid)."""
        return (self.l_A - self.l_B + 1 - self.n_t) // 2

    @property
    def inner(self) -> bool:
        """True when the single offset (n_t == 1) is scored as a plain inner product, without FFT."""
        return not self.use_fft

    @property
    def span(self) -> int:
        """Cells per axis of the aerial map that the kept offsets touch."""
        return self.n_t + self.l_B - 1

    @property
    def fft_size(self) -> int:
        """DFT length per axis: exactly `span`, the least that keeps wrap-around out of the kept outputs
        (the per-candidate GEMMs scale with it; the aerial FFT, once per image, handles any length)."""
        return self.span

    @property
    def n_freq(self) -> int:
        """Frequencies per map of the real 2-D FFT (fft_size x (fft_size // 2 + 1))."""
        n = self.fft_size
        return n * (n // 2 + 1)


def match_geometry(l_A: int, l_B: int, n_t: int, method: str = "auto") -> MatchGeometry:
    """Validated geometry; raises ValueError when the n_t x n_t offsets do not fit on the aerial map.

    method: "auto" (inner product when n_t == 1, else FFT), "fft", or "inner" (only for n_t == 1).
    """
    if l_B < 1 or l_A < l_B:
        raise ValueError(f"BEV side l_B = {l_B} must be between 1 and the aerial side l_A = {l_A}")
    if n_t < 1 or n_t > l_A - l_B + 1:
        raise ValueError(f"n_t = {n_t} must be between 1 and l_A - l_B + 1 = {l_A - l_B + 1} "
                         f"(aerial side l_A = {l_A}, BEV side l_B = {l_B})")
    if method not in ("auto", "fft", "inner"):
        raise ValueError(f"method = {method!r} must be 'auto', 'fft' or 'inner'")
    if method == "inner" and n_t != 1:
        raise ValueError(f"method 'inner' scores a single offset and needs n_t = 1, got n_t = {n_t}")
    use_fft = method == "fft" or (method == "auto" and n_t != 1)
    return MatchGeometry(int(l_A), int(l_B), int(n_t), use_fft)


def rotation_angles(n_theta: int) -> Tensor:
    """Headings of the volume's slices in degrees clockwise from north: i * 360 / n_theta (float64)."""
    return torch.arange(n_theta, dtype=torch.float64) * (360.0 / n_theta)


def _compute_dtype(*tensors: Tensor) -> torch.dtype:
    """float64 when any input is float64 (gradcheck), else float32 (also under autocast)."""
    return torch.float64 if any(t.dtype == torch.float64 for t in tensors) else torch.float32


class _full_precision:
    """Context that disables autocast on the given device so the FFT and GEMMs run in float32."""

    def __init__(self, device: torch.device) -> None:
        self.ctx = torch.autocast(device_type=device.type, enabled=False) \
            if device.type in ("cpu", "cuda", "xpu") else None

    def __enter__(self) -> None:
        if self.ctx is not None:
            self.ctx.__enter__()

    def __exit__(self, *exc: object) -> None:
        if self.ctx is not None:
            self.ctx.__exit__(*exc)


def constant_cache(fn: Callable[..., _T]) -> Callable[..., _T]:
    """lru_cache for the constant tensors of these ops (sampling grids, DFT matrices), built outside
    inference mode and autograd: a first call under torch.inference_mode must not cache tensors that a
    later training step cannot save for backward. Callers never modify the returned tensors in place."""
    cached = functools.lru_cache(maxsize=64)(fn)

    @functools.wraps(fn)
    def build(*args: object) -> _T:
        with torch.inference_mode(False), torch.no_grad():
            return cached(*args)

    build.cache_clear = cached.cache_clear  # type: ignore[attr-defined]
    return build


@constant_cache
def _rotation_grid(l: int, n_theta: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """grid_sample grid (n_theta, l, l, 2) rotating clockwise by i * 360 / n_theta, cached per device
    (never modified in place; see `_rotation_grid_cpu`)."""
    return _rotation_grid_cpu(l, n_theta).to(dtype=dtype, device=device)


@constant_cache
def _rotation_grid_cpu(l: int, n_theta: int) -> Tensor:
    """grid_sample grid (n_theta, l, l, 2) rotating an l x l map clockwise (as displayed) by i * 360 / n_theta.

    align_corners=True puts pixel centres at 2 p / (l - 1) - 1, symmetric about the centre (l - 1) / 2 = 0
    and equally spaced on both axes, so a quarter turn maps pixel centres onto pixel centres. The grid is
    built in float64 and near-integer pixel coordinates are snapped, so multiples of 90 degrees sample
    exactly at pixel centres.
    """
    theta = torch.deg2rad(rotation_angles(n_theta))
    cos, sin = torch.cos(theta)[:, None, None], torch.sin(theta)[:, None, None]
    half = (l - 1) / 2.0
    d = torch.arange(l, dtype=torch.float64) - half
    dy, dx = d[None, :, None], d[None, None, :]
    # Output cell at azimuth a' (clockwise from up) shows the input at azimuth a' - theta:
    # x_in = dx cos + dy sin, y_in = dy cos - dx sin (pixel offsets from the centre, y down).
    x_in = dx * cos + dy * sin + half
    y_in = dy * cos - dx * sin + half
    x_in = torch.where((x_in - x_in.round()).abs() < 1e-9, x_in.round(), x_in)
    y_in = torch.where((y_in - y_in.round()).abs() < 1e-9, y_in.round(), y_in)
    return torch.stack([x_in / half - 1.0, y_in / half - 1.0], dim=-1)  # cached: never modified in place


def _rotate_stacked(f_bev: Tensor, mask: Tensor | None, n_theta: int, count: int | None = None) -> Tensor:
    """Rotations of [f_bev * mask, mask] as one tensor (count, B, c + 1, l_B, l_B): the first `count`
    (default all) of the n_theta headings."""
    if f_bev.dim() != 4 or f_bev.shape[-1] != f_bev.shape[-2]:
        raise ValueError(f"f_bev must be (B, c, l_B, l_B), got {tuple(f_bev.shape)}")
    if n_theta < 1:
        raise ValueError(f"n_theta = {n_theta} must be at least 1")
    b, c, l, _ = f_bev.shape
    if mask is None:
        mask = f_bev.new_ones(b, 1, l, l)
    if mask.shape != (b, 1, l, l):
        raise ValueError(f"mask must be {(b, 1, l, l)} for f_bev {tuple(f_bev.shape)}, got {tuple(mask.shape)}")
    count = n_theta if count is None else count
    stacked = torch.cat([f_bev * mask.to(f_bev.dtype), mask.to(f_bev.dtype)], dim=1)
    if l == 1:
        return stacked[None].expand(count, b, c + 1, 1, 1)
    # Sampled in float64 (small maps): grid_sample's coordinate unnormalisation then rounds far below
    # float32 resolution, so quarter turns reproduce torch.rot90 to about 1e-15.
    grid = _rotation_grid(l, n_theta, torch.float64, f_bev.device)[:count]
    # Batch the rotations on grid_sample's N axis and the maps on its channel axis (no copies of the input).
    inp = stacked.to(torch.float64).reshape(1, b * (c + 1), l, l).expand(count, -1, -1, -1)
    out = F.grid_sample(inp, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.to(f_bev.dtype).reshape(count, b, c + 1, l, l)


def rotate_templates(f_bev: Tensor, mask: Tensor | None, n_theta: int) -> tuple[Tensor, Tensor]:
    """Masked BEV templates rotated by every slice heading.

    f_bev (B, c, l_B, l_B), mask (B, 1, l_B, l_B) or None (all valid) ->
    templates (B, n_theta, c, l_B, l_B) = rotation of f_bev * mask, masks (B, n_theta, 1, l_B, l_B).
    Slice i is rotated clockwise as displayed by i * 360 / n_theta degrees about ((l_B - 1) / 2, (l_B - 1) / 2),
    bilinearly, with zeros outside the map.
    """
    out = _rotate_stacked(f_bev, mask, n_theta).transpose(0, 1)
    c = f_bev.shape[1]
    return out[:, :, :c], out[:, :, c:]


def _take(data: Tensor, index: Tensor | slice | int) -> Tensor:
    """data[index] along dim 0. Integer index tensors gather rows of a flat real view in one indexing kernel:
    index_select copies row by row, each copy its own parallel region, which costs several times more when
    OpenMP threads sleep between regions (OMP_WAIT_POLICY=PASSIVE, a shared machine)."""
    if isinstance(index, Tensor) and not index.is_floating_point() and index.dtype != torch.bool:
        flat = torch.view_as_real(data) if data.is_complex() else data
        rows = flat.reshape(flat.shape[0], -1)[index.reshape(-1)]
        out = torch.view_as_complex(rows.reshape(-1, *data.shape[1:], 2)) if data.is_complex() else rows
        return out.reshape(*index.shape, *data.shape[1:])
    return data[index]


@dataclass
class AerialSpectra:
    """Aerial maps prepared for matching.

    data: FFT mode complex (..., n_freq, c) = real 2-D FFT of the cropped, zero-padded aerial map, frequencies
    in (ky, kx) order; inner-product mode (n_t == 1) real (..., c * l_B * l_B) = the flattened centre window.
    Leading dims are free: (A,) for a database, (Q, K) for each query's candidates (`spectra[idx]`).
    """

    data: Tensor
    geometry: MatchGeometry
    channels: int

    @property
    def batch_shape(self) -> torch.Size:
        return self.data.shape[:-1] if self.geometry.inner else self.data.shape[:-2]

    def __len__(self) -> int:
        return self.batch_shape[0]

    def __getitem__(self, index: Tensor | slice | int) -> "AerialSpectra":
        """Select aerials along the leading dim (an index tensor (Q, K) gathers each query's candidates)."""
        if len(self.batch_shape) < 1:
            raise IndexError("AerialSpectra without batch dims cannot be indexed")
        return AerialSpectra(_take(self.data, index), self.geometry, self.channels)

    def to(self, *args: object, **kwargs: object) -> "AerialSpectra":
        return AerialSpectra(self.data.to(*args, **kwargs), self.geometry, self.channels)


@dataclass
class TemplateSpectra:
    """BEV templates of Q queries prepared for matching.

    data: FFT mode real (Q, n_freq, 2 c, 2 n_theta) = the conjugated real 2-D FFT T of each rotated masked
    template as the real matrix of the per-frequency complex product: an aerial row viewed as real numbers
    (re, im of each channel, interleaved) times this matrix gives (re, im of each rotation), interleaved, so
    the contraction is one real GEMM on the stored layouts (rows 2 ch + 0 hold T, rows 2 ch + 1 hold i T);
    inner-product mode real (Q, c * l_B * l_B, n_theta) = the flattened rotated masked templates;
    native: the fused CPU kernel's layout instead (then data is native.data; see cbev.models.native_matching).
    """

    data: Tensor
    geometry: MatchGeometry
    channels: int
    n_theta: int
    native: native_matching.NativeTemplates | None = None

    def __len__(self) -> int:
        return self.data.shape[0]


def aerial_spectrum(f_aerial: Tensor, l_B: int, n_t: int, method: str = "auto") -> AerialSpectra:
    """Prepare aerial maps f_aerial (..., c, l_A, l_A) for matching BEV templates of side l_B at n_t x n_t offsets."""
    if f_aerial.dim() < 3 or f_aerial.shape[-1] != f_aerial.shape[-2]:
        raise ValueError(f"f_aerial must be (..., c, l_A, l_A), got {tuple(f_aerial.shape)}")
    g = match_geometry(f_aerial.shape[-1], l_B, n_t, method)
    c = f_aerial.shape[-3]
    with _full_precision(f_aerial.device):
        x = f_aerial.to(_compute_dtype(f_aerial))
        o = g.offset
        x = x[..., o:o + g.span, o:o + g.span]  # all that the kept offsets touch
        if g.inner:
            return AerialSpectra(x.reshape(*x.shape[:-3], c * l_B * l_B), g, c)
        n = g.fft_size
        spec = torch.fft.rfft2(x, s=(n, n))  # (..., c, n, n//2+1), zero-padded beyond the span
        # Channels innermost and contiguous: each frequency's (aerials x c) block is a plain GEMM operand.
        spec = spec.movedim(-3, -1).contiguous().reshape(*x.shape[:-3], g.n_freq, c)
        return AerialSpectra(spec, g, c)


def template_spectrum(f_bev: Tensor, mask: Tensor | None, n_theta: int, l_A: int, n_t: int,
                      method: str = "auto", kernel: str = "auto") -> TemplateSpectra:
    """Prepare BEV maps f_bev (Q, c, l_B, l_B) with mask (Q, 1, l_B, l_B) or None at n_theta rotations
    for aerial maps of side l_A.

    kernel: "native" (the fused CPU kernel, see `use_native`), "torch" (batched GEMMs; any device, with
    gradients), or "auto" (native where `use_native` allows it and CBEV_NATIVE is not 0).
    """
    g = match_geometry(l_A, f_bev.shape[-1], n_t, method)
    q, c = f_bev.shape[:2]
    with _full_precision(f_bev.device):
        dtype = _compute_dtype(f_bev)
        f, m = f_bev.to(dtype), None if mask is None else mask.to(dtype)
        if use_native(kernel, g, n_theta, dtype, f_bev.device, f_bev, mask):
            n_rot = n_theta // 2 if native_matching.half_mode(n_theta) else n_theta
            rot = _rotate_stacked(f, m, n_theta, n_rot)[:, :, :c].transpose(0, 1)
            native = native_matching.native_templates(rot, n_theta, g.fft_size, _native_dft(g.fft_size, g.l_B))
            return TemplateSpectra(native.data, g, c, n_theta, native)
        rot = _rotate_stacked(f, m, n_theta)[:, :, :c]
        if g.inner:
            flat = rot.permute(1, 2, 3, 4, 0).reshape(q, c * g.l_B * g.l_B, n_theta)
            return TemplateSpectra(flat, g, c, n_theta)
        # conj(rfft2) of the zero-padded templates as two complex GEMMs with (conjugate) DFT matrices, along
        # x then y, so that the result lands in the (frequency, c, rotation) layout of the contraction
        # (an FFT would need a transposing copy of its output, which costs more than these GEMMs).
        l, cn = g.l_B, c * n_theta
        ex, ey = _template_dft_matrices(g.fft_size, l, _complex_dtype(dtype), f_bev.device)
        t = rot.permute(1, 3, 4, 2, 0).contiguous().to(ex.dtype).reshape(q, l, l, cn)  # (Q, y, x, c n_theta)
        half = torch.matmul(ex, t)  # (Q, y, kx, c n_theta)
        spec = torch.matmul(ey, half.reshape(q, l, -1)).reshape(q, g.n_freq, c, 1, n_theta)
        # (Q, n_freq, c, [T, i T], n_theta, [re, im]): the real matrix of the per-frequency complex product
        w = torch.view_as_real(torch.cat([spec, spec * 1j], dim=3))
        return TemplateSpectra(w.reshape(q, g.n_freq, 2 * c, 2 * n_theta), g, c, n_theta)


def _records_grad(*tensors: Tensor | None) -> bool:
    """Whether autograd would record through any of the tensors: backward mode (requires_grad while grad mode
    is on) or forward mode (a dual tensor with a tangent)."""
    from torch.autograd import forward_ad

    return any(t is not None and ((torch.is_grad_enabled() and t.requires_grad)
                                  or forward_ad.unpack_dual(t).tangent is not None) for t in tensors)


def use_native(kernel: str, g: MatchGeometry, n_theta: int, dtype: torch.dtype, device: torch.device,
               *inputs: Tensor | None) -> bool:
    """Whether templates go to the fused CPU kernel: FFT mode, float32 on the CPU, sizes it supports, and no
    gradient to record (it has no backward). kernel "auto" also needs n_theta >= AUTO_MIN_THETA (where it is
    faster) and the kernel to build (else the PyTorch path, with one warning); "native" raises where it
    cannot be used."""
    if kernel not in ("auto", "native", "torch"):
        raise ValueError(f"kernel = {kernel!r} must be 'auto', 'native' or 'torch'")
    if kernel == "torch":
        return False
    grad = _records_grad(*inputs)
    why = ("n_t == 1 is scored as an inner product" if g.inner else
           f"it runs on the CPU, not {device}" if device.type != "cpu" else
           f"it computes in float32, not {dtype}" if dtype != torch.float32 else
           "it has no backward (the inputs require grad)" if grad else
           f"it supports n_theta and n_t up to {native_matching.MAX_COLUMNS}"
           if not native_matching.supports(n_theta, g.n_t) else None)
    if kernel == "native":
        if why is not None:
            raise ValueError(f"the native matching kernel cannot be used here: {why}")
        native_matching.library()
        return True
    return why is None and n_theta >= native_matching.AUTO_MIN_THETA and native_matching.enabled()


@constant_cache
def _native_dft(n: int, l_B: int) -> tuple[Tensor, Tensor]:
    return native_matching.pack_dft(*_template_dft_matrices(n, l_B, torch.complex64, torch.device("cpu")))


@constant_cache
def _native_constants(n: int, l_B: int, n_t: int) -> tuple[Tensor, Tensor, Tensor]:
    e, gm = _inverse_matrices(n, n_t, torch.complex64, torch.device("cpu"))
    return native_matching.pack_constants(e, gm, l_B)


def _match_native(data: Tensor, aerial_index: Tensor, query_index: Tensor, template: TemplateSpectra) -> Tensor:
    """Volumes (J, n_theta, n_t, n_t) of the pairs through the fused kernel; data (A, n_freq, c) complex64."""
    g = template.geometry
    if _records_grad(data):
        raise ValueError("templates prepared for the native kernel record no gradient; build them with "
                         "kernel='torch' to differentiate through the aerial spectra")
    return native_matching.match_pairs(data, aerial_index, query_index, template.native,
                                       _native_constants(g.fft_size, g.l_B, g.n_t), g.n_t, template.n_theta)


def _complex_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.complex128 if dtype == torch.float64 else torch.complex64


@constant_cache
def _template_dft_matrices(n: int, l: int, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Conjugate DFT matrices of a length-l signal zero-padded to n: columns (n // 2 + 1, l) and rows (n, l)."""
    x = torch.arange(l, dtype=torch.float64)
    kx = torch.arange(n // 2 + 1, dtype=torch.float64)
    ky = torch.arange(n, dtype=torch.float64)
    ex = torch.exp(2j * math.pi * kx[:, None] * x[None, :] / n)
    ey = torch.exp(2j * math.pi * ky[:, None] * x[None, :] / n)
    return ex.to(dtype=dtype, device=device), ey.to(dtype=dtype, device=device)


def _check_pair(aerial: AerialSpectra, template: TemplateSpectra) -> MatchGeometry:
    if aerial.geometry != template.geometry:
        raise ValueError(f"aerial spectra for {aerial.geometry} do not match template spectra for {template.geometry}")
    if aerial.channels != template.channels:
        raise ValueError(f"aerial maps have {aerial.channels} channels, BEV maps {template.channels}")
    return aerial.geometry


@constant_cache
def _inverse_matrices(n: int, n_t: int, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Partial inverse DFT matrices: rows E (n_t, n) and Hermitian-weighted columns G (n // 2 + 1, n_t).

    For the half spectrum X (n, n // 2 + 1) of a real n x n map x, x[r, q] = Re (E X G)[r, q] for r, q < n_t:
    the columns kx in 1 .. ceil(n / 2) - 1 stand for themselves and their mirror images (weight 2).
    """
    k = torch.arange(n, dtype=torch.float64)
    kx = torch.arange(n // 2 + 1, dtype=torch.float64)
    r = torch.arange(n_t, dtype=torch.float64)
    e = torch.exp(2j * math.pi * r[:, None] * k[None, :] / n) / n
    w = torch.full((n // 2 + 1,), 2.0, dtype=torch.float64)
    w[0] = 1.0
    if n % 2 == 0:
        w[-1] = 1.0
    gm = w[:, None] * torch.exp(2j * math.pi * kx[:, None] * r[None, :] / n) / n
    return e.to(dtype=dtype, device=device), gm.to(dtype=dtype, device=device)


def _inverse(prod: Tensor, g: MatchGeometry) -> Tensor:
    """Product spectra (L, n_freq, M) -> valid scores (L, n_t rows, M, n_t columns), real.

    Only the kept n_t x n_t window is synthesised, as two complex GEMMs (rows, then columns): at these
    sizes that beats FFTs of the whole n x n map, whose strided layouts cost more than their flops.
    """
    n, nx = g.fft_size, g.fft_size // 2 + 1
    lead, m = prod.shape[0], prod.shape[-1]
    e, gm = _inverse_matrices(n, g.n_t, prod.dtype, prod.device)
    rows = torch.matmul(e, prod.reshape(lead, n, nx * m)).reshape(lead, g.n_t, nx, m)
    return torch.matmul(rows.transpose(-1, -2), gm).real  # (L, n_t, M, n_t)


# On the CPU, work is split into equal chunks whose largest intermediate stays below this size: the
# allocator then recycles its buffers instead of mapping fresh zeroed pages for each (which costs as much
# as the arithmetic here), while each per-frequency GEMM keeps enough rows. GPUs take the work whole.
_CPU_CHUNK_BYTES = 16 * 2**20
# correlate_candidates scores the union of a chunk's candidates all against all when it holds at most this many
# times the candidates of one query (a tenth more work at most, in GEMMs that run faster: 1.1 x with 16
# rotations, 15 x with one, measured on the synthetic VIGOR sizes).
_UNION_FACTOR = 1.1


def _chunks(total: int, bytes_per_unit: int, device: torch.device) -> list[tuple[int, int]]:
    """Half-open ranges covering 0 .. total in near-equal chunks of at most _CPU_CHUNK_BYTES each."""
    if device.type != "cpu" or total == 0:
        return [(0, total)]
    n = -(-total * bytes_per_unit // _CPU_CHUNK_BYTES)  # ceil
    n = max(1, min(total, n))
    bounds = [round(i * total / n) for i in range(n + 1)]
    return list(zip(bounds[:-1], bounds[1:]))


def _contract(a: Tensor, w: Tensor) -> Tensor:
    """Per-frequency channel contraction as a real GEMM: aerial spectra a complex (n_freq, R, c) (rows may be
    strided), w real (n_freq, 2 c, 2 M) (see TemplateSpectra) -> complex (n_freq, R, M)."""
    ar = torch.view_as_real(a)
    out = torch.matmul(ar.reshape(*ar.shape[:-2], -1), w)
    return torch.view_as_complex(out.reshape(*out.shape[:-1], -1, 2))


def correlate_pairwise(aerial: AerialSpectra, template: TemplateSpectra) -> Tensor:
    """Every query against every aerial: aerial batch (A,), template (Q,) -> (Q, A, n_theta, n_t, n_t)."""
    g = _check_pair(aerial, template)
    if len(aerial.batch_shape) != 1:
        raise ValueError(f"correlate_pairwise needs aerial spectra with one batch dim, got {tuple(aerial.batch_shape)}")
    a, q, nth = aerial.batch_shape[0], len(template), template.n_theta
    if template.native is not None:
        pairs = torch.arange(a, device="cpu").repeat(q), torch.arange(q, device="cpu").repeat_interleave(a)
        return _match_native(aerial.data, *pairs, template).reshape(q, a, nth, g.n_t, g.n_t)
    with _full_precision(aerial.data.device):
        if g.inner:
            w = template.data.permute(1, 0, 2).reshape(-1, q * nth)  # (D, Q n_theta)
            s = (aerial.data @ w).reshape(a, q, nth).transpose(0, 1)
            return s.reshape(q, a, nth, 1, 1)
        # One GEMM per frequency over the aerials and all (query, rotation) columns.
        w = template.data.permute(1, 2, 0, 3).reshape(g.n_freq, 2 * template.channels, q * 2 * nth)
        out = aerial.data.real.new_empty(q, a, nth, g.n_t, g.n_t)
        unit = g.n_freq * q * nth * aerial.data.element_size()
        for i, j in _chunks(a, unit, aerial.data.device):
            prod = _contract(aerial.data[i:j].transpose(0, 1), w)  # (n_freq, a', Q n_theta)
            vol = _inverse(prod.reshape(1, g.n_freq, (j - i) * q * nth), g).reshape(g.n_t, j - i, q, nth, g.n_t)
            out[:, i:j] = vol.permute(2, 1, 3, 0, 4)
        return out


def correlate_candidates(aerial: AerialSpectra, template: TemplateSpectra, index: Tensor | None = None) -> Tensor:
    """Each query against its own candidates -> (Q, K, n_theta, n_t, n_t).

    aerial has batch shape (Q, K) (the candidates of each query), or, with index (Q, K) of aerial rows,
    batch shape (A,): a database whose candidates are gathered chunk by chunk (no full copy), or, where the
    candidates' union is at most _UNION_FACTOR x K rows, scored as that union by `correlate_pairwise`.
    """
    g = _check_pair(aerial, template)
    q, nth = len(template), template.n_theta
    if index is not None:
        if len(aerial.batch_shape) != 1 or index.dim() != 2 or index.shape[0] != q:
            raise ValueError(f"index must be (Q = {q}, K) into aerial spectra of batch shape (A,), got index "
                             f"{tuple(index.shape)} and aerial batch shape {tuple(aerial.batch_shape)}")
        k = index.shape[1]
    elif len(aerial.batch_shape) != 2 or aerial.batch_shape[0] != q:
        raise ValueError(f"correlate_candidates needs aerial spectra of batch shape ({q}, K), "
                         f"got {tuple(aerial.batch_shape)}")
    else:
        k = aerial.batch_shape[1]

    if template.native is not None:  # pairs (query p, candidate) in query order
        data = aerial.data if index is not None else aerial.data.reshape(q * k, *aerial.data.shape[2:])
        rows = index.reshape(-1) if index is not None else torch.arange(q * k, device="cpu")
        vol = _match_native(data, rows, torch.arange(q, device="cpu").repeat_interleave(k), template)
        return vol.reshape(q, k, nth, g.n_t, g.n_t)

    if index is not None:
        rows, where = torch.unique(index, return_inverse=True)
        if rows.numel() <= _UNION_FACTOR * k:
            # Nearly the same candidates for every query (a small database, almost all of it reranked): score
            # their union all against all, and pick each query's candidates (see _UNION_FACTOR).
            if rows.numel() < aerial.batch_shape[0]:
                aerial = AerialSpectra(_take(aerial.data, rows), g, aerial.channels)
            whole = correlate_pairwise(aerial, template)
            return whole[torch.arange(q, device=where.device)[:, None], where]

    def block(i: int, j: int) -> Tensor:
        return _take(aerial.data, index[:, i:j]) if index is not None else aerial.data[:, i:j]

    with _full_precision(aerial.data.device):
        if g.inner:
            return torch.cat([torch.matmul(block(i, j), template.data)
                              for i, j in _chunks(k, q * aerial.data.shape[-1] * aerial.data.element_size(),
                                                  aerial.data.device)], dim=1).reshape(q, k, nth, 1, 1)
        out = aerial.data.real.new_empty(q, k, nth, g.n_t, g.n_t)
        unit = q * g.n_freq * max(nth, template.channels) * aerial.data.element_size()
        for i, j in _chunks(k, unit, aerial.data.device):
            cand = block(i, j)  # (Q, k', n_freq, c)
            for p in range(q):  # per query: the candidates' rows stay strided views (no transposing copy)
                prod = _contract(cand[p].transpose(0, 1), template.data[p])  # (n_freq, k', n_theta)
                vol = _inverse(prod.reshape(1, g.n_freq, (j - i) * nth), g).reshape(g.n_t, j - i, nth, g.n_t)
                out[p, i:j] = vol.permute(1, 2, 0, 3)
        return out


def score_volume(f_aerial: Tensor, f_bev: Tensor, mask: Tensor | None, n_theta: int, n_t: int,
                 method: str = "auto", kernel: str = "auto") -> Tensor:
    """Score volume of matching pairs: f_aerial (B, c, l_A, l_A), f_bev (B, c, l_B, l_B), mask (B, 1, l_B, l_B)
    -> (B, n_theta, n_t, n_t) raw inner products (no temperature, no normalisation)."""
    if f_aerial.shape[0] != f_bev.shape[0]:
        raise ValueError(f"batch sizes differ: f_aerial {tuple(f_aerial.shape)}, f_bev {tuple(f_bev.shape)}")
    return score_volume_candidates(f_aerial[:, None], f_bev, mask, n_theta, n_t, method, kernel)[:, 0]


def score_volume_pairwise(f_aerial: Tensor, f_bev: Tensor, mask: Tensor | None, n_theta: int, n_t: int,
                          method: str = "auto", kernel: str = "auto") -> Tensor:
    """All pairs: f_aerial (A, c, l_A, l_A), f_bev (Q, c, l_B, l_B), mask (Q, 1, l_B, l_B)
    -> (Q, A, n_theta, n_t, n_t); each spectrum is computed once."""
    a = aerial_spectrum(f_aerial, f_bev.shape[-1], n_t, method)
    t = template_spectrum(f_bev, mask, n_theta, f_aerial.shape[-1], n_t, method, _grad_kernel(kernel, f_aerial))
    return correlate_pairwise(a, t)


def score_volume_candidates(f_aerial_cand: Tensor, f_bev: Tensor, mask: Tensor | None,
                            n_theta: int, n_t: int, method: str = "auto", kernel: str = "auto") -> Tensor:
    """Each query's candidates: f_aerial_cand (Q, K, c, l_A, l_A), f_bev (Q, c, l_B, l_B), mask (Q, 1, l_B, l_B)
    -> (Q, K, n_theta, n_t, n_t)."""
    if f_aerial_cand.dim() != 5 or f_aerial_cand.shape[0] != f_bev.shape[0]:
        raise ValueError(f"f_aerial_cand must be (Q, K, c, l_A, l_A) with Q = {f_bev.shape[0]}, "
                         f"got {tuple(f_aerial_cand.shape)}")
    a = aerial_spectrum(f_aerial_cand, f_bev.shape[-1], n_t, method)
    t = template_spectrum(f_bev, mask, n_theta, f_aerial_cand.shape[-1], n_t, method,
                          _grad_kernel(kernel, f_aerial_cand))
    return correlate_candidates(a, t)


def _grad_kernel(kernel: str, f_aerial: Tensor) -> str:
    """"auto" becomes "torch" when the aerial maps need a gradient (the templates alone cannot tell)."""
    return "torch" if kernel == "auto" and _records_grad(f_aerial) else kernel
