"""The embedded synthetic world: seeded 2.5D cities rendered as aerial tiles and street-view
panoramas, written in the real on-disk formats of VIGOR, CVUSA and CVACT.

Public entry points: `generate_all(out_dir, cfg, seed)` writes out_dir/{vigor,cvusa,cvact};
`write_vigor`, `write_cvusa`, `write_cvact` write one of them (into out_dir/<name>), and
`write_sample_figure` draws aerial + panorama pairs of a written dataset; `check_vigor_options`
checks synthetic.vigor before anything is built (the workflow's dry run and `cbev check-config`). `cfg` is the
`synthetic` section of the configuration; `DEFAULTS` mirrors config/config.yaml.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from cbev.data.synthetic.options import check_vigor_options

# The writers (and the renderer's scipy) load on first use: the workflow imports this package for
# `check_vigor_options` each time it is parsed.
_WRITERS = {"write_cvact": "cvact_writer", "write_cvusa": "cvusa_writer", "write_vigor": "vigor_writer"}

DEFAULTS: dict = {
    "seed": 0,
    "vigor": {"tiles_per_side": 16, "panos_per_region": 12, "aerial_px": 128, "pano_size": [128, 256],
              "style_overrides": {"SanFrancisco": {
                  "street_tree_spacing_m": 8.0, "street_tree_prob": 0.7, "park_tree_per_100m2": 1.2,
                  "canopy_radius_m": [2.5, 4.5], "canopy_top_m": [8.0, 14.0]}}},
    "cvusa": {"n_train": 2400, "n_test": 200, "aerial_px": 128, "pano_size": [64, 352]},
    "cvact": {"n_train": 2400, "n_val": 200, "n_test": 300, "aerial_px": 128, "pano_size": [128, 256]},
}


def generate_all(out_dir: str | Path, cfg: dict, seed: int | None = None) -> dict[str, Path]:
    """Write every registered dataset's synthetic stand-in under out_dir; `seed` defaults to cfg['seed']."""
    from cbev.data.registry import REGISTRY

    seed = int(cfg.get("seed", 0) if seed is None else seed)
    return {name: dataset.write_synthetic(out_dir, cfg, seed) for name, dataset in REGISTRY.items()}


def write_sample_figure(*args, **kwargs):
    """See `cbev.data.synthetic.sample_figure.write_sample_figure` (matplotlib is imported lazily)."""
    from cbev.data.synthetic.sample_figure import write_sample_figure as _write

    return _write(*args, **kwargs)


def __getattr__(name: str):
    if name in _WRITERS:
        return getattr(importlib.import_module(f"cbev.data.synthetic.{_WRITERS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DEFAULTS", "check_vigor_options", "generate_all", "write_vigor", "write_cvusa", "write_cvact",
           "write_sample_figure"]
