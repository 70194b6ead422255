"""Host facts recorded beside every benchmark figure: read from a planted /proc/cpuinfo and sysfs tree."""
from __future__ import annotations

from pathlib import Path

from cbev.bench import runtime
from cbev.host import cpu_facts, describe_cpu

CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 85
model name\t: Intel(R) Xeon(R) CPU @ 2.00GHz
stepping\t: 4
flags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw avx512vl

processor\t: 1
cpu family\t: 99
model name\t: another core
"""


def _plant_cache(root: Path, index: int, level: int, kind: str, size: str) -> None:
    d = root / f"index{index}"
    d.mkdir(parents=True)
    (d / "level").write_text(f"{level}\n")
    (d / "type").write_text(f"{kind}\n")
    (d / "size").write_text(f"{size}\n")


def test_cpu_facts_from_planted_files(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(CPUINFO)
    caches = tmp_path / "cache"
    _plant_cache(caches, 0, 1, "Data", "32K")
    _plant_cache(caches, 1, 1, "Instruction", "32K")
    _plant_cache(caches, 2, 2, "Unified", "1024K")
    _plant_cache(caches, 3, 3, "Unified", "36608K")
    facts = cpu_facts(cpuinfo, caches)
    # the first processor's block only, the vector units in a fixed order
    assert (facts["cpu"], facts["cpu_family"], facts["cpu_model"], facts["cpu_stepping"]) == \
        ("Intel(R) Xeon(R) CPU @ 2.00GHz", "6", "85", "4")
    assert (facts["cache_L1d"], facts["cache_L1i"], facts["cache_L2"], facts["cache_L3"]) == \
        ("32K", "32K", "1024K", "36608K")
    assert facts["cpu_flags"] == "sse4_2 avx avx2 fma avx512f avx512bw avx512vl"
    line = describe_cpu(facts)
    assert line.startswith("Intel(R) Xeon(R) CPU @ 2.00GHz (family 6, model 85, stepping 4)")
    assert "L2 1024K, L3 36608K" in line


def test_cpu_facts_without_linux_files(tmp_path):
    facts = cpu_facts(tmp_path / "absent", tmp_path / "absent-cache")
    assert facts["cpu"] and facts["cpu_model"] == "" and facts["cpu_flags"] == ""
    assert not any(key.startswith("cache_") for key in facts)


def test_machine_info_carries_the_host_facts():
    info = runtime.machine_info("cpu")
    assert {k: v for k, v in info.items() if k in cpu_facts()} == cpu_facts()
