"""Localise one street-view panorama against aerial images with a trained C-BEV (stage-2) model.

Each aerial is prepared as `cbev prepare` prepares the model's dataset (resized to the config's fixed metric
pixel size, centre-cropped or padded to `aerial_px`), the panorama is resized to `pano_size`, and every
aerial gets the model's full pose volume (translations x headings). Per aerial: its score (log-sum-exp
of the volume, as reranking scores a candidate), the probability that the camera is on it (softmax of the
scores over the aerials given), and the expected pose turned into latitude, longitude and heading.

Aerials come with their centre and ground size: VIGOR's file names (`satellite_<lat>_<lon>.png`, 640
native pixels at zoom 20) or a CSV (path, lat, lon, side_m). Positions are Web Mercator offsets from the
aerial's centre, the convention of VIGOR's labels.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError

from cbev import geo
from cbev.config import stage2_aerial_px
from cbev.data.dataset import roll_heading
from cbev.data.prepare import crop_or_pad_offset, metric_scale, panorama_array, resize_metric
from cbev.data.vigor import ZOOM, parse_aerial_names, tile_side_m
from cbev.errors import DataError
from cbev.inference import bev_maps
from cbev.models.matching import score_volume
from cbev.models.pose import expected_pose, hypothesis_cells, pose_probability_map

AERIAL_CSV_COLUMNS = ("path", "lat", "lon", "side_m")


@dataclass(frozen=True)
class Aerial:
    """One aerial image with its centre (degrees) and the ground its side covers (metres)."""

    path: Path
    lat: float
    lon: float
    side_m: float


@dataclass(frozen=True)
class Localization:
    """The camera on one aerial: expected pose, score, probability among the aerials, pose probability map."""

    aerial: Aerial
    lat: float
    lon: float
    heading_deg: float          # clockwise from north; the given heading when one was given
    east_m: float               # offset of the camera from the aerial's centre
    north_m: float
    score: float                # log-sum-exp of the pose volume
    probability: float          # softmax of the scores over the aerials given
    pose_map: np.ndarray        # (n_t, n_t) probability of each translation hypothesis (rows south)
    hypothesis_px: np.ndarray   # (n_t,) pixel of each hypothesis row / column in `image`
    image: np.ndarray           # the aerial as the model saw it (aerial_px square, uint8)
    m_per_px: float             # ground resolution of `image`
    camera_px: tuple[float, float]  # (row, col) of the expected position in `image`


def vigor_aerials(paths: list[str | Path]) -> list[Aerial]:
    """Aerials named as VIGOR's (`satellite_<lat>_<lon>.png`): 640 native pixels at zoom 20."""
    paths = [Path(p) for p in paths]
    for p in paths:
        if not p.is_file():
            raise DataError("aerial image not found", path=p)
    lat, lon = parse_aerial_names([p.name for p in paths])
    side = tile_side_m(lat)
    return [Aerial(p, float(a), float(o), float(s)) for p, a, o, s in zip(paths, lat, lon, side)]


def csv_aerials(path: str | Path) -> list[Aerial]:
    """Aerials listed in a CSV with columns path, lat, lon, side_m (paths relative to the CSV's folder)."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            missing = [c for c in AERIAL_CSV_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise DataError(f"aerial list lacks column {missing[0]}", path=path, line=1, key=missing[0])
            out = []
            for line, row in enumerate(reader, start=2):
                try:
                    lat, lon, side = float(row["lat"]), float(row["lon"]), float(row["side_m"])
                except (TypeError, ValueError):
                    raise DataError("lat, lon and side_m must be numbers", path=path, line=line) from None
                if not (-90 <= lat <= 90 and side > 0):
                    raise DataError("lat must lie in [-90, 90] and side_m be positive", path=path, line=line)
                image = (path.parent / row["path"]) if not Path(row["path"]).is_absolute() else Path(row["path"])
                if not image.is_file():
                    raise DataError(f"aerial image {row['path']} not found", path=path, line=line, key="path")
                out.append(Aerial(image, lat, lon, side))
    except FileNotFoundError:
        raise DataError("aerial list not found", path=path) from None
    if not out:
        raise DataError("aerial list names no image", path=path)
    return out


def _open_rgb(path: Path, what: str) -> Image.Image:
    try:
        with Image.open(path) as image:
            return image.convert("RGB")
    except (UnidentifiedImageError, OSError) as exc:
        raise DataError(f"{what} is not an image PIL can read ({exc.__class__.__name__})", path=path) from None


def load_panorama(path: str | Path, pano_size: tuple[int, int], band_deg: float | None = None) -> np.ndarray:
    """An equirectangular panorama (width twice its height, north-aligned or with a known heading),
    prepared as the model's data were: cut to +-band_deg of elevation (the dataset's pano_band_deg) if
    given, resized to the model's (H, W)."""
    path = Path(path)
    if not path.is_file():
        raise DataError("panorama not found", path=path)
    image = _open_rgb(path, "panorama")
    w, h = image.size
    if abs(w / h - 2.0) > 0.05 * 2.0 and abs(w / h - pano_size[1] / pano_size[0]) > 0.05:
        raise DataError(f"panorama is {w} x {h} px; an equirectangular panorama is twice as wide as high "
                        f"(or {pano_size[1]} x {pano_size[0]} as the model's data)", path=path)
    return panorama_array(image, tuple(pano_size), band_deg, path)


def load_aerial(aerial: Aerial, m_per_px: float, out_px: int) -> tuple[np.ndarray, float, float]:
    """The aerial at (about) the model's metric pixel size, centre-cropped or padded to out_px, as `prepare`
    makes it; returns it, the pixel of the aerial's centre in it and its exact metres per pixel (the
    resized side is a whole number of pixels)."""
    image = _open_rgb(aerial.path, "aerial")
    w, h = image.size
    if w != h:
        raise DataError(f"aerial is {w} x {h} px; aerial images are square", path=aerial.path)
    m = metric_scale(aerial.side_m, m_per_px)
    return (resize_metric(image, aerial.side_m, m_per_px, out_px), m / 2.0 + crop_or_pad_offset(m, out_px),
            aerial.side_m / m)


@torch.no_grad()
def localize(model: torch.nn.Module, pano: np.ndarray, aerials: list[Aerial], sizes: dict,
             heading_deg: float | None = None, device: torch.device | str = "cpu",
             pose_temperature: float | None = None) -> list[Localization]:
    """The camera of `pano` (uint8 (H, W, 3) at the model's size) on each aerial, best first.

    sizes: the model's dataset sizes (config prepare.sizes.<dataset>: stage2_m_per_px and the stage-2 aerial
    side, `stage2_aerial_px` or else `aerial_px`).
    heading_deg: the camera's heading when known (the panorama is turned north-up and, for a model trained
    with unknown orientation, only the north-up slice of its volume is read); None: a model trained with
    known orientation cannot localise (it has no heading hypotheses) and says so.
    pose_temperature: the pose readout's (config eval.pose_temperature); None: the model's own.
    """
    device = torch.device(device)
    if not aerials:
        raise ValueError("no aerial to localise on")
    if heading_deg is None and model.n_theta == 1:
        raise DataError("this model was trained with known orientation and needs the panorama's heading "
                        "(--heading), or use a model trained with unknown orientation", key="heading")
    mpp, out_px = float(sizes["stage2_m_per_px"]), stage2_aerial_px(sizes)
    prepared = [load_aerial(a, mpp, out_px) for a in aerials]
    images = np.stack([p[0] for p in prepared])
    north_up = roll_heading(pano, -heading_deg) if heading_deg is not None else pano
    f_aerial, _ = bev_maps(model, images, np.arange(len(images)), device)
    f_bev, mask = bev_maps(model, north_up[None], np.zeros(1, dtype=np.int64), device, headings=np.zeros(1))
    n = len(images)
    raw = score_volume(f_aerial, f_bev.expand(n, -1, -1, -1), mask.expand(n, -1, -1, -1), model.n_theta,
                       model.n_t).double()
    if heading_deg is not None:
        raw = raw[:, :1]  # the north-up slice: heading 0 of the turned panorama
    scores = torch.logsumexp(raw.flatten(1) / model.temperature, dim=1)
    vol = raw / (pose_temperature or model.temperature)
    probs = torch.softmax(scores, dim=0)
    l_A = f_aerial.shape[-1]
    stride = out_px / l_A
    pose = expected_pose(vol, l_A, model.l_B)
    cells_px = (hypothesis_cells(l_A, model.l_B, model.n_t, dtype=torch.float64).numpy() + 0.5) * stride
    maps = pose_probability_map(vol).numpy()
    out = []
    for i, (aerial, (image, centre_px, m_per_px)) in enumerate(zip(aerials, prepared)):
        row_px, col_px = (float(pose.row[i]) + 0.5) * stride, (float(pose.col[i]) + 0.5) * stride
        south_m, east_m = (row_px - centre_px) * m_per_px, (col_px - centre_px) * m_per_px
        # metres -> pixels of the Web Mercator grid at zoom 20, whose offsets VIGOR's labels are
        native_m = float(geo.metres_per_pixel(aerial.lat, ZOOM))
        lat, lon = geo.pixel_offset_to_latlon(aerial.lat, aerial.lon, south_m / native_m, east_m / native_m, ZOOM)
        heading = heading_deg % 360.0 if heading_deg is not None else float(pose.heading[i])
        out.append(Localization(aerial=aerial, lat=float(lat), lon=float(lon), heading_deg=heading,
                                east_m=east_m, north_m=-south_m, score=float(scores[i]),
                                probability=float(probs[i]), pose_map=maps[i], hypothesis_px=cells_px,
                                image=image, m_per_px=m_per_px, camera_px=(row_px, col_px)))
    return sorted(out, key=lambda r: -r.score)
