"""BEV matching against brute-force correlation, planted poses, gradients; pose read-out from volumes."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from cbev.models import native_matching
from cbev.models.matching import (aerial_spectrum, correlate_candidates, correlate_pairwise, match_geometry,
                                  rotate_templates, score_volume, score_volume_candidates,
                                  score_volume_pairwise, template_spectrum)
from cbev.models.pose import (argmax_pose, expected_pose, hypothesis_cells, pose_probability_map,
                              retrieval_score)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _maps(seed: int, q: int, c: int, l_A: int, l_B: int, a: int | None = None):
    g = _gen(seed)
    f_aerial = torch.randn(q if a is None else a, c, l_A, l_A, generator=g)
    f_bev = torch.randn(q, c, l_B, l_B, generator=g)
    mask = (torch.rand(q, 1, l_B, l_B, generator=g) > 0.3).float()
    return f_aerial, f_bev, mask


def _crop(full: torch.Tensor, l_A: int, l_B: int, n_t: int) -> torch.Tensor:
    o = (l_A - l_B + 1 - n_t) // 2
    return full[..., o:o + n_t, o:o + n_t]


def _reference(f_aerial: torch.Tensor, templates: torch.Tensor, l_B: int, n_t: int) -> torch.Tensor:
    """Valid cross-correlation of one aerial map (c, l_A, l_A) with templates (n_theta, c, l_B, l_B) by conv2d."""
    full = F.conv2d(f_aerial[None].double(), templates.double())[0]
    return _crop(full, f_aerial.shape[-1], l_B, n_t)


def _assert_close(actual: torch.Tensor, expected: torch.Tensor) -> None:
    scale = expected.abs().max().item()
    torch.testing.assert_close(actual.double(), expected.double(), rtol=1e-4, atol=1e-4 * scale)


SIZES = [  # l_A, l_B, n_t, n_theta, c
    (16, 7, 10, 1, 3),   # all valid offsets
    (16, 7, 6, 4, 3),    # centred subset of offsets
    (15, 6, 5, 8, 2),    # even template, odd aerial
    (20, 9, 11, 32, 2),
    (11, 4, 3, 8, 1),
    (48, 19, 28, 32, 4),  # VIGOR geometry, fewer channels
    (12, 12, 1, 8, 3),   # CVUSA-like: one offset, inner-product path
    (13, 5, 1, 4, 2),    # one offset at the centre of a larger map
]


def test_quarter_turns_equal_rot90_clockwise():
    g = _gen(0)
    for l in (5, 6, 19):
        f = torch.randn(2, 3, l, l, generator=g)
        m = (torch.rand(2, 1, l, l, generator=g) > 0.5).float()
        for n_theta in (4, 8, 32):
            t, tm = rotate_templates(f, m, n_theta)
            assert t.shape == (2, n_theta, 3, l, l) and tm.shape == (2, n_theta, 1, l, l)
            for k in range(4):
                i = k * n_theta // 4
                # torch.rot90 with k < 0 turns clockwise as displayed (rows down, columns right); equal up to
                # float64 rounding of the sampling weights (float32 values differ by at most ~1e-15).
                torch.testing.assert_close(t[:, i], torch.rot90(f * m, -k, dims=(-2, -1)), rtol=0, atol=1e-12)
                torch.testing.assert_close(tm[:, i], torch.rot90(m, -k, dims=(-2, -1)), rtol=0, atol=1e-12)


def test_rotation_direction_at_45_degrees():
    # A smooth blob 4 sqrt(2) cells above the centre, turned 45 deg clockwise, peaks 4 up and 4 right.
    l = 15
    c = (l - 1) / 2
    yy, xx = torch.meshgrid(torch.arange(l, dtype=torch.float64), torch.arange(l, dtype=torch.float64), indexing="ij")
    blob = torch.exp(-((yy - (c - 4 * math.sqrt(2))) ** 2 + (xx - c) ** 2) / 2.0)[None, None]
    t, _ = rotate_templates(blob, None, 8)
    assert divmod(int(t[0, 1, 0].argmax()), l) == (c - 4, c + 4)
    assert divmod(int(t[0, 2, 0].argmax()), l) == (c, c + round(4 * math.sqrt(2)))


@pytest.mark.parametrize("l", [7, 10])
def test_rotation_equals_polar_bilinear_reference(l):
    # Independent reference: scipy's bilinear sampling (zeros outside) at the source point of each output
    # cell, which sits at the same distance from the centre and azimuth (clockwise from up) smaller by theta.
    ndimage = pytest.importorskip("scipy.ndimage")
    g = _gen(13)
    f = torch.randn(1, 2, l, l, generator=g, dtype=torch.float64)
    n_theta = 32
    t, _ = rotate_templates(f, None, n_theta)
    c = (l - 1) / 2
    yy, xx = torch.meshgrid(torch.arange(l, dtype=torch.float64), torch.arange(l, dtype=torch.float64), indexing="ij")
    r, a = torch.hypot(xx - c, yy - c), torch.atan2(xx - c, c - yy)
    for i in range(n_theta):
        src = a - math.radians(i * 360 / n_theta)
        coords = torch.stack([c - r * torch.cos(src), c + r * torch.sin(src)]).numpy()
        for ch in range(2):
            ref = ndimage.map_coordinates(f[0, ch].numpy(), coords, order=1, mode="grid-constant", cval=0.0)
            torch.testing.assert_close(t[0, i, ch], torch.from_numpy(ref), rtol=0, atol=1e-9)


# The fused CPU kernel (built where a C++ compiler exists; CI has one) and the batched-GEMM path; n_t == 1
# is an inner product either way.
KERNELS = [pytest.param("native", marks=pytest.mark.skipif(
    native_matching.compiler() is None, reason="no C++ compiler to build the fused kernel")), "torch"]


def _kernel(kernel: str, n_t: int) -> str:
    return "auto" if n_t == 1 else kernel


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("l_A,l_B,n_t,n_theta,c", SIZES)
def test_score_volume_equals_conv2d(l_A, l_B, n_t, n_theta, c, kernel):
    f_aerial, f_bev, mask = _maps(1, 2, c, l_A, l_B)
    vol = score_volume(f_aerial, f_bev, mask, n_theta, n_t, kernel=_kernel(kernel, n_t))
    assert vol.shape == (2, n_theta, n_t, n_t) and vol.dtype == torch.float32
    templates, _ = rotate_templates(f_bev, mask, n_theta)
    for b in range(2):
        _assert_close(vol[b], _reference(f_aerial[b], templates[b], l_B, n_t))


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("l_A,l_B,n_t,n_theta,c", SIZES + [
    (30, 8, 17, 64, 3),   # 180-degree pairs with an even template; output rows wider than one vector
    (26, 5, 20, 5, 2),    # odd n_theta
])
def test_pairwise_and_candidates_equal_conv2d(l_A, l_B, n_t, n_theta, c, kernel):
    kernel = _kernel(kernel, n_t)
    f_aerial, f_bev, mask = _maps(2, 3, c, l_A, l_B, a=4)
    templates, _ = rotate_templates(f_bev, mask, n_theta)
    ref = torch.stack([torch.stack([_reference(f_aerial[a], templates[q], l_B, n_t) for a in range(4)])
                       for q in range(3)])  # (Q, A, n_theta, n_t, n_t)
    pair = score_volume_pairwise(f_aerial, f_bev, mask, n_theta, n_t, kernel=kernel)
    assert pair.shape == (3, 4, n_theta, n_t, n_t)
    _assert_close(pair, ref)
    idx = torch.tensor([[3, 0], [1, 1], [2, 0]])  # each query's own candidates, repeats allowed
    cand = score_volume_candidates(f_aerial[idx], f_bev, mask, n_theta, n_t, kernel=kernel)
    assert cand.shape == (3, 2, n_theta, n_t, n_t)
    _assert_close(cand, torch.stack([ref[q, idx[q]] for q in range(3)]))
    # Precomputed spectra: one per aerial, gathered per query.
    spectra = aerial_spectrum(f_aerial, l_B, n_t)
    tmpl = template_spectrum(f_bev, mask, n_theta, l_A, n_t, kernel=kernel)
    assert (tmpl.native is not None) == (kernel == "native")
    _assert_close(correlate_candidates(spectra[idx], tmpl), cand)
    _assert_close(correlate_candidates(spectra, tmpl, index=idx), cand)
    _assert_close(correlate_pairwise(spectra, tmpl), pair)


@pytest.mark.parametrize("l_A,l_B,n_t,n_theta,c", [(20, 9, 11, 1, 3), (20, 9, 11, 16, 3), (12, 12, 1, 4, 2)])
@pytest.mark.parametrize("idx", [[[3, 0, 1], [1, 0, 3], [0, 3, 1]],              # a union of 3 of the 4 aerials
                                 [[0, 1, 2, 3], [3, 2, 1, 0], [1, 0, 3, 2]]])    # every aerial
def test_candidates_covering_the_database_are_scored_as_one_union(l_A, l_B, n_t, n_theta, c, idx, monkeypatch):
    """Candidates whose union is at most _UNION_FACTOR x K rows go through correlate_pairwise on that union (the
    evaluation's case: nearly every aerial reranked); the result is the brute-force reference's, as the per-query
    GEMMs' is."""
    from cbev.models import matching

    f_aerial, f_bev, mask = _maps(2, 3, c, l_A, l_B, a=4)
    templates, _ = rotate_templates(f_bev, mask, n_theta)
    idx = torch.tensor(idx)
    ref = torch.stack([torch.stack([_reference(f_aerial[a], templates[q], l_B, n_t) for a in idx[q].tolist()])
                       for q in range(3)])  # (Q, K, n_theta, n_t, n_t)
    spectra = aerial_spectrum(f_aerial, l_B, n_t)
    tmpl = template_spectrum(f_bev, mask, n_theta, l_A, n_t, kernel="torch")
    calls = []
    pairwise = matching.correlate_pairwise
    monkeypatch.setattr(matching, "correlate_pairwise", lambda a, t: calls.append(len(a)) or pairwise(a, t))
    union = correlate_candidates(spectra, tmpl, index=idx)
    assert calls == [len(set(idx.flatten().tolist()))]  # the union path ran, on the union's rows
    _assert_close(union, ref)
    monkeypatch.setattr(matching, "_UNION_FACTOR", 0.0)  # the per-query GEMMs
    _assert_close(correlate_candidates(spectra, tmpl, index=idx), ref)
    assert len(calls) == 1


@pytest.mark.parametrize("n_t", [8, 1])
def test_evaluation_spectra_in_chunks_equal_the_whole(n_t):
    """The evaluation's database spectra, built chunk by chunk into one tensor (as on a GPU), are the whole."""
    from cbev.eval.evaluate import aerial_spectra_on

    f_aerial = torch.randn(10, 3, 20, 20, generator=torch.Generator().manual_seed(3))
    whole = aerial_spectra_on(f_aerial, 9, n_t, torch.device("cpu"))
    chunked = aerial_spectra_on(f_aerial, 9, n_t, torch.device("cpu"), chunk=3)
    assert chunked.geometry == whole.geometry and chunked.channels == whole.channels
    torch.testing.assert_close(chunked.data, whole.data, rtol=0, atol=1e-6)


def test_reranking_leaves_a_gpu_whose_memory_the_spectra_would_fill(monkeypatch, capsys):
    from cbev.eval import evaluate

    gib = 2**30
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda device=None: (40 * gib, 80 * gib))
    cuda = torch.device("cuda", 0)
    # VIGOR at the paper's sizes: 90,618 references x 46 x 24 frequencies x 32 channels x 8 bytes = 25.6 GB,
    # more than half of the 42.9 GB (40 GiB) free
    assert evaluate.matching_device(cuda, 90_618, 32, 48, 19, 28) == torch.device("cpu")
    assert "25.6 GB" in capsys.readouterr().out
    assert evaluate.matching_device(cuda, 30_000, 32, 48, 19, 28) == cuda  # 8.5 GB
    assert evaluate.matching_device(torch.device("cpu"), 10**9, 32, 48, 19, 28) == torch.device("cpu")


def test_chunked_work_equals_whole(monkeypatch):
    # CPU work is cut into chunks by an intermediate-size budget; a tiny budget gives one item per chunk.
    from cbev.models import matching
    f_aerial, f_bev, mask = _maps(9, 2, 3, 20, 9, a=5)
    idx = torch.tensor([[4, 0, 2], [1, 3, 3]])
    spectra = aerial_spectrum(f_aerial, 9, 8)
    tmpl = template_spectrum(f_bev, mask, 8, 20, 8)
    whole_pair, whole_cand = correlate_pairwise(spectra, tmpl), correlate_candidates(spectra, tmpl, index=idx)
    monkeypatch.setattr(matching, "_CPU_CHUNK_BYTES", 1)
    assert len(matching._chunks(5, 100, torch.device("cpu"))) == 5
    torch.testing.assert_close(correlate_pairwise(spectra, tmpl), whole_pair)
    torch.testing.assert_close(correlate_candidates(spectra, tmpl, index=idx), whole_cand)
    inner_a = aerial_spectrum(f_aerial, 9, 1)
    inner_t = template_spectrum(f_bev, mask, 8, 20, 1)
    torch.testing.assert_close(correlate_candidates(inner_a, inner_t, index=idx),
                               correlate_candidates(inner_a[idx], inner_t))


def test_quarter_turn_volume_matches_rot90_templates():
    # Reference built without rotate_templates: templates turned by torch.rot90.
    f_aerial, f_bev, mask = _maps(3, 2, 3, 17, 8)
    vol = score_volume(f_aerial, f_bev, mask, 4, 7)
    for b in range(2):
        templates = torch.stack([torch.rot90(f_bev[b] * mask[b], -k, dims=(-2, -1)) for k in range(4)])
        _assert_close(vol[b], _reference(f_aerial[b], templates, 8, 7))


def test_mask_none_means_all_valid():
    f_aerial, f_bev, _ = _maps(4, 2, 2, 12, 5)
    _assert_close(score_volume(f_aerial, f_bev, None, 8, 6),
                  score_volume(f_aerial, f_bev, torch.ones(2, 1, 5, 5), 8, 6))


def test_inner_product_path_equals_fft_path():
    for l_A, l_B in ((12, 12), (13, 5)):
        f_aerial, f_bev, mask = _maps(5, 3, 4, l_A, l_B, a=5)
        assert match_geometry(l_A, l_B, 1).inner and not match_geometry(l_A, l_B, 1, "fft").inner
        fast = score_volume_pairwise(f_aerial, f_bev, mask, 16, 1)
        fft = score_volume_pairwise(f_aerial, f_bev, mask, 16, 1, method="fft")
        _assert_close(fast, fft)
        _assert_close(score_volume(f_aerial[:3], f_bev, mask, 16, 1),
                      score_volume(f_aerial[:3], f_bev, mask, 16, 1, method="fft"))


def test_n_t_too_large_names_both_sizes():
    f_aerial, f_bev, mask = _maps(6, 1, 2, 16, 7)
    with pytest.raises(ValueError, match=r"l_A = 16.*l_B = 7"):
        score_volume(f_aerial, f_bev, mask, 4, 11)
    with pytest.raises(ValueError, match=r"l_A = 16.*l_B = 7"):
        score_volume_pairwise(f_aerial, f_bev, mask, 4, 11)
    with pytest.raises(ValueError, match=r"l_A = 16.*l_B = 7"):
        aerial_spectrum(f_aerial, 7, 11)


def test_mismatched_spectra_are_refused():
    f_aerial, f_bev, mask = _maps(7, 1, 2, 16, 7)
    with pytest.raises(ValueError, match="do not match"):
        correlate_pairwise(aerial_spectrum(f_aerial, 7, 8), template_spectrum(f_bev, mask, 4, 16, 6))


def test_autocast_keeps_float32():
    f_aerial, f_bev, mask = _maps(8, 2, 3, 14, 6)
    ref = score_volume(f_aerial, f_bev, mask, 8, 7)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        vol = score_volume(f_aerial.bfloat16(), f_bev, mask, 8, 7)
    assert vol.dtype == torch.float32
    # Only the bfloat16 rounding of the input aerial map differs.
    _assert_close(vol, score_volume(f_aerial.bfloat16().float(), f_bev, mask, 8, 7))
    assert (vol - ref).abs().max() < 0.05 * ref.abs().max()


@pytest.mark.parametrize("l_B,n_theta,quarter", [(7, 4, 1), (6, 32, 3), (9, 8, 2), (8, 32, 0)])
def test_planted_pose_is_found(l_B, n_theta, quarter):
    l_A, n_t, c = 24, 14, 4
    g = _gen(10 + l_B)
    f_bev = torch.randn(1, c, l_B, l_B, generator=g)
    mask = torch.ones(1, 1, l_B, l_B)
    o = (l_A - l_B + 1 - n_t) // 2
    i0, j0 = int(torch.randint(0, n_t, (1,), generator=g)), int(torch.randint(0, n_t, (1,), generator=g))
    # A camera with heading theta sees the north-up patch turned counterclockwise by theta, so the
    # aerial map holds the BEV turned clockwise by theta.
    f_aerial = 0.3 * torch.randn(1, c, l_A, l_A, generator=g)
    f_aerial[0, :, i0 + o:i0 + o + l_B, j0 + o:j0 + o + l_B] = torch.rot90(f_bev[0], -quarter, dims=(-2, -1))
    vol = score_volume(f_aerial, f_bev, mask, n_theta, n_t)
    k0 = quarter * n_theta // 4
    assert divmod(int(vol[0].argmax()), n_t * n_t)[0] == k0
    assert divmod(divmod(int(vol[0].argmax()), n_t * n_t)[1], n_t) == (i0, j0)
    cam = (i0 + o + (l_B - 1) / 2, j0 + o + (l_B - 1) / 2)
    best = argmax_pose(vol, l_A, l_B)
    assert (best.row.item(), best.col.item(), best.heading.item()) == (cam[0], cam[1], 90.0 * quarter)
    sharp = vol / vol.abs().max() * 1e4  # a big inverse temperature puts all mass on the maximum
    pose = expected_pose(sharp, l_A, l_B)
    assert pose.row.item() == pytest.approx(cam[0], abs=1e-4)
    assert pose.col.item() == pytest.approx(cam[1], abs=1e-4)
    heading_err = (pose.heading.item() - 90.0 * quarter + 180.0) % 360.0 - 180.0
    assert abs(heading_err) < 1e-3


def test_gradcheck_float64():
    g = _gen(11)
    f_aerial = torch.randn(2, 2, 7, 7, generator=g, dtype=torch.float64, requires_grad=True)
    f_bev = torch.randn(2, 2, 4, 4, generator=g, dtype=torch.float64, requires_grad=True)
    mask = (torch.rand(2, 1, 4, 4, generator=g) > 0.3).double()
    assert torch.autograd.gradcheck(lambda a, b: score_volume(a, b, mask, 3, 3), (f_aerial, f_bev))
    assert torch.autograd.gradcheck(lambda a, b: score_volume_pairwise(a, b, mask, 3, 2), (f_aerial, f_bev))
    cube_a = torch.randn(2, 2, 4, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: score_volume_pairwise(a, b, mask, 5, 1), (cube_a, f_bev))


def test_float32_gradients_match_float64():
    g = _gen(14)
    f_aerial = torch.randn(3, 4, 20, 20, generator=g)
    f_bev = torch.randn(2, 4, 9, 9, generator=g)
    mask = (torch.rand(2, 1, 9, 9, generator=g) > 0.3).float()
    weights = torch.randn(2, 3, 8, 10, 10, generator=g)
    grads = []
    for dtype in (torch.float32, torch.float64):
        a = f_aerial.to(dtype).clone().requires_grad_()
        b = f_bev.to(dtype).clone().requires_grad_()
        (score_volume_pairwise(a, b, mask.to(dtype), 8, 10) * weights.to(dtype)).sum().backward()
        grads.append((a.grad, b.grad))
    for g32, g64 in zip(*grads):
        _assert_close(g32, g64)


def test_cached_constants_survive_inference_mode():
    # Grids and DFT matrices are cached; a first call under inference_mode must not poison training.
    from cbev.models import bev_projection, matching
    for fn in (matching._rotation_grid, matching._rotation_grid_cpu, matching._template_dft_matrices,
               matching._inverse_matrices, matching._native_constants, bev_projection._polar_grid):
        fn.cache_clear()
    f_aerial, f_bev, mask = _maps(15, 2, 3, 17, 6)
    with torch.inference_mode():
        first = score_volume_pairwise(f_aerial, f_bev, mask, 4, 9)
        bev_projection.polar_to_cartesian(torch.randn(1, 2, 4, 8), 7)
    a = f_aerial.clone().requires_grad_()
    polar = torch.randn(1, 2, 4, 8, requires_grad=True)
    vol = score_volume_pairwise(a, f_bev, mask, 4, 9)
    (vol.sum() + bev_projection.polar_to_cartesian(polar, 7)[0].sum()).backward()
    assert a.grad is not None and polar.grad is not None
    torch.testing.assert_close(vol.detach(), first)


def test_retrieval_score_and_probability_map():
    g = _gen(12)
    vol = torch.randn(3, 4, 5, 5, generator=g, dtype=torch.float64)
    torch.testing.assert_close(retrieval_score(vol), vol.reshape(3, -1).exp().sum(-1).log())
    pm = pose_probability_map(vol)
    assert pm.shape == (3, 5, 5)
    torch.testing.assert_close(pm, vol.reshape(3, -1).softmax(-1).reshape(3, 4, 5, 5).sum(1))
    torch.testing.assert_close(pm.sum((-2, -1)), torch.ones(3, dtype=torch.float64))


def test_expected_pose_means():
    l_A, l_B, n_t, n_theta = 20, 7, 8, 36
    # Two equal peaks at headings 350 and 10 deg, rows 2 and 4, column 5: circular mean 0, row mean 3.
    vol = torch.full((n_theta, n_t, n_t), -1e4, dtype=torch.float64)
    vol[35, 2, 5] = 0.0
    vol[1, 4, 5] = 0.0
    pose = expected_pose(vol, l_A, l_B)
    cells = hypothesis_cells(l_A, l_B, n_t, dtype=torch.float64)
    o = (l_A - l_B + 1 - n_t) // 2
    assert cells[0].item() == o + (l_B - 1) / 2
    assert pose.row.item() == pytest.approx(cells[3].item())
    assert pose.col.item() == pytest.approx(cells[5].item())
    assert min(pose.heading.item(), 360.0 - pose.heading.item()) < 1e-9
    # Uniform weights: the mean is the grid centre, here (l_A - l_B + 1 - n_t even) the aerial map's centre.
    flat = expected_pose(torch.zeros(2, 4, n_t, n_t), l_A, l_B)
    assert flat.row.shape == (2,)
    torch.testing.assert_close(flat.row, torch.full((2,), (l_A - 1) / 2))
    torch.testing.assert_close(flat.col, torch.full((2,), (l_A - 1) / 2))


def test_keep_freed_memory_applies_on_glibc():
    """The allocator setting the model commands and benchmarks rely on takes effect on Linux with glibc."""
    import platform
    import sys

    from cbev.malloc import keep_freed_memory

    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc only")
    assert keep_freed_memory() is True
