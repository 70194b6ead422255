"""Training checkpoints: model, optimizer, scheduler, sampler position and every RNG state,
written atomically so a resumed run draws the same random numbers as an uninterrupted one.

Files are named `checkpoint_e<epoch>_s<step>.pt` (`checkpoint_path`), or a loop keeps one
rolling `last.pt`; `latest_checkpoint` finds either. They are read back with
`torch.load(weights_only=True)`: `extra` must hold plain data (numbers, strings, lists,
dicts, tensors). numpy arrays inside RNG states are stored as tensors.
"""
from __future__ import annotations

import random
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cbev.errors import DataError
from cbev.io import torch_save

FORMAT = "cbev-checkpoint"
VERSION = 1
LAST = "last.pt"
_NAME = re.compile(r"^checkpoint_e(\d+)_s(\d+)\.pt$")


def checkpoint_path(directory: str | Path, epoch: int, step: int) -> Path:
    return Path(directory) / f"checkpoint_e{epoch:04d}_s{step:09d}.pt"


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The `checkpoint_e*_s*.pt` of highest (epoch, step) in `directory`; else its `last.pt`;
    None if there is neither."""
    directory = Path(directory)
    if not directory.is_dir():
        return None
    found = [(int(m[1]), int(m[2]), p) for p in directory.iterdir() if (m := _NAME.match(p.name))]
    if found:
        return max(found)[2]
    last = directory / LAST
    return last if last.is_file() else None


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The bare module inside DDP (`.module`) or torch.compile (`._orig_mod`) wrappers."""
    while True:
        inner = getattr(model, "module", None) or getattr(model, "_orig_mod", None)
        if not isinstance(inner, torch.nn.Module):
            return model
        model = inner


def _state(obj: Any) -> Any:
    if obj is None or isinstance(obj, Mapping):
        return obj
    return obj.state_dict()


def _pack(value: Any) -> Any:
    """numpy arrays -> tensors (torch.load with weights_only refuses numpy objects)."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": torch.from_numpy(value.astype(np.int64) if value.dtype.kind in "iu"
                                                else value), "dtype": str(value.dtype)}
    if isinstance(value, dict):
        return {k: _pack(v) for k, v in value.items()}
    return value


def _unpack(value: Any) -> Any:
    if isinstance(value, dict):
        if "__ndarray__" in value:
            return value["__ndarray__"].cpu().numpy().astype(value["dtype"])
        return {k: _unpack(v) for k, v in value.items()}
    return value


def rng_state(np_rng: np.random.Generator | None = None) -> dict:
    """States of torch (CPU and every CUDA device), python `random`, numpy's global RNG and
    `np_rng` if given."""
    state = {"torch": torch.get_rng_state(), "python": random.getstate(),
             "numpy_global": _pack(np.random.get_state(legacy=False)),
             "numpy": None if np_rng is None else _pack(np_rng.bit_generator.state),
             "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}
    return state


def set_rng_state(state: dict, np_rng: np.random.Generator | None = None) -> None:
    torch.set_rng_state(state["torch"].cpu())
    random.setstate(state["python"])
    np.random.set_state(_unpack(state["numpy_global"]))
    if np_rng is not None and state["numpy"] is not None:
        np_rng.bit_generator.state = _unpack(state["numpy"])
    if state["cuda"] is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"][: torch.cuda.device_count()]])


def save_checkpoint(path: str | Path, *, model: torch.nn.Module, optimizer=None, scheduler=None,
                    sampler=None, epoch: int, step: int, extra: dict | None = None,
                    scaler=None, np_rng: np.random.Generator | None = None) -> Path:
    """Write everything a resumed run needs; the file appears complete or not at all.

    `optimizer`, `scheduler`, `sampler`, `scaler` may be objects with `state_dict()` or
    state dicts already (e.g. `sampler.state_dict(position=k)` under a prefetching DataLoader).
    """
    payload = {"format": FORMAT, "version": VERSION, "epoch": int(epoch), "step": int(step),
               "model": _unwrap(model).state_dict(), "optimizer": _state(optimizer),
               "scheduler": _state(scheduler), "sampler": _state(sampler), "scaler": _state(scaler),
               "rng": rng_state(np_rng), "extra": extra or {}}
    torch_save(payload, path)
    return Path(path)


def load_checkpoint(path: str | Path, *, model: torch.nn.Module | None = None, optimizer=None,
                    scheduler=None, sampler=None, scaler=None,
                    np_rng: np.random.Generator | None = None, restore_rng: bool = True,
                    map_location: str | torch.device = "cpu", strict: bool = True) -> dict:
    """Restore the given objects (and the RNG states) in place; return the whole payload
    (its `epoch`, `step` and `extra` are what the loop continues from)."""
    path = Path(path)
    if not path.is_file():
        raise DataError("checkpoint not found", path=path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # a truncated or foreign file
        raise DataError(f"cannot read checkpoint: {exc}", path=path) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DataError("not a cbev checkpoint", path=path, key="format")
    if payload.get("version") != VERSION:
        raise DataError(f"checkpoint version {payload.get('version')}, expected {VERSION}",
                        path=path, key="version")
    for name, obj in (("optimizer", optimizer), ("scheduler", scheduler),
                      ("sampler", sampler), ("scaler", scaler)):
        if obj is not None and payload[name] is None:
            raise DataError(f"checkpoint holds no {name} state", path=path, key=name)
    if model is not None:
        _unwrap(model).load_state_dict(payload["model"], strict=strict)
    if optimizer is not None:
        optimizer.load_state_dict(payload["optimizer"])
    if scheduler is not None:
        scheduler.load_state_dict(payload["scheduler"])
    if sampler is not None:
        sampler.load_state_dict(payload["sampler"])
    if scaler is not None:
        scaler.load_state_dict(payload["scaler"])
    if restore_rng:
        set_rng_state(payload["rng"], np_rng)
    return payload
