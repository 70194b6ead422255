"""Where a backbone's pretrained weights live on disk (no timm import: the workflow reads this at parse time)."""
from __future__ import annotations

from pathlib import Path


def weights_file(cfg: dict) -> Path | None:
    """The local copy of the backbone's pretrained weights (`weights_dir`/<name>.pth), or None when the
    weights come from timm's own download on first use."""
    if not cfg.get("pretrained") or not cfg.get("weights_dir"):
        return None
    return Path(cfg["weights_dir"]) / f"{cfg['name']}.pth"
