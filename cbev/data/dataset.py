"""Torch datasets over the prepared arrays, with the paper's augmentations per orientation mode.

Orientation conventions (see cbev/geo.py): a heading theta (degrees clockwise from north) is applied
to a north-aligned panorama by rolling it `-round(theta / 360 * W)` columns, so that its centre
column looks toward azimuth theta. Rotating the aerial by k * 90 degrees counter-clockwise
(np.rot90(a, k)) shows the scene as seen with "up" pointing to azimuth k * 90, which matches the
panorama rolled by heading k * 90.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch.utils.data import Dataset

from cbev.data.photometric import colour_jitter
from cbev.data.prepare import ARRAY_NAMES
from cbev.errors import DataError

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass
class PreparedData:
    """One prepared dataset folder: index tables and memory-mapped image arrays."""

    folder: Path
    queries: pd.DataFrame
    references: pd.DataFrame
    arrays: dict[str, np.ndarray]

    @classmethod
    def open(cls, folder: str | Path) -> "PreparedData":
        folder = Path(folder)
        try:
            queries = pd.read_csv(folder / "queries.csv", keep_default_na=False)
            references = pd.read_csv(folder / "references.csv", keep_default_na=False)
        except FileNotFoundError as exc:
            raise DataError("prepared index missing (run `snakemake prepare`)", path=exc.filename) from None
        arrays = {}
        for name in ARRAY_NAMES:
            path = folder / f"{name}.npy"
            if not path.exists():
                raise DataError("prepared array missing (rerun `snakemake prepare`)", path=path)
            try:
                arrays[name] = np.load(path, mmap_mode="r")
            except (OSError, ValueError) as exc:
                raise DataError(f"prepared array unreadable ({exc}); rerun `snakemake prepare`", path=path) from None
        _check_shapes(folder, arrays, len(queries), len(references))
        return cls(folder, queries, references, arrays)

    def split_rows(self, benchmark: str, split: str) -> np.ndarray:
        col = f"split_{benchmark}"
        if col not in self.queries:
            raise DataError(f"no benchmark {benchmark!r} in this dataset", path=self.folder / "queries.csv",
                            key=col)
        return np.flatnonzero(self.queries[col].to_numpy() == split)

    def reference_rows(self, benchmark: str, part: str) -> np.ndarray:
        return np.flatnonzero(self.references[f"{part}_{benchmark}"].astype(bool).to_numpy())


def _check_shapes(folder: Path, arrays: dict[str, np.ndarray], n_queries: int, n_references: int) -> None:
    """Arrays and index tables of one preparation: one image per row, uint8 RGB, square aerials."""
    for name, array in arrays.items():
        rows, table = (n_queries, "queries.csv") if name == "pano" else (n_references, "references.csv")
        square = name == "pano" or (array.ndim == 4 and array.shape[1] == array.shape[2])
        if array.ndim != 4 or array.shape[-1] != 3 or array.dtype != np.uint8 or not square:
            raise DataError(f"prepared array has shape {array.shape} {array.dtype}, expected "
                            f"(n, H, W, 3) uint8{'' if name == 'pano' else ' with H = W'}; rerun `snakemake prepare`",
                            path=folder / f"{name}.npy")
        if array.shape[0] != rows:
            raise DataError(f"prepared array holds {array.shape[0]} images but {table} lists {rows} rows "
                            "(a partial or mixed preparation); rerun `snakemake prepare`", path=folder / f"{name}.npy")


_MEAN_255 = torch.from_numpy(IMAGENET_MEAN * 255.0).view(3, 1, 1)
_INV_STD_255 = torch.from_numpy(1.0 / (IMAGENET_STD * 255.0)).view(3, 1, 1)


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 HWC -> normalised float CHW (ImageNet statistics, the timm convention)."""
    # transposed as uint8 and normalised in place: a quarter of the time of numpy's float passes
    x = torch.from_numpy(np.ascontiguousarray(np.asarray(image).transpose(2, 0, 1))).to(torch.float32)
    return x.sub_(_MEAN_255).mul_(_INV_STD_255)


def roll_heading(pano: np.ndarray, heading_deg: float) -> np.ndarray:
    """Panorama of a camera with the given heading (clockwise from north), from a north-aligned one."""
    shift = int(round(heading_deg / 360.0 * pano.shape[1]))
    return np.roll(pano, -shift, axis=1)


def shift_to(aerial: np.ndarray, camera_px: np.ndarray, rng: np.random.Generator, side: float) -> np.ndarray:
    """The aerial translated (zero fill) so that the camera at pixel `camera_px` lands at a uniform point of
    the centred square of side `side` x the image's."""
    n = aerial.shape[0]
    target = n / 2 + (rng.random(2) - 0.5) * side * n
    dr, dc = (int(round(d)) for d in target - camera_px)
    out = np.zeros_like(aerial)
    out[max(0, dr):n + min(0, dr), max(0, dc):n + min(0, dc)] = \
        aerial[max(0, -dr):n - max(0, dr), max(0, -dc):n - max(0, dc)]
    return out


def fixed_test_headings(n: int, width: int, seed: int) -> np.ndarray:
    """One fixed heading per test query, uniform over 360 degrees, quantised to whole columns."""
    shifts = np.random.default_rng(seed).integers(0, width, size=n)
    return shifts * (360.0 / width)


class PairDataset(Dataset):
    """(panorama, positive aerial) pairs of one split, indexed by position in `rows`.

    mode: 'known' or 'unknown' orientation. augment: training augmentations (when `rotate`, a random k*90
    rotation of both views and flips when `flip`; a colour jitter of each view of strength `colour_jitter`;
    with unknown orientation a random heading per sample whether or not `rotate`; with `shift` > 0 the
    aerial is translated so that the camera lands uniformly in the centred square of side `shift` x the
    aerial's, zero fill, so samples of one tile seldom show it at the same place); without it, known
    orientation is north-aligned and unknown orientation uses the fixed seeded test headings.
    """

    def __init__(self, data: PreparedData, rows: np.ndarray, aerial: str, mode: str,
                 augment: bool, flip: bool = False, seed: int = 0, colour_jitter: float = 0.0,
                 rotate: bool = True, shift: float = 0.0) -> None:
        if mode not in ("known", "unknown"):
            raise ValueError(f"orientation mode must be 'known' or 'unknown', not {mode!r}")
        self.data, self.rows, self.mode, self.augment, self.flip = data, np.asarray(rows), mode, augment, flip
        self.pano = data.arrays["pano"]
        self.aerial = data.arrays[aerial]
        self.pos = data.queries["pos"].to_numpy()
        self.seed = seed
        self.colour_jitter, self.rotate, self.shift = colour_jitter, rotate, shift
        if shift > 0:
            # the camera's pixel in this aerial array (queries.csv: cam_row_stage1 for aerial_stage1, ...)
            suffix = aerial.removeprefix("aerial_")
            cols = [f"cam_row_{suffix}", f"cam_col_{suffix}"]
            if not set(cols) <= set(data.queries.columns):
                raise DataError(f"shift augmentation needs the camera's pixel in {aerial} (columns {cols})",
                                path=data.folder / "queries.csv")
            self.camera_px = data.queries[cols].to_numpy(np.float64)
        self.epoch = 0
        width = self.pano.shape[2]
        self.headings = (fixed_test_headings(len(self.rows), width, seed) if mode == "unknown"
                         else np.zeros(len(self.rows)))

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        q = int(self.rows[i])
        pano = np.asarray(self.pano[q])
        aerial = np.asarray(self.aerial[self.pos[q]])
        roll = float(self.headings[i])  # the camera's heading in the world (north) frame
        heading = roll                  # ... and relative to the aerial image's "up"
        if self.augment:
            # A per-sample, per-epoch generator: the same seed gives the same augmentations in any
            # worker order, and a resumed run continues the same sequence.
            rng = np.random.default_rng((self.seed, self.epoch, q))
            k = 0
            if self.shift > 0:
                aerial = shift_to(aerial, self.camera_px[q], rng, self.shift)
            if self.rotate:
                if self.flip and rng.random() < 0.5:  # mirror the scene in both views (still north-up)
                    aerial, pano = aerial[:, ::-1], pano[:, ::-1]
                k = int(rng.integers(4))
                aerial = np.rot90(aerial, k)  # now "up" points to azimuth 90 k
            if self.mode == "known":
                roll = 90.0 * k
            else:
                roll = float(rng.integers(pano.shape[1])) * 360.0 / pano.shape[1]
            heading = (roll - 90.0 * k) % 360.0
            if self.colour_jitter > 0:  # each view its own colours, as two cameras at two times
                pano = colour_jitter(pano, rng, self.colour_jitter)
                aerial = colour_jitter(aerial, rng, self.colour_jitter)
        pano = roll_heading(pano, roll) if roll else pano
        return {"pano": to_tensor(pano), "aerial": to_tensor(aerial), "query": q,
                "reference": int(self.pos[q]), "heading": torch.tensor(heading, dtype=torch.float32)}


class ImageDataset(Dataset):
    """Single images of one array (for computing embeddings of all queries or all references)."""

    def __init__(self, array: np.ndarray, rows: np.ndarray, headings: np.ndarray | None = None) -> None:
        self.array, self.rows = array, np.asarray(rows)
        self.headings = headings

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> torch.Tensor:
        image = np.asarray(self.array[int(self.rows[i])])
        if self.headings is not None:
            image = roll_heading(image, float(self.headings[i]))
        return to_tensor(image)
