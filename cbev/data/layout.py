"""Cheap checks of the configured dataset roots, run when the workflow is parsed (dry runs too)."""
from __future__ import annotations

from pathlib import Path

from cbev.data.registry import REGISTRY
from cbev.errors import DataError


def check_roots(config: dict) -> None:
    """Raise DataError naming the config key when a non-null dataset root is missing or incomplete."""
    for name, dataset in REGISTRY.items():
        root = config["datasets"][name]["root"]
        if root is None:
            continue
        key = f"datasets.{name}.root"
        if not Path(root).is_dir():
            raise DataError("dataset root does not exist or is not a folder", path=root, key=key)
        if dataset.found_marker(root) is None:
            raise DataError(f"not a {name} dataset: none of {', '.join(dataset.markers)} found", path=root,
                            key=key)
