"""Writing a synthetic dataset: whole-folder atomic output, image encoding, ids and sampling helpers."""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np
from PIL import Image

JPEG_QUALITY = 90
_ID_ALPHABET = np.array(list("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_"))


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside `path`; it replaces `path` only when the block succeeds.

    A dataset is thousands of files: writing them into a hidden sibling and renaming the folder at
    the end means a reader never sees half a dataset, even after a crash.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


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
