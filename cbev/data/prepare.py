"""Preprocessing: validate a dataset, carve a validation split, and write the resized image arrays.

Outputs of `prepare_dataset` (one folder, built beside the target and renamed into place as a whole):
- queries.csv / references.csv: the dataset index plus the prepared geometry
  (metres per pixel of each array, camera pixel in the stage-1 and stage-2 aerial frames);
- pano.npy (N_q, H, W, 3) uint8: panoramas resized to `pano_size` (first cut to +-`pano_band_deg` of elevation
  where that is set);
- aerial_stage1.npy (N_r, S, S, 3): aerials resized to S px (varying metric size, as the paper's stage 1);
- aerial_stage2.npy (N_r, S2, S2, 3): aerials resized to a fixed metric pixel size, centre-cropped or padded
  to S2 px (`stage2_aerial_px`, else S);
- aerial_cross.npy (N_r, S, S, 3): the same at the cross-dataset pixel size (Table 6's baseline* and C-BEV*).
Arrays are .npy so training memory-maps them instead of decoding images every epoch.
"""
from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
from PIL import Image, ImageFile
from tqdm import tqdm

from cbev.config import stage2_aerial_px
from cbev.data.index import DatasetIndex
from cbev.data.registry import entry
from cbev.errors import DataError
from cbev.io import atomic_folder, write_csv

ImageFile.LOAD_TRUNCATED_IMAGES = False  # a truncated file is an error, never a grey half-image

ARRAY_NAMES = ("pano", "aerial_stage1", "aerial_stage2", "aerial_cross")
AERIAL_ARRAYS = tuple(a for a in ARRAY_NAMES if a.startswith("aerial_"))


def dataset_root(config: dict, name: str) -> Path:
    """The configured root of a dataset, or its synthetic stand-in when the root is null."""
    root = config["datasets"][name]["root"]
    if root is None:
        return Path(config["data_dir"]) / "synthetic" / name
    return Path(root)


def load_index(name: str, root: Path, config: dict) -> DatasetIndex:
    """Read a dataset's labels with its format's loader (cbev.data.registry)."""
    found = entry(name)
    root = Path(root)
    if not root.is_dir():
        raise DataError("dataset root does not exist or is not a folder", path=root,
                        key=f"datasets.{name}.root")
    return found.load(root, config["datasets"][name])


def _local_metres(lat: np.ndarray, lon: np.ndarray, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    north = (lat - lat0) * 111_320.0
    east = (lon - lon0) * 111_320.0 * np.cos(np.radians(lat0))
    return north, east


def assign_validation(queries: pd.DataFrame, benchmarks: tuple[str, ...], fraction: float,
                      block_m: float, seed: int, by: dict[str, str] | None = None) -> pd.DataFrame:
    """Move training queries to 'val': whole spatial blocks, so validation places are unseen, or (`by`
    names the benchmark "panorama") a seeded sample of single queries.

    Blocks are squares of `block_m` metres per city; a seeded permutation of the blocks is taken in
    order until `fraction` of the benchmark's training queries are covered. By panorama, round(`fraction`
    x the training queries) are drawn: their aerials stay positives of other training queries, as a
    same-area test panorama's are.
    """
    by = by or {}
    queries = queries.copy()
    cities = queries["city"].fillna("").astype(str)
    block = pd.Series("", index=queries.index, dtype=object)
    for city, rows in queries.groupby(cities, sort=True):
        north, east = _local_metres(rows["lat"].to_numpy(), rows["lon"].to_numpy(),
                                    float(rows["lat"].min()), float(rows["lon"].min()))
        keys = [f"{city}/{int(n)}/{int(e)}" for n, e in zip(north // block_m, east // block_m)]
        block.loc[rows.index] = keys
    for b in benchmarks:
        col = f"split_{b}"
        train = queries[col] == "train"
        if fraction <= 0 or not train.any():
            continue
        if by.get(b, "block") == "panorama":
            rows = np.flatnonzero(train.to_numpy())
            pick = np.random.default_rng(seed).choice(rows, size=int(round(fraction * len(rows))), replace=False)
            queries.loc[queries.index[np.sort(pick)], col] = "val"
            continue
        blocks = np.array(sorted(set(block[train])))
        order = np.random.default_rng(seed).permutation(len(blocks))
        counts = block[train].value_counts()
        target = fraction * int(train.sum())
        chosen, total = [], 0
        for i in order:
            if total >= target:
                break
            chosen.append(blocks[i])
            total += int(counts[blocks[i]])
        queries.loc[train & block.isin(chosen), col] = "val"
    return queries


@dataclass(frozen=True)
class ImageSpec:
    kind: str           # 'panorama' or 'aerial'
    square: bool
    aspect: float | None = None  # required width / height, if any


def _open_checked(path: Path, spec: ImageSpec, expected_size: tuple[int, int] | None) -> Image.Image:
    """Open an image and check it is a readable RGB image of the dataset's size."""
    if not path.is_file():
        raise DataError(f"{spec.kind} image not found", path=path)
    try:
        image = Image.open(path)  # reads the header only: mode and size are checked before any decoding
    except Exception as exc:  # PIL raises several types for broken files
        raise DataError(f"cannot decode {spec.kind} image ({exc})", path=path) from None
    if image.mode != "RGB":
        raise DataError(f"{spec.kind} image has mode {image.mode}, expected RGB", path=path)
    w, h = image.size
    if spec.square and w != h:
        raise DataError(f"aerial image is {w} x {h} px, expected a square", path=path)
    if spec.aspect is not None and abs(w / h - spec.aspect) > 0.02:
        raise DataError(f"panorama is {w} x {h} px, expected width/height = {spec.aspect:g}", path=path)
    if expected_size is not None and image.size != expected_size:
        raise DataError(f"{spec.kind} image is {w} x {h} px, but the dataset's first one is "
                        f"{expected_size[0]} x {expected_size[1]} px", path=path)
    try:
        image.load()
    except Exception as exc:
        raise DataError(f"cannot decode {spec.kind} image ({exc})", path=path) from None
    return image


def _first_size(path: Path, spec: ImageSpec) -> tuple[int, int]:
    return _open_checked(path, spec, None).size


def resize_plain(image: Image.Image, size: tuple[int, int]) -> np.ndarray:
    """Resize to (height, width)."""
    return np.asarray(image.resize((size[1], size[0]), Image.Resampling.BICUBIC))


def crop_elevation_band(image: Image.Image, band_deg: float | None, path: str | Path | None = None,
                        key: str | None = None) -> Image.Image:
    """The rows of a full equirectangular panorama (+90 to -90 deg, width twice its height) within
    +-band_deg of the horizon; None: the whole image. Any other panorama is a DataError naming `path`, `key`."""
    if band_deg is None:
        return image
    w, h = image.size
    if abs(w / h - 2.0) > 0.01:
        raise DataError(f"panorama is {w} x {h} px: the cut to +-{band_deg:g} deg of elevation crops full "
                        f"equirectangular panoramas (twice as wide as high) only", path=path, key=key)
    top, bottom = (int(round(h * (90.0 + sign * band_deg) / 180.0)) for sign in (-1, 1))
    return image.crop((0, top, w, bottom))


def panorama_array(image: Image.Image, size: tuple[int, int], band_deg: float | None = None,
                   path: str | Path | None = None, key: str | None = None) -> np.ndarray:
    """A panorama as `prepare` stores it: cut to +-band_deg of elevation (if given), resized to size."""
    return resize_plain(crop_elevation_band(image, band_deg, path, key), size)


def metric_scale(side_m: float, target_m_per_px: float) -> int:
    """Pixel count of an aerial of `side_m` metres resized to `target_m_per_px`."""
    return max(1, int(round(side_m / target_m_per_px)))


def crop_or_pad_offset(resized_px: int, out_px: int) -> int:
    """Offset to add to a coordinate of the resized image to get the output coordinate."""
    if resized_px >= out_px:
        return -((resized_px - out_px) // 2)
    return (out_px - resized_px) // 2


def resize_metric(image: Image.Image, side_m: float, target_m_per_px: float, out_px: int) -> np.ndarray:
    """Resize to a metric pixel size, then centre-crop or zero-pad to out_px x out_px."""
    m = metric_scale(side_m, target_m_per_px)
    arr = np.asarray(image.resize((m, m), Image.Resampling.BICUBIC))
    out = np.zeros((out_px, out_px, 3), dtype=np.uint8)
    off = crop_or_pad_offset(m, out_px)
    src0, dst0 = max(0, -off), max(0, off)
    n = min(m - src0, out_px - dst0)
    out[dst0:dst0 + n, dst0:dst0 + n] = arr[src0:src0 + n, src0:src0 + n]
    return out


def metric_geometry(references: pd.DataFrame, target_m_per_px: float, out_px: int) -> pd.DataFrame:
    """Per reference: effective metres per pixel and native->output scale and offset of the metric array."""
    m = np.array([metric_scale(s, target_m_per_px) for s in references["side_m"]])
    offset = np.array([crop_or_pad_offset(int(v), out_px) for v in m], dtype=float)
    return pd.DataFrame({"m_per_px": references["side_m"].to_numpy() / m,
                         "scale": m / references["native_px"].to_numpy(), "offset": offset},
                        index=references.index)


def _run_parallel(items: list, fn: Callable[[int, object], None], threads: int, desc: str) -> None:
    """Apply fn(i, item) on a thread pool (PIL decodes and resizes without the GIL)."""
    pool = ThreadPoolExecutor(max_workers=max(1, threads))
    try:
        futures = pool.map(lambda pair: fn(*pair), enumerate(items))
        for _ in tqdm(futures, total=len(items), desc=desc, unit="img", mininterval=2.0):
            pass
    finally:  # on an error or SIGTERM, drop the queued images instead of finishing them
        pool.shutdown(wait=True, cancel_futures=True)


def prepare_dataset(name: str, config: dict, out_dir: str | Path, threads: int = 1) -> DatasetIndex:
    """Validate dataset `name` and write its prepared index and arrays into `out_dir`."""
    root = dataset_root(config, name)
    index = load_index(name, root, config)
    if index.skipped:
        print(f"{name}: skipped {index.skipped} ids whose image files are missing")
    sizes = config["prepare"]["sizes"][name]
    queries = assign_validation(index.queries, index.benchmarks, config["prepare"]["val_fraction"],
                                config["prepare"]["val_block_m"], config["seed"], config["prepare"].get("val_by"))
    references = index.references.copy()
    for b in index.benchmarks:
        for part in ("train", "test"):
            if not (queries[f"split_{b}"] == part).any():
                raise DataError(f"benchmark {b!r} has an empty {part} split", path=root)

    pano_spec = ImageSpec("panorama", square=False, aspect=entry(name).pano_aspect)
    aerial_spec = ImageSpec("aerial", square=True)
    pano_paths = [root / p for p in queries["path"]]
    aerial_paths = [root / p for p in references["path"]]
    for path, spec in [(p, pano_spec) for p in pano_paths] + [(p, aerial_spec) for p in aerial_paths]:
        if not path.is_file():  # every referenced image, before any work
            raise DataError(f"{spec.kind} image not found (listed in the {name} labels)", path=path)
    pano_size0 = _first_size(pano_paths[0], pano_spec)
    aerial_size0 = _first_size(aerial_paths[0], aerial_spec)

    s1, s2, (ph, pw) = sizes["aerial_px"], stage2_aerial_px(sizes), sizes["pano_size"]
    band = sizes.get("pano_band_deg")
    references["m_per_px_stage1"] = references["side_m"] / s1
    geo2 = metric_geometry(references, sizes["stage2_m_per_px"], s2)
    references["m_per_px_stage2"] = geo2["m_per_px"]
    pos = queries["pos"].to_numpy()
    for stage, scale, offset in (("stage1", s1 / references["native_px"].to_numpy(), 0.0),
                                 ("stage2", geo2["scale"].to_numpy(), geo2["offset"].to_numpy())):
        off = offset[pos] if np.ndim(offset) else offset
        queries[f"cam_row_{stage}"] = queries["cam_row"].to_numpy() * scale[pos] + off
        queries[f"cam_col_{stage}"] = queries["cam_col"].to_numpy() * scale[pos] + off

    out_dir = Path(out_dir)
    arrays = {"pano": (len(queries), ph, pw), "aerial_stage1": (len(references), s1, s1),
              "aerial_stage2": (len(references), s2, s2)}
    cross_mpp = config["prepare"]["cross_dataset_m_per_px"]
    # Every dataset gets the cross-dataset array (Table 6 uses CVUSA's and CVACT's), so that all
    # prepare jobs have the same outputs.
    arrays["aerial_cross"] = (len(references), s1, s1)
    references["m_per_px_cross"] = metric_geometry(references, cross_mpp, s1)["m_per_px"]
    side = references["side_m"].to_numpy()

    with atomic_folder(out_dir) as folder:
        mm = {k: np.lib.format.open_memmap(folder / f"{k}.npy", mode="w+", dtype=np.uint8, shape=shape + (3,))
              for k, shape in arrays.items()}

        def panorama(i: int, p: Path) -> None:
            mm["pano"][i] = panorama_array(_open_checked(p, pano_spec, pano_size0), (ph, pw), band, p,
                                           f"prepare.sizes.{name}.pano_band_deg")

        def aerial(i: int, p: Path) -> None:
            image = _open_checked(p, aerial_spec, aerial_size0)
            mm["aerial_stage1"][i] = resize_plain(image, (s1, s1))
            mm["aerial_stage2"][i] = resize_metric(image, side[i], sizes["stage2_m_per_px"], s2)
            mm["aerial_cross"][i] = resize_metric(image, side[i], cross_mpp, s1)

        _run_parallel(pano_paths, panorama, threads, f"{name} panoramas")
        _run_parallel(aerial_paths, aerial, threads, f"{name} aerials")
        for array in mm.values():
            array.flush()
        mm.clear()  # close the memory maps before the folder is renamed into place
        write_csv(queries, folder / "queries.csv")
        write_csv(references, folder / "references.csv")
    return DatasetIndex(name=name, root=root, benchmarks=index.benchmarks, queries=queries,
                        references=references, skipped=index.skipped)


def array_digests(prepared_dir: str | Path, names: tuple[str, ...] = AERIAL_ARRAYS) -> dict[str, str]:
    """SHA-256 of each prepared array file (header and pixels): equal digests, equal arrays."""
    out = {}
    for name in names:
        path = Path(prepared_dir) / f"{name}.npy"
        if not path.is_file():
            raise DataError("prepared array not found (run prepare)", path=path)
        with open(path, "rb") as f:
            out[name] = hashlib.file_digest(f, "sha256").hexdigest()
    return out
