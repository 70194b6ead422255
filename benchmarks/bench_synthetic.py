"""Time the synthetic data generator: seconds per dataset and in total, at the default sizes.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_synthetic.py [--tiny] [--out DIR]

Prints one row per dataset (seconds, panoramas, aerials, megabytes written) and the total.
Without --out the data go to a temporary folder that is removed afterwards.
"""
from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cbev.data.synthetic import DEFAULTS, write_cvact, write_cvusa, write_vigor  # noqa: E402

TINY = {"vigor": {"tiles_per_side": 6, "panos_per_region": 2, "aerial_px": 64, "pano_size": [64, 128]},
        "cvusa": {"n_train": 64, "n_test": 32, "aerial_px": 64, "pano_size": [32, 176]},
        "cvact": {"n_train": 64, "n_val": 32, "n_test": 32, "aerial_px": 64, "pano_size": [64, 128]}}
PANO_DIRS = {"vigor": "*/panorama/*.jpg", "cvusa": "streetview/panos/*.jpg",
             "cvact": "ANU_data_*/streetview/*.jpg"}
AERIAL_DIRS = {"vigor": "*/satellite/*.png", "cvusa": "bingmap/19/*.jpg",
               "cvact": "ANU_data_*/satview_polish/*.jpg"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="the CI smoke sizes instead of the defaults")
    parser.add_argument("--out", default=None, help="keep the data in this folder")
    args = parser.parse_args()
    cfg = copy.deepcopy(DEFAULTS)
    if args.tiny:
        cfg.update(copy.deepcopy(TINY))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        rows, total = [], 0.0
        for name, writer in (("vigor", write_vigor), ("cvusa", write_cvusa), ("cvact", write_cvact)):
            t0 = time.perf_counter()
            root = writer(out, cfg, cfg["seed"])
            dt = time.perf_counter() - t0
            total += dt
            size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6
            rows.append((name, dt, len(list(root.glob(PANO_DIRS[name]))),
                         len(list(root.glob(AERIAL_DIRS[name]))), size))
        print(f"{'dataset':8} {'seconds':>8} {'panoramas':>10} {'aerials':>8} {'MB':>7} {'ms/pair':>8}")
        for name, dt, n_p, n_a, mb in rows:
            print(f"{name:8} {dt:8.1f} {n_p:10d} {n_a:8d} {mb:7.1f} {1000 * dt / max(n_p, 1):8.1f}")
        print(f"{'total':8} {total:8.1f}")


if __name__ == "__main__":
    main()
