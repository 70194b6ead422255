"""CVACT-like data: camera-centred aerials over Canberra suburbs, indexed by ACT_data.mat.

Aerials are 1200 native pixels at zoom 21 (about 73 m at Canberra's latitude), stored at
`aerial_px`; panoramas are full 2:1 equirectangular images. ACT_data.mat holds panoIds (a char
matrix: loadmat returns one string per id), utm (N x 2: easting, northing in UTM zone 55 south)
and the structs trainSet.trainInd, valSet.valInd, valSetAll.valInd (1-based N x 1 index columns,
read as mat['trainSet']['trainInd'][0][0] like the real file). Train and validation images are in
ANU_data_small/, the test ids (valSetAll) in ANU_data_test/, named {id}_grdView.jpg and
{id}_satView_polish.jpg. All three splits come from the same suburbs at disjoint places.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import scipy.io

from cbev import geo
from cbev.data.synthetic import files
from cbev.data.synthetic.centred import Camera, build_place, camera_view, centred_tile, split_counts
from cbev.data.synthetic.city import IDS, PANO, SPLIT, STYLE, City, rng_for
from cbev.data.synthetic.panorama import PanoramaSpec
from cbev.data.synthetic.styles import canberra_style
from cbev.errors import ConfigError
from cbev.io import atomic_folder

ZOOM = 21
NATIVE_PX = 1200
UTM_ZONE, UTM_SOUTH = 55, True
SUBURBS = (("Belconnen", -35.2380, 149.0660), ("Woden", -35.3450, 149.0860),
           ("Gungahlin", -35.1830, 149.1330), ("Tuggeranong", -35.4150, 149.0680))
CAMERAS_PER_SUBURB = 400
_MAT_DESCRIPTION = b"MATLAB 5.0 MAT-file, Platform: posix, written by cbev (synthetic CVACT-like data)"


def deterministic_mat(data: dict) -> bytes:
    """savemat bytes without its creation time (the 116-byte header text), so same data = same bytes."""
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, data, do_compression=True, oned_as="column")
    raw = bytearray(buffer.getvalue())
    raw[:116] = _MAT_DESCRIPTION.ljust(116, b" ")
    return bytes(raw)


def cvact_suburb(place: int, count: int, seed: int) -> tuple[City, list[Camera]]:
    """Suburb number `place` (index into SUBURBS) with `count` cameras, as the writer builds it."""
    name, lat, lon = SUBURBS[place]
    style = canberra_style(rng_for(seed, "cvact", place, STYLE), name)
    return build_place(name, style, lat, lon, count, ZOOM, NATIVE_PX, seed, "cvact", place, south=True)


def write_cvact(out_dir: str | Path, cfg: dict, seed: int) -> Path:
    """Write the CVACT-like dataset into out_dir/cvact (`cfg`: the `synthetic` section or its part)."""
    cfg = cfg.get("cvact", cfg)
    h, w = cfg["pano_size"]
    if w != 2 * h:
        raise ConfigError("CVACT panoramas are full 2:1 equirectangular images",
                          key="synthetic.cvact.pano_size")
    counts = {"train": cfg["n_train"], "val": cfg["n_val"], "test": cfg["n_test"]}
    total = sum(counts.values())
    spec = PanoramaSpec.full(h, w)
    target = Path(out_dir) / "cvact"
    n_sub = int(np.clip(np.ceil(total / CAMERAS_PER_SUBURB), 1, len(SUBURBS)))
    ids = np.array(files.random_ids(rng_for(seed, "cvact", 0, IDS), total))
    # Row order of the .mat file is shuffled against the places; each split takes a random set of rows.
    row_of_camera = rng_for(seed, "cvact", 0, IDS, 1).permutation(total)
    split_rows = rng_for(seed, "cvact", 0, SPLIT).permutation(total)
    bounds = np.cumsum([0, counts["train"], counts["val"], counts["test"]])
    split_of_row = np.empty(total, dtype=object)
    for name, lo, hi in zip(("train", "val", "test"), bounds[:-1], bounds[1:]):
        split_of_row[split_rows[lo:hi]] = name
    lat_lon = np.zeros((total, 2))
    meta = {"generator": "cbev.data.synthetic", "seed": int(seed), "config": cfg, "suburbs": {}}
    with atomic_folder(target) as root:
        k = 0
        for place, count in enumerate(split_counts(total, n_sub)):
            name, lat, lon = SUBURBS[place]
            city, cams = cvact_suburb(place, count, seed)
            for j, cam in enumerate(cams):
                row = int(row_of_camera[k])
                folder = root / ("ANU_data_test" if split_of_row[row] == "test" else "ANU_data_small")
                files.save_jpeg(folder / "satview_polish" / f"{ids[row]}_satView_polish.jpg",
                                centred_tile(city, cam, NATIVE_PX, cfg["aerial_px"]))
                files.save_jpeg(folder / "streetview" / f"{ids[row]}_grdView.jpg",
                                camera_view(city, cam, spec, rng_for(seed, "cvact", place, PANO, j)))
                lat_lon[row] = (cam.lat, cam.lon)
                k += 1
            meta["suburbs"][name] = {"place": place, "lat0": lat, "lon0": lon, "cameras": count,
                                     "cells": city.frame.n}
        easting, northing = geo.latlon_to_utm(lat_lon[:, 0], lat_lon[:, 1], UTM_ZONE, UTM_SOUTH)

        def index(split: str) -> np.ndarray:
            return (np.flatnonzero(split_of_row == split) + 1).astype(np.int32).reshape(-1, 1)

        mat = {"panoIds": ids.astype(f"<U{len(ids[0])}"),
               "utm": np.stack([easting, northing], axis=1),
               "trainSet": {"trainInd": index("train")},
               "valSet": {"valInd": index("val")},
               "valSetAll": {"valInd": index("test")}}
        (root / "ACT_data.mat").write_bytes(deterministic_mat(mat))
        (root / "synthetic.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return target
