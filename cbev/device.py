"""The compute device a command runs its models on, and one line that says what it is."""
from __future__ import annotations

import torch

from cbev.errors import ConfigError


def _gpu_problem() -> str:
    """Why torch sees no usable GPU (for the error message)."""
    if torch.version.cuda is None:
        return "this torch is a CPU-only build"
    try:
        torch.cuda.init()
    except Exception as exc:  # the driver's own words: too old, not loaded, no device
        return f"torch {torch.__version__} (CUDA {torch.version.cuda}) cannot initialise CUDA: {exc}"
    return "no CUDA device is visible (CUDA_VISIBLE_DEVICES?)"


def describe(device: torch.device) -> str:
    """GPU name and memory, driver and CUDA versions (or the CPU), torch and timm versions."""
    import timm

    versions = f"torch {torch.__version__}, timm {timm.__version__}"
    if device.type != "cuda":
        return f"cpu ({torch.get_num_threads()} threads); {versions}"
    props = torch.cuda.get_device_properties(device)
    driver = getattr(torch.cuda, "driver_version", None)
    return (f"{device} {props.name}, {props.total_memory / 2**30:.0f} GiB; CUDA {torch.version.cuda}"
            f"{f', driver {driver()}' if callable(driver) else ''}; {versions}")


def resolve_device(name: str, announce: bool = True) -> torch.device:
    """`auto` -> the GPU when usable, else the CPU; `cuda` without a usable GPU is an error naming the
    `device` key (a paper run must never fall back to weeks on the CPU). Prints one line saying which."""
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device is cuda, but {_gpu_problem()}; set device: cpu or auto to run on the CPU",
                          key="device")
    if name == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(name)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", torch.cuda.current_device())
    if announce:
        how = f"auto -> {device.type}" if name == "auto" else name
        print(f"device ({how}): {describe(device)}", flush=True)
    return device
