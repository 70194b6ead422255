"""Cheap checks of the configured dataset roots, run when the workflow is parsed (dry runs too)."""
from __future__ import annotations

from pathlib import Path

from cbev.errors import DataError

# A file or folder every real copy of the dataset has, relative to its root.
MARKERS = {
    "vigor": ("splits", "splits__corrected"),
    "cvusa": ("splits/train-19zl.csv",),
    "cvact": ("ACT_data.mat",),
}


def check_roots(config: dict) -> None:
    """Raise DataError naming the config key when a non-null dataset root is missing or incomplete."""
    for name, markers in MARKERS.items():
        root = config["datasets"][name]["root"]
        if root is None:
            continue
        key = f"datasets.{name}.root"
        if not Path(root).is_dir():
            raise DataError("dataset root does not exist or is not a folder", path=root, key=key)
        if not any((Path(root) / m).exists() for m in markers):
            raise DataError(f"not a {name} dataset: none of {', '.join(markers)} found", path=root, key=key)
