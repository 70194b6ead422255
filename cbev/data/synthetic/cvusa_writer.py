"""CVUSA-like data: camera-centred aerials over US towns from Key West to Fairbanks.

Aerials are 750 native pixels at zoom 19 (224 cos(lat) m a side: 203.8 m at Key West, 95.3 m at
Fairbanks, the span of the paper's Table 5), stored at `aerial_px`. Panoramas are strips like
CVUSA's 1232 x 224 crops: 360 deg wide and, with square pixels, 180 * H / W deg high centred on the
horizon (64 x 352 px: +-32.7 deg). Train and test cameras are drawn from the same towns at
disjoint places (CVUSA's two splits share one distribution). Layout: bingmap/19/<id>.jpg,
streetview/panos/<id>.jpg, streetview/annotations/<id>.png (a small blank placeholder),
splits/train-19zl.csv and splits/val-19zl.csv (no header), split_locations/all.csv (no header;
row id - 1: sat_lat, sat_lon, ground_lat, ground_lon).
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from PIL import Image

from cbev.data.synthetic import files
from cbev.data.synthetic.centred import Camera, build_place, camera_view, centred_tile, split_counts
from cbev.data.synthetic.city import IDS, PANO, SPLIT, STYLE, City, rng_for
from cbev.data.synthetic.georef import coord
from cbev.data.synthetic.panorama import PanoramaSpec
from cbev.data.synthetic.styles import suburb_style
from cbev.io import atomic_folder

ZOOM = 19
NATIVE_PX = 750
TOWNS = (("KeyWest", 24.5551, -81.7800), ("CorpusChristi", 27.8006, -97.3964), ("Tucson", 32.2226, -110.9747),
         ("Memphis", 35.1495, -90.0490), ("Denver", 39.7392, -104.9903), ("Boise", 43.6150, -116.2023),
         ("Bismarck", 46.8083, -100.7837), ("Bellingham", 48.7519, -122.4787),
         ("Anchorage", 61.2181, -149.9003), ("Fairbanks", 64.8378, -147.7164))
CAMERAS_PER_TOWN = 80  # fewer cameras use fewer towns (always the southern- and northernmost)


def towns_for(total: int) -> list[int]:
    k = int(np.clip(np.ceil(total / CAMERAS_PER_TOWN), 2, len(TOWNS)))
    return sorted(set(np.round(np.linspace(0, len(TOWNS) - 1, k)).astype(int).tolist()))


def cvusa_town(place: int, count: int, seed: int) -> tuple[City, list[Camera]]:
    """Town number `place` (index into TOWNS) with `count` cameras, as the writer builds it."""
    name, lat, lon = TOWNS[place]
    style = suburb_style(rng_for(seed, "cvusa", place, STYLE), name, denser=place % 3 == 1)
    return build_place(name, style, lat, lon, count, ZOOM, NATIVE_PX, seed, "cvusa", place, south=False)


def write_cvusa(out_dir: str | Path, cfg: dict, seed: int) -> Path:
    """Write the CVUSA-like dataset into out_dir/cvusa (`cfg`: the `synthetic` section or its part)."""
    cfg = cfg.get("cvusa", cfg)
    n_train, n_test = cfg["n_train"], cfg["n_test"]
    total = n_train + n_test
    spec = PanoramaSpec.band(*cfg["pano_size"])
    target = Path(out_dir) / "cvusa"
    annotation = io.BytesIO()
    Image.new("L", (max(1, spec.width // 16), max(1, spec.height // 16))).save(annotation, format="PNG")
    chosen = towns_for(total)
    ids = rng_for(seed, "cvusa", 0, IDS).permutation(total) + 1   # image id of each camera
    is_train = np.zeros(total + 1, dtype=bool)
    is_train[np.sort(rng_for(seed, "cvusa", 0, SPLIT).permutation(total)[:n_train]) + 1] = True
    gps = np.zeros((total, 4))
    meta = {"generator": "cbev.data.synthetic", "seed": int(seed), "config": cfg, "towns": {}}
    with atomic_folder(target) as root:
        k = 0
        for place, count in zip(chosen, split_counts(total, len(chosen))):
            name, lat, lon = TOWNS[place]
            city, cams = cvusa_town(place, count, seed)
            for j, cam in enumerate(cams):
                i = int(ids[k])
                stem = f"{i:07d}"
                files.save_jpeg(root / "bingmap" / "19" / f"{stem}.jpg", centred_tile(city, cam, NATIVE_PX,
                                                                                      cfg["aerial_px"]))
                files.save_jpeg(root / "streetview" / "panos" / f"{stem}.jpg",
                                camera_view(city, cam, spec, rng_for(seed, "cvusa", place, PANO, j)))
                p = root / "streetview" / "annotations" / f"{stem}.png"
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(annotation.getvalue())
                gps[i - 1] = (cam.lat, cam.lon, cam.lat, cam.lon)  # the aerial is centred on the camera
                k += 1
            meta["towns"][name] = {"place": place, "lat0": lat, "lon0": lon, "cameras": count,
                                   "cells": city.frame.n}
        rows = {s: [f"bingmap/19/{i:07d}.jpg,streetview/panos/{i:07d}.jpg,streetview/annotations/{i:07d}.png"
                    for i in range(1, total + 1) if is_train[i] == (s == "train")] for s in ("train", "test")}
        files.write_lines(root / "splits" / "train-19zl.csv", rows["train"])
        files.write_lines(root / "splits" / "val-19zl.csv", rows["test"])
        files.write_lines(root / "split_locations" / "all.csv", [",".join(coord(v) for v in g) for g in gps])
        (root / "synthetic.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return target
