"""Writing a synthetic dataset: image encoding, ids and sampling helpers (whole-folder output: cbev.io)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

JPEG_QUALITY = 90
_ID_ALPHABET = np.array(list("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_"))


def save_jpeg(path: Path, rgb: np.ndarray | Image.Image) -> None:
    image = rgb if isinstance(rgb, Image.Image) else Image.fromarray(rgb, mode="RGB")
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, format="JPEG", quality=JPEG_QUALITY)


def save_png(path: Path, rgb: np.ndarray | Image.Image) -> None:
    image = rgb if isinstance(rgb, Image.Image) else Image.fromarray(rgb, mode="RGB")
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, format="PNG")


def write_lines(path: Path, lines: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8", newline="\n")


def random_ids(rng: np.random.Generator, count: int, length: int = 22) -> list[str]:
    """Distinct ids of `length` characters from the URL-safe base64 alphabet (like Google pano ids)."""
    out: list[str] = []
    seen: set[str] = set()
    while len(out) < count:
        for row in _ID_ALPHABET[rng.integers(0, len(_ID_ALPHABET), (count - len(out), length))]:
            s = "".join(row)
            if s not in seen and s[0] not in "-_":  # a leading '-' reads as an option on command lines
                seen.add(s)
                out.append(s)
    return out


def spread_sample(rows: np.ndarray, cols: np.ndarray, bin_cells: float, count: int,
                  rng: np.random.Generator) -> np.ndarray:
    """Indices of up to `count` candidates, at most one per bin of `bin_cells` (spread-out picks)."""
    if rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    bins = (np.floor(rows / bin_cells).astype(np.int64) * 1_000_003
            + np.floor(cols / bin_cells).astype(np.int64))
    prio = rng.random(rows.size)
    order = np.lexsort((prio, bins))
    first = order[np.r_[True, bins[order][1:] != bins[order][:-1]]]
    return np.sort(first[rng.permutation(first.size)[:count]])
