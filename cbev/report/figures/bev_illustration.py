"""Fig. 3: how a trained stage-2 model turns a panorama into its BEV map.

Panels: the panorama; its feature map F_P (h x w); the attention of the depth bins over each column
(the expected image row of each bin); the polar BEV F_B^polar (d depths x w azimuths); the cartesian
BEV F_B (l_B x l_B, camera at the centre, forward up) and its valid mask. Feature maps are shown as
the first three principal components of F_B^polar: F_B^polar and F_B (resampled from it) share one
colour scale, so the same colour is the same feature in both; F_P is projected on the same axes and
scaled to its own range (column attention averages features, so F_P spreads wider).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from cbev.data.dataset import PreparedData, roll_heading
from cbev.report.figures.inference import BEVStages, TestQueries, bev_stages, open_model
from cbev.report.figures.output import figure_style, new_figure

INVALID = np.array([0.85, 0.85, 0.85])  # grey for cells outside the valid disc


def pca3(fit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean, basis (c, 3) and 1st / 99th percentiles of the projections of `fit` (N, c) on its first three
    principal components; each component's sign makes its largest loading positive (a stable colouring)."""
    x = fit.double()
    mean = x.mean(0)
    _, _, vh = torch.linalg.svd(x - mean, full_matrices=False)
    basis = vh[:3].T
    if basis.shape[1] < 3:  # fewer than three channels: pad with zero components
        basis = torch.cat([basis, basis.new_zeros(basis.shape[0], 3 - basis.shape[1])], 1)
    sign = torch.sign(basis.gather(0, basis.abs().argmax(0, keepdim=True)))
    basis = basis * torch.where(sign == 0, 1.0, sign)
    proj = (x - mean) @ basis
    return mean, basis, torch.quantile(proj, 0.01, dim=0), torch.quantile(proj, 0.99, dim=0)


def to_rgb(features: torch.Tensor, pca: tuple) -> np.ndarray:
    """(c, H, W) features -> (H, W, 3) colours in [0, 1] through the given PCA."""
    mean, basis, lo, hi = pca
    c, h, w = features.shape
    proj = (features.double().reshape(c, -1).T - mean) @ basis
    rgb = ((proj - lo) / (hi - lo).clamp_min(1e-12)).clamp(0, 1)
    return rgb.T.reshape(3, h, w).permute(1, 2, 0).numpy()


def draw_bev_illustration(pano: np.ndarray, s: BEVStages, cell_m: float, title: str = "") -> Figure:
    """pano: the uint8 panorama fed to the model; cell_m: metres per BEV cell."""
    c, d, w = s.polar.shape
    l_B = s.f_bev.shape[-1]
    pca = pca3(s.polar.reshape(c, -1).T)
    mean, basis = pca[:2]
    proj_p = (s.f_p.double().reshape(c, -1).T - mean) @ basis
    pca_p = (mean, basis, torch.quantile(proj_p, 0.01, dim=0), torch.quantile(proj_p, 0.99, dim=0))
    radius_m = l_B / 2.0 * cell_m
    aspect = pano.shape[1] / pano.shape[0]
    with figure_style():
        fig = new_figure(10.0, 6.4)
        grid = fig.add_gridspec(2, 3, height_ratios=[1.0, 1.25])
        top = grid[0, :].subgridspec(1, 2)
        az_ticks = np.array([-180, -90, 0, 90, 180])
        az_labels = ["back", "left", "forward", "right", "back"]

        ax = fig.add_subplot(top[0, 0])
        ax.imshow(pano, extent=(-180, 180, -90 * 2 / aspect, 90 * 2 / aspect), aspect="auto")
        ax.set_xticks(az_ticks, az_labels)
        ax.set_yticks([])
        ax.set_title("street-view panorama (input)")

        ax = fig.add_subplot(top[0, 1])
        h = s.f_p.shape[1]
        ax.imshow(to_rgb(s.f_p, pca_p), extent=(-180, 180, h, 0), aspect="auto", interpolation="nearest")
        # The depth bins' expected image row per column: where each bin looks.
        rows = (s.depth * (torch.arange(h, dtype=s.depth.dtype) + 0.5)[None, :, None]).sum(1)  # (d, w)
        az = (np.arange(w) + 0.5) / w * 360.0 - 180.0
        colours = colormaps["cool"](np.linspace(0.0, 1.0, d))
        for k in range(d):
            ax.plot(az, rows[k].numpy(), color=colours[k], linewidth=1.0)
        ax.set_xticks(az_ticks, az_labels)
        ax.set_ylabel("feature row")
        ax.set_title(f"panorama features $F_P$ ({h} x {w}); lines: where each depth bin looks\n"
                     "(attention-weighted row, near bins cyan, far bins magenta)")

        ax = fig.add_subplot(grid[1, 0])
        depth_m = np.linspace(0.0, radius_m, d)
        step = depth_m[1] - depth_m[0]
        # Rows are depth bins, the camera at the bottom, as if looking out along every column.
        ax.imshow(to_rgb(s.polar, pca)[::-1], extent=(-180, 180, -step / 2, radius_m + step / 2), aspect="auto",
                  interpolation="nearest")
        ax.set_xticks(az_ticks, az_labels)
        ticks = depth_m[::max(1, d // 6)]
        ax.set_yticks(ticks, [f"{t:.0f}" for t in ticks])
        ax.set_xlabel("azimuth (clockwise from forward)")
        ax.set_ylabel("depth bin (m)")
        ax.set_title(f"polar BEV $F_B^{{polar}}$ ({d} depths x {w} azimuths)")

        half = l_B / 2.0 * cell_m
        extent = (-half, half, -half, half)  # x right, y forward (up)
        rgb = to_rgb(s.f_bev, pca)
        valid = s.mask.numpy() > 0
        rgb[~valid] = INVALID
        ax = fig.add_subplot(grid[1, 1])
        ax.imshow(rgb, extent=extent, interpolation="nearest")
        ax.add_patch(Circle((0, 0), radius_m, fill=False, edgecolor="black", linewidth=0.8, linestyle="--"))
        ax.annotate("", xy=(0, 0.45 * half), xytext=(0, 0),
                    arrowprops={"arrowstyle": "-|>", "color": "white", "lw": 1.4, "shrinkA": 0, "shrinkB": 0})
        ax.plot([0], [0], marker="o", color="white", markeredgecolor="black", markersize=4)
        ax.set_xlabel("right (m)")
        ax.set_ylabel("forward (m)")
        ax.set_title(f"cartesian BEV $F_B$ ({l_B} x {l_B}, {cell_m:.2f} m cells)")

        ax = fig.add_subplot(grid[1, 2])
        ax.imshow(valid, extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.add_patch(Circle((0, 0), radius_m, fill=False, edgecolor="#d1472c", linewidth=1.0))
        ax.set_xlabel("right (m)")
        ax.set_title(f"valid mask ({int(valid.sum())} of {l_B * l_B} cells)")
        if title:
            fig.suptitle(title)
    return fig


def bev_figure(prepared: str | Path, stage2: str | Path, benchmark: str, orientation: str,
               config: dict) -> Figure:
    """The figure for one seeded random test panorama of a prepared folder, from a trained stage-2 model."""
    data = PreparedData.open(prepared)
    seed = int(config["seed"])
    test = TestQueries.of(data, benchmark, orientation, seed)
    i = int(test.sample(1, seed)[0])
    model = open_model(stage2, config)
    stride = torch.load(stage2, map_location="cpu", weights_only=True)["model_config"]["stage2"]["stride"]
    pano = np.asarray(data.arrays["pano"][int(test.rows[i])])
    heading = float(test.headings[i])
    stages = bev_stages(model, pano, heading)
    shown = roll_heading(pano, heading) if heading else pano
    cell_m = float(stride) * float(data.references["m_per_px_stage2"].iloc[int(test.positives[i])])
    q = data.queries.iloc[int(test.rows[i])]
    where = q["city"] or data.folder.name
    return draw_bev_illustration(shown, stages, cell_m,
                                 f"Panorama to BEV with the trained C-BEV model ({where}, {orientation} orientation)")
