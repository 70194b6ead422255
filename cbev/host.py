"""The CPU a measurement ran on: model, family / model / stepping, cache sizes and vector units.

Machines of one name differ (the same benchmark has run 2.8 x faster on one host than on another), so
every benchmark figure is recorded with these facts. Linux only; elsewhere the fields stay empty.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path

# The instruction sets that decide the matching kernel's and the GEMMs' speed (the full list is ~100).
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
                "avx512_bf16", "amx_tile", "amx_bf16", "neon", "asimd", "sve")


def _first_cpu_block(text: str) -> dict[str, str]:
    """The `key : value` lines of the first processor in /proc/cpuinfo."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def _caches(cache_dir: Path) -> dict[str, str]:
    """{"L1d": "48K", "L2": "2048K", ...} of cpu0 from sysfs (per core, or shared for the last level)."""
    caches: dict[str, str] = {}
    for index in sorted(cache_dir.glob("index*")):
        try:
            level = (index / "level").read_text().strip()
            kind = (index / "type").read_text().strip()
            size = (index / "size").read_text().strip()
        except OSError:
            continue
        suffix = {"Data": "d", "Instruction": "i"}.get(kind, "")
        caches[f"L{level}{suffix}"] = size
    return caches


def cpu_facts(cpuinfo: str | Path = "/proc/cpuinfo",
              cache_dir: str | Path = "/sys/devices/system/cpu/cpu0/cache") -> dict[str, str]:
    """cpu (model name), cpu_family, cpu_model, cpu_stepping, cpu_cores, cache_L1d / L2 / L3 ..., cpu_flags."""
    try:
        fields = _first_cpu_block(Path(cpuinfo).read_text(encoding="utf-8", errors="replace"))
    except OSError:
        fields = {}
    flags = set((fields.get("flags") or fields.get("Features") or "").split())
    facts = {
        "cpu": fields.get("model name") or platform.processor() or platform.machine(),
        "cpu_family": fields.get("cpu family", ""),
        "cpu_model": fields.get("model", ""),
        "cpu_stepping": fields.get("stepping", ""),
        "cpu_cores": str(os.cpu_count()),
    }
    facts.update({f"cache_{name}": size for name, size in _caches(Path(cache_dir)).items()})
    facts["cpu_flags"] = " ".join(f for f in VECTOR_FLAGS if f in flags)
    return facts


def describe_cpu(facts: dict[str, str] | None = None) -> str:
    """One line: 'Intel Xeon (family 6, model 85, stepping 4), 2 cores, L2 1024K, L3 36608K, avx2 avx512f'."""
    facts = cpu_facts() if facts is None else facts
    ident = ", ".join(f"{k} {facts[f'cpu_{k}']}" for k in ("family", "model", "stepping") if facts.get(f"cpu_{k}"))
    caches = ", ".join(f"{k[len('cache_'):]} {v}" for k, v in facts.items() if k.startswith("cache_"))
    parts = [facts.get("cpu", "?") + (f" ({ident})" if ident else ""), f"{facts.get('cpu_cores', '?')} cores"]
    parts += [p for p in (caches, facts.get("cpu_flags", "")) if p]
    return ", ".join(parts)
