"""Learning-rate schedule: linear warm-up, then cosine decay to zero (stepped once per batch)."""
from __future__ import annotations

import math

import torch
from torch.optim.lr_scheduler import LambdaLR



def warmup_cosine_factor(step: int, warmup_steps: int, total_steps: int) -> float:
    """Factor on the base LR before optimizer step `step` (0-based).

    Warm-up: (step + 1) / warmup_steps, reaching 1 at the last warm-up step; then
    0.5 * (1 + cos(pi * t)) with t = (step - warmup_steps) / (total_steps - warmup_steps),
    so 1 at the first step after warm-up and 0 at `total_steps` (and after).
    """
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    t = min(1.0, (step - warmup_steps) / (total_steps - warmup_steps))
    return 0.5 * (1.0 + math.cos(math.pi * t))


def cosine_with_warmup(optimizer: torch.optim.Optimizer, warmup_steps: int,
                       total_steps: int) -> LambdaLR:
    """Per-step scheduler: call `scheduler.step()` after each `optimizer.step()`."""
    if warmup_steps < 0 or int(warmup_steps) != warmup_steps:
        raise ValueError(f"warmup_steps must be a non-negative integer, got {warmup_steps!r}")
    if int(total_steps) != total_steps or total_steps <= warmup_steps:
        raise ValueError(f"total_steps ({total_steps!r}) must be an integer above warmup_steps "
                          f"({warmup_steps})")
    warmup, total = int(warmup_steps), int(total_steps)
    return LambdaLR(optimizer, lambda step: warmup_cosine_factor(step, warmup, total))
