"""Panorama features -> BEV map in the camera frame, by attention along image columns and polar resampling.

Column u of a panorama feature map of width w looks at azimuth ((u + 0.5) / w - 0.5) * 360 degrees
clockwise from the camera's forward direction. The polar BEV has one angle per column and d depth bins
spaced linearly from 0 to the BEV radius R = l_B / 2 cells (bin k at r_k = k R / (d - 1)). The cartesian
BEV (l_B x l_B) has the camera at ((l_B - 1) / 2, (l_B - 1) / 2), forward = up: the point at distance r
and relative azimuth a is at row = c - r cos a, col = c + r sin a (cbev/geo.py). Distances are in BEV
cells; metres = cells x the cell size of the aerial feature map.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cbev.models.matching import constant_cache

__all__ = ["column_azimuths", "depth_bin_centres", "bev_cell_polar", "bev_mask", "polar_attention",
           "polar_to_cartesian", "PolarToCartesianBEV", "BEVProjection"]


def column_azimuths(w: int) -> Tensor:
    """Azimuth (w,) in degrees clockwise from forward of each panorama column."""
    return ((torch.arange(w, dtype=torch.float64) + 0.5) / w - 0.5) * 360.0


def depth_bin_centres(depth_bins: int, l_B: int) -> Tensor:
    """Distance (d,) in cells of each depth bin: linspace(0, l_B / 2, d)."""
    if depth_bins < 2:
        raise ValueError(f"depth_bins = {depth_bins} must be at least 2 (bins at 0 and at the radius l_B / 2)")
    return torch.linspace(0.0, l_B / 2.0, depth_bins, dtype=torch.float64)


def bev_cell_polar(l_B: int) -> tuple[Tensor, Tensor]:
    """Distance to the camera (cells) and azimuth (degrees clockwise from forward, in [-180, 180]) of each cell."""
    d = torch.arange(l_B, dtype=torch.float64) - (l_B - 1) / 2.0
    dy, dx = d[:, None].expand(l_B, l_B), d[None, :].expand(l_B, l_B)
    # row = c - r cos a, col = c + r sin a  =>  r cos a = -dy, r sin a = dx.
    return torch.hypot(dx, dy), torch.rad2deg(torch.atan2(dx, -dy))


def bev_mask(l_B: int, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None) -> Tensor:
    """Valid cells (1, 1, l_B, l_B): distance to the camera at most l_B / 2 cells (1.0 valid, 0.0 not)."""
    r, _ = bev_cell_polar(l_B)
    return (r <= l_B / 2.0).to(dtype=dtype, device=device)[None, None]


def polar_attention(f_p: Tensor, depth_logits: Tensor) -> Tensor:
    """Polar BEV (B, C, d, w): each depth bin averages its column of f_p (B, C, h, w) with weights
    softmax over h of depth_logits (B, d, h, w)."""
    if f_p.dim() != 4 or depth_logits.dim() != 4 or f_p.shape[0] != depth_logits.shape[0] \
            or f_p.shape[2:] != depth_logits.shape[2:]:
        raise ValueError(f"f_p (B, C, h, w) and depth_logits (B, d, h, w) disagree: "
                         f"{tuple(f_p.shape)} vs {tuple(depth_logits.shape)}")
    weights = torch.softmax(depth_logits, dim=2)
    return torch.einsum("bkvu,bcvu->bcku", weights, f_p)


@constant_cache
def _polar_grid(l_B: int, w: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """grid_sample grid (1, l_B, l_B, 2) into a polar map padded circularly to width w + 2 (align_corners=True).

    Cached per device; never modified in place.
    """
    r, a = bev_cell_polar(l_B)
    u = (a / 360.0 + 0.5) * w - 0.5 + 1.0  # column in the padded map, in [0.5, w + 0.5]
    x = 2.0 * u / (w + 1) - 1.0
    y = 2.0 * r / (l_B / 2.0) - 1.0  # bin index r / R * (d - 1), normalised; beyond R clamps (masked anyway)
    return torch.stack([x, y], dim=-1)[None].to(dtype=dtype, device=device)


def polar_to_cartesian(f_polar: Tensor, l_B: int) -> tuple[Tensor, Tensor]:
    """Resample a polar BEV (B, C, d, w) bilinearly to the cartesian BEV (B, C, l_B, l_B); returns (f_bev, mask).

    The polar map is padded by one column on each side from the opposite end so that sampling wraps in
    azimuth; the camera cell (odd l_B) is the mean of bin 0 over all azimuths; cells outside the valid disc
    (distance > l_B / 2) are zero in f_bev and 0 in mask (B, 1, l_B, l_B).
    """
    b, _, d, w = f_polar.shape
    depth_bin_centres(d, l_B)  # validates d
    padded = torch.cat([f_polar[..., -1:], f_polar, f_polar[..., :1]], dim=-1)
    grid = _polar_grid(l_B, w, f_polar.dtype, f_polar.device).expand(b, -1, -1, -1)
    f_bev = F.grid_sample(padded, grid, mode="bilinear", padding_mode="border", align_corners=True)
    if l_B % 2 == 1:
        # The camera cell (r = 0) has no azimuth: it takes bin 0 of all columns, so that rolling the
        # panorama by a quarter of its width turns the BEV by exactly 90 degrees.
        centre = torch.zeros(l_B, l_B, dtype=torch.bool, device=f_polar.device)
        centre[l_B // 2, l_B // 2] = True
        f_bev = torch.where(centre, f_polar[..., 0, :].mean(dim=-1)[..., None, None], f_bev)
    mask = bev_mask(l_B, dtype=f_polar.dtype, device=f_polar.device).expand(b, -1, -1, -1)
    return f_bev * mask, mask


class PolarToCartesianBEV(nn.Module):
    """Module form of `polar_to_cartesian` for a fixed BEV side l_B."""

    def __init__(self, l_B: int) -> None:
        super().__init__()
        self.l_B = int(l_B)

    def forward(self, f_polar: Tensor) -> tuple[Tensor, Tensor]:
        return polar_to_cartesian(f_polar, self.l_B)

    def extra_repr(self) -> str:
        return f"l_B={self.l_B}"


class BEVProjection(nn.Module):
    """F_P (B, in_channels, h, w) -> (F_B (B, out_channels, l_B, l_B), mask (B, 1, l_B, l_B)).

    A 1x1 conv predicts d depth logits per pixel, another 1x1 conv maps features to out_channels (done
    before the attention: the attention weights sum to one per bin, so the order does not change the
    result and the narrower features are cheaper to average), then column attention and polar resampling.
    """

    def __init__(self, in_channels: int, out_channels: int, depth_bins: int, l_B: int) -> None:
        super().__init__()
        depth_bin_centres(depth_bins, l_B)
        self.depth_head = nn.Conv2d(in_channels, depth_bins, kernel_size=1)
        self.feature_head = nn.Conv2d(in_channels, out_channels, kernel_size=1)
        self.to_cartesian = PolarToCartesianBEV(l_B)

    def forward(self, f_p: Tensor) -> tuple[Tensor, Tensor]:
        polar = polar_attention(self.feature_head(f_p), self.depth_head(f_p))
        return self.to_cartesian(polar)
