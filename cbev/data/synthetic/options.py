"""Checks of the synthetic.vigor options that need no world built: light to import, because the
workflow runs them whenever it is parsed (dry runs too) and `cbev check-config` runs them."""
from __future__ import annotations

from cbev.data.synthetic.styles import VIGOR_STYLES, overridden
from cbev.errors import ConfigError


def check_vigor_options(cfg: dict, source: str = "config") -> None:
    """Raise ConfigError naming the config (`source`) and key of a bad synthetic.vigor option (cheap: nothing
    is built)."""
    t = cfg["tiles_per_side"]
    if t < 3:
        raise ConfigError("need at least 3 tiles per side (panoramas stand in interior tiles only)",
                          path=source, key="synthetic.vigor.tiles_per_side")
    h, w = cfg["pano_size"]
    if w != 2 * h:
        raise ConfigError("VIGOR panoramas are 2:1 (width = 2 x height)", path=source,
                          key="synthetic.vigor.pano_size")
    for name, changes in (cfg.get("style_overrides") or {}).items():  # before anything is written
        if name not in VIGOR_STYLES:
            raise ConfigError(f"no VIGOR city {name!r} (one of {sorted(VIGOR_STYLES)})",
                              path=source, key=f"synthetic.vigor.style_overrides.{name}")
        try:
            overridden(VIGOR_STYLES[name], changes, f"synthetic.vigor.style_overrides.{name}")
        except ConfigError as exc:
            raise ConfigError(exc.message, path=source, key=exc.key) from None
