"""Panorama -> BEV projection: column attention, polar resampling geometry, mask, wrap-around, gradients."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from cbev.models.bev_projection import (BEVProjection, bev_mask, column_azimuths, depth_bin_centres,
                                        polar_attention, polar_to_cartesian)
from cbev.models.matching import rotate_templates


def _column_feature(h: int, w: int, u0: int, v0: int) -> torch.Tensor:
    """One-channel panorama features (1, 1, h, w): 1 at row v0 of column u0, 0 elsewhere."""
    f = torch.zeros(1, 1, h, w, dtype=torch.float64)
    f[0, 0, v0, u0] = 1.0
    return f


def _depth_logits(d: int, h: int, w: int, k0: int, v0: int, v_other: int) -> torch.Tensor:
    """Hand-set logits: bin k0 attends to row v0, every other bin to row v_other."""
    logits = torch.full((1, d, h, w), -60.0, dtype=torch.float64)
    logits[0, :, v_other] = 60.0
    logits[0, k0, :] = -60.0
    logits[0, k0, v0] = 60.0
    return logits


def test_polar_attention_is_softmax_weighted_column_mean():
    g = torch.Generator().manual_seed(0)
    f_p = torch.randn(2, 3, 5, 4, generator=g, dtype=torch.float64)
    logits = torch.randn(2, 6, 5, 4, generator=g, dtype=torch.float64)
    polar = polar_attention(f_p, logits)
    assert polar.shape == (2, 3, 6, 4)
    w = logits.exp() / logits.exp().sum(dim=2, keepdim=True)
    for k in range(6):
        for u in range(4):
            expected = (w[:, k, :, u][:, None, :] * f_p[:, :, :, u]).sum(-1)
            torch.testing.assert_close(polar[:, :, k, u], expected)


# (w, column, drow, dcol): the feature at distance r along the column's azimuth; north = up, east = right.
DIRECTIONS = [(9, 4, -1, 0),    # azimuth 0: straight ahead = north for heading 0 = up
              (6, 4, 0, 1),     # azimuth 90: east = right
              (6, 1, 0, -1),    # azimuth -90: west = left
              (10, 7, 0, 1)]


@pytest.mark.parametrize("w,u0,drow,dcol", DIRECTIONS)
def test_column_feature_lands_on_its_cell(w, u0, drow, dcol):
    l_B, d, h = 9, 10, 7  # bins at 0, 0.5, ..., 4.5 cells: bin 6 at exactly 3 cells
    k0, r = 6, 3.0
    assert depth_bin_centres(d, l_B)[k0].item() == r
    assert column_azimuths(w)[u0].item() == pytest.approx(np.degrees(np.arctan2(dcol, -drow)))
    f_p = _column_feature(h, w, u0, v0=2)
    polar = polar_attention(f_p, _depth_logits(d, h, w, k0, v0=2, v_other=5))
    torch.testing.assert_close(polar[0, 0, k0, u0], torch.tensor(1.0, dtype=torch.float64))
    f_bev, mask = polar_to_cartesian(polar, l_B)
    assert f_bev.shape == (1, 1, l_B, l_B) and mask.shape == (1, 1, l_B, l_B)
    c = (l_B - 1) // 2
    row, col = int(c + drow * r), int(c + dcol * r)
    torch.testing.assert_close(f_bev[0, 0, row, col], torch.tensor(1.0, dtype=torch.float64))
    assert divmod(int(f_bev[0, 0].argmax()), l_B) == (row, col)


def test_back_of_panorama_wraps_around():
    # Azimuth 180 (straight behind = south for heading 0) lies between the last and the first column.
    l_B, d, h, w = 9, 10, 4, 8
    c, k0 = (l_B - 1) // 2, 6  # 3 cells
    for u0 in (0, w - 1):
        f_p = _column_feature(h, w, u0, v0=1)
        f_bev, _ = polar_to_cartesian(polar_attention(f_p, _depth_logits(d, h, w, k0, v0=1, v_other=3)), l_B)
        torch.testing.assert_close(f_bev[0, 0, c + 3, c], torch.tensor(0.5, dtype=torch.float64))
    both = _column_feature(h, w, 0, v0=1) + _column_feature(h, w, w - 1, v0=1)
    f_bev, _ = polar_to_cartesian(polar_attention(both, _depth_logits(d, h, w, k0, v0=1, v_other=3)), l_B)
    torch.testing.assert_close(f_bev[0, 0, c + 3, c], torch.tensor(1.0, dtype=torch.float64))
    # A polar map constant in azimuth gives a BEV without a seam (every cell at the same radius equal).
    ring = torch.zeros(1, 1, d, w, dtype=torch.float64)
    ring[0, 0, k0] = 1.0
    f_bev, _ = polar_to_cartesian(ring, l_B)
    on_ring = f_bev[0, 0][[c - 3, c + 3, c, c], [c, c, c - 3, c + 3]]
    torch.testing.assert_close(on_ring, torch.ones(4, dtype=torch.float64))


@pytest.mark.parametrize("l_B", [19, 20, 48])
def test_mask_is_disc_of_radius_half_side(l_B):
    mask = bev_mask(l_B)
    centre = (l_B - 1) / 2
    rows, cols = np.mgrid[0:l_B, 0:l_B]
    expected = ((rows - centre) ** 2 + (cols - centre) ** 2 <= (l_B / 2) ** 2).astype(np.float32)
    np.testing.assert_array_equal(mask[0, 0].numpy(), expected)
    assert mask[0, 0, 0, 0] == 0 and mask[0, 0, l_B // 2, 0] == 1  # corner outside, edge midpoint inside
    f_bev, m = polar_to_cartesian(torch.ones(2, 3, 8, 16), l_B)
    torch.testing.assert_close(f_bev, m.expand(2, 3, l_B, l_B))


@pytest.mark.parametrize("l_B", [11, 12])
@pytest.mark.parametrize("quarter", [1, 2, 3])
def test_rolled_panorama_gives_rotated_bev(l_B, quarter):
    # A camera with heading theta sees the north-aligned panorama rolled left by theta / 360 * w
    # (cbev/geo.py); its BEV (camera frame) turned clockwise by theta is the north-up BEV.
    g = torch.Generator().manual_seed(1)
    h, w, d = 6, 16, 7
    f_p = torch.randn(1, 3, h, w, generator=g, dtype=torch.float64)
    logits = torch.randn(1, d, h, w, generator=g, dtype=torch.float64)
    north, mask = polar_to_cartesian(polar_attention(f_p, logits), l_B)
    shift = -quarter * w // 4
    rolled = torch.roll(f_p, shift, dims=-1), torch.roll(logits, shift, dims=-1)
    camera, _ = polar_to_cartesian(polar_attention(*rolled), l_B)
    turned, _ = rotate_templates(camera, mask, 4)
    torch.testing.assert_close(turned[:, quarter], north, rtol=0, atol=1e-9)


def test_module_shapes_and_gradients():
    g = torch.Generator().manual_seed(2)
    module = BEVProjection(in_channels=5, out_channels=4, depth_bins=6, l_B=9)
    f_p = torch.randn(2, 5, 8, 12, generator=g, requires_grad=True)
    f_bev, mask = module(f_p)
    assert f_bev.shape == (2, 4, 9, 9) and mask.shape == (2, 1, 9, 9)
    (f_bev * torch.randn(2, 4, 9, 9, generator=g)).sum().backward()
    assert f_p.grad is not None and f_p.grad.abs().sum() > 0
    for name, p in module.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert torch.all(f_bev.detach()[mask.expand_as(f_bev) == 0] == 0)


def test_gradcheck_projection_float64():
    g = torch.Generator().manual_seed(3)
    f_p = torch.randn(1, 2, 4, 6, generator=g, dtype=torch.float64, requires_grad=True)
    logits = torch.randn(1, 3, 4, 6, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: polar_to_cartesian(polar_attention(a, b), 5)[0], (f_p, logits))


def test_too_few_depth_bins_are_refused():
    with pytest.raises(ValueError, match="depth_bins = 1"):
        BEVProjection(4, 4, depth_bins=1, l_B=9)
