"""What determines a training job's result, as one digest: a checkpoint resumes only under the same one.

The digest covers the whole config the job receives, the job's arguments, the prepared data (index
CSVs by content, arrays by header, size and modification time: hashing tens of GB per start would cost
minutes), the contents of the mining and initial models, and the code of the `cbev` package.
"""
from __future__ import annotations

import hashlib
import json
from functools import lru_cache
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]


def file_digest(path: str | Path, chunk: int = 1 << 20) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            h.update(block)
    return h.hexdigest()


@lru_cache(maxsize=1)
def code_version() -> str:
    """sha256 over the package's Python and C++ sources (path and bytes)."""
    h = hashlib.sha256()
    for path in sorted(p for p in _PACKAGE.rglob("*") if p.suffix in (".py", ".cpp", ".h") and p.is_file()):
        h.update(str(path.relative_to(_PACKAGE)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def prepared_digest(folder: str | Path) -> str:
    """The prepared dataset folder: CSVs by content, .npy arrays by name, size and mtime."""
    h = hashlib.sha256()
    for path in sorted(Path(folder).iterdir()):
        if path.name.startswith(".") or not path.is_file():
            continue
        stat = path.stat()
        h.update(path.name.encode() + b"\0")
        if path.suffix == ".csv":
            h.update(file_digest(path).encode())
        else:
            h.update(f"{stat.st_size}:{stat.st_mtime_ns}".encode())
    return h.hexdigest()


def job_digest(config: dict, arguments: dict, prepared: str | Path,
               models: dict[str, str | Path | None]) -> str:
    """One hex digest of the config, the job's arguments, its input files and the code."""
    blob = {"config": config, "arguments": arguments, "prepared": prepared_digest(prepared),
            "models": {k: None if v is None else file_digest(v) for k, v in sorted(models.items())},
            "code": code_version()}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, separators=(",", ":"),
                                     default=str).encode()).hexdigest()[:16]
