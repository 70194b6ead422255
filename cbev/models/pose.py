"""Retrieval score and 3-DoF pose from a score volume (..., n_theta, n_t, n_t) of raw logits.

Slice i is the heading i * 360 / n_theta degrees clockwise from north; translation index (i, j) puts the
camera at aerial-map cell (i + o + (l_B - 1) / 2, j + o + (l_B - 1) / 2) with o = (l_A - l_B + 1 - n_t) // 2
(rows south, columns east), as in cbev.models.matching.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from cbev.models.matching import match_geometry, rotation_angles

__all__ = ["Pose", "hypothesis_cells", "hypothesis_headings", "retrieval_score", "pose_probabilities",
           "pose_probability_map", "expected_pose", "argmax_pose", "position_errors_m"]


class Pose(NamedTuple):
    """Camera pose on the aerial map: row, col in aerial-map cells, heading in degrees clockwise from north."""

    row: Tensor
    col: Tensor
    heading: Tensor


def _check_volume(volume: Tensor) -> None:
    if volume.dim() < 3 or volume.shape[-1] != volume.shape[-2]:
        raise ValueError(f"score volume must be (..., n_theta, n_t, n_t), got {tuple(volume.shape)}")


def hypothesis_cells(l_A: int, l_B: int, n_t: int, dtype: torch.dtype = torch.float32,
                     device: torch.device | str | None = None) -> Tensor:
    """Aerial-map cell coordinate (n_t,) of each translation index, the same for rows and columns."""
    g = match_geometry(l_A, l_B, n_t)
    return torch.arange(n_t, dtype=dtype, device=device) + (g.offset + (l_B - 1) / 2.0)


def hypothesis_headings(n_theta: int, dtype: torch.dtype = torch.float32,
                        device: torch.device | str | None = None) -> Tensor:
    """Heading (n_theta,) of each slice in degrees clockwise from north."""
    return rotation_angles(n_theta).to(dtype=dtype, device=device)


def retrieval_score(volume: Tensor) -> Tensor:
    """Match score s = logsumexp over all pose hypotheses: (..., n_theta, n_t, n_t) -> (...)."""
    _check_volume(volume)
    return torch.logsumexp(volume.flatten(-3), dim=-1)


def pose_probabilities(volume: Tensor) -> Tensor:
    """Softmax over all pose hypotheses of each volume (same shape as volume)."""
    _check_volume(volume)
    return torch.softmax(volume.flatten(-3), dim=-1).reshape(volume.shape)


def pose_probability_map(volume: Tensor) -> Tensor:
    """Probability of each translation, marginalised over rotations: (..., n_theta, n_t, n_t) -> (..., n_t, n_t)."""
    return pose_probabilities(volume).sum(dim=-3)


def expected_pose(volume: Tensor, l_A: int, l_B: int) -> Pose:
    """Softmax-weighted mean pose: mean translation cell and circular mean heading (via weighted cos, sin).

    Each output has the volume's leading shape (...). The heading of a distribution with zero resultant
    vector is undefined; atan2 then returns 0.
    """
    p = pose_probabilities(volume)
    n_theta, n_t = volume.shape[-3], volume.shape[-1]
    cells = hypothesis_cells(l_A, l_B, n_t, dtype=p.dtype, device=p.device)
    p_t = p.sum(dim=-3)  # (..., n_t, n_t)
    row = (p_t.sum(dim=-1) * cells).sum(dim=-1)
    col = (p_t.sum(dim=-2) * cells).sum(dim=-1)
    p_theta = p.sum(dim=(-2, -1))  # (..., n_theta)
    ang = torch.deg2rad(hypothesis_headings(n_theta, dtype=p.dtype, device=p.device))
    heading = torch.rad2deg(torch.atan2((p_theta * torch.sin(ang)).sum(-1), (p_theta * torch.cos(ang)).sum(-1)))
    return Pose(row, col, torch.remainder(heading, 360.0))


def argmax_pose(volume: Tensor, l_A: int, l_B: int) -> Pose:
    """Pose of the highest-scoring hypothesis (first one on ties)."""
    _check_volume(volume)
    n_theta, n_t = volume.shape[-3], volume.shape[-1]
    flat = volume.flatten(-3).argmax(dim=-1)
    k, rem = flat // (n_t * n_t), flat % (n_t * n_t)
    i, j = rem // n_t, rem % n_t
    base = match_geometry(l_A, l_B, n_t).offset + (l_B - 1) / 2.0
    dtype = volume.dtype if volume.is_floating_point() else torch.float32
    return Pose(i.to(dtype) + base, j.to(dtype) + base, k.to(dtype) * (360.0 / n_theta))


def position_errors_m(row_cells, col_cells, stride: float, true_row_px, true_col_px, m_per_px) -> np.ndarray:
    """Metric distance between a pose's translation (aerial-map cells, as `expected_pose` returns it) and
    the true camera pixel of the aerial image the map was computed from.

    Cell i of a stride-s map covers pixels [s i, s (i + 1)): its centre is at s (i + 0.5). `m_per_px`:
    the image's ground resolution (scalar or one per pair).
    """
    row, col = np.asarray(row_cells), np.asarray(col_cells)
    return np.hypot((row + 0.5) * stride - np.asarray(true_row_px),
                    (col + 0.5) * stride - np.asarray(true_col_px)) * np.asarray(m_per_px)
