"""Data-parallel training pieces: process group set-up from torchrun's environment, a
gather that keeps gradients, and the contrastive loss of a batch split across ranks.

Convention of `distributed_symmetric_infonce`: every rank holds a contiguous share of the
batch (rank r holds rows r*m .. r*m + m - 1). Each rank scores its own queries against all
gathered aerials (its rows of the n x n matrix) and its own aerials against all gathered
queries (its columns). The rank's loss is multiplied by the world size, so that
- the mean of the ranks' losses is the single-process loss on the whole batch, and
- after DDP's gradient averaging, the gradients are those of the single-process loss.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Callable, TypeVar

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor

from cbev.errors import CbevError
from cbev.train.losses import symmetric_infonce

T = TypeVar("T")


@dataclass(frozen=True)
class World:
    """Where this process stands: its global rank, the number of processes, its local rank."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def size(self) -> int:
        """Alias of `world_size`."""
        return self.world_size


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise CbevError(f"environment variable {name} must be an integer, got {value!r}") from None


def _initialised() -> bool:
    return dist.is_available() and dist.is_initialized()


def init_distributed(backend: str | None = None, timeout: timedelta | None = None) -> World:
    """Join the process group described by torchrun's RANK, WORLD_SIZE and LOCAL_RANK.

    Without those variables (or WORLD_SIZE = 1) nothing is initialised and a one-process
    world is returned. The backend is nccl when CUDA is available, gloo otherwise; the
    rendezvous uses MASTER_ADDR / MASTER_PORT (env://), which torchrun sets.
    """
    world_size = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", rank)
    if backend is None:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend not in ("nccl", "gloo"):
        raise ValueError(f"unknown backend {backend!r} (nccl or gloo)")
    if backend == "nccl":
        torch.cuda.set_device(local_rank)
        device = torch.device("cuda", local_rank)
    else:
        device = torch.device("cpu")
    if world_size > 1 and not _initialised():
        if not 0 <= rank < world_size:
            raise CbevError(f"environment variable RANK = {rank} lies outside 0..{world_size - 1} (WORLD_SIZE)")
        kwargs = {} if timeout is None else {"timeout": timeout}
        dist.init_process_group(backend=backend, init_method="env://",
                                rank=rank, world_size=world_size, **kwargs)
    return World(rank=rank, world_size=world_size, local_rank=local_rank, device=device)


def world() -> World:
    """The current world (one process when no process group is initialised)."""
    if not _initialised():
        device = torch.device("cuda", torch.cuda.current_device()) if torch.cuda.is_available() \
            else torch.device("cpu")
        return World(rank=0, world_size=1, local_rank=0, device=device)
    rank = dist.get_rank()
    local_rank = _env_int("LOCAL_RANK", rank)
    backend = dist.get_backend()
    device = torch.device("cuda", local_rank) if backend == "nccl" else torch.device("cpu")
    return World(rank=rank, world_size=dist.get_world_size(), local_rank=local_rank, device=device)


def is_main() -> bool:
    """True on rank 0 (and in a one-process run): the process that writes outputs."""
    return not _initialised() or dist.get_rank() == 0


def barrier() -> None:
    if _initialised():
        dist.barrier()


def cleanup() -> None:
    if _initialised():
        dist.destroy_process_group()


def broadcast_from_main(obj: T) -> T:
    """Rank 0's `obj` (picklable) on every rank; `obj` itself in a one-process run."""
    if not _initialised():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def all_reduce_mean(x: Tensor) -> Tensor:
    """Mean of `x` over ranks, without gradient (for logging)."""
    if not _initialised():
        return x.detach().clone()
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y / dist.get_world_size()


class _AllGatherWithGrad(torch.autograd.Function):
    """Concatenate every rank's tensor along dim 0; the backward pass sums the gradient of the
    concatenation over ranks (each rank's loss may use every slice) and keeps this rank's slice."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:  # type: ignore[override]
        ctx.rank = dist.get_rank()
        ctx.rows = x.shape[0]
        parts = [torch.empty_like(x) for _ in range(dist.get_world_size())]
        dist.all_gather(parts, x.contiguous())
        return torch.cat(parts, dim=0)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:  # type: ignore[override]
        # all_reduce then slice rather than reduce_scatter: gloo has no reduce_scatter.
        total = grad.contiguous().clone()
        dist.all_reduce(total, op=dist.ReduceOp.SUM)
        start = ctx.rank * ctx.rows
        return total[start:start + ctx.rows]


def all_gather_with_grad(x: Tensor) -> Tensor:
    """All ranks' `x` concatenated along dim 0 (same shape on every rank), differentiable."""
    if not _initialised() or dist.get_world_size() == 1:
        return x
    return _AllGatherWithGrad.apply(x)


PairScores = Callable[[Tensor, Tensor], Tensor]


def distributed_symmetric_infonce(q: Tensor, a: Tensor, score_fn: PairScores, *,
                                  label_smoothing: float = 0.1, scale: float = 1.0) -> Tensor:
    """Symmetric InfoNCE of the whole (all-rank) batch, from this rank's share of it.

    `q`, `a`: this rank's queries and aerials (any leading-dim-n tensors: vectors or maps);
    `score_fn(qs, as_)` returns the (len(qs), len(as_)) pair scores (e.g. `similarity_logits`
    for stage 1, BEV retrieval scores for stage 2). See the module docstring for the scaling.
    """
    if q.shape[0] != a.shape[0]:
        raise ValueError(f"{q.shape[0]} queries but {a.shape[0]} aerials on this rank")
    if not _initialised() or dist.get_world_size() == 1:
        return symmetric_infonce(score_fn(q, a), label_smoothing=label_smoothing, scale=scale)
    size, rank, m = dist.get_world_size(), dist.get_rank(), q.shape[0]
    q_all, a_all = all_gather_with_grad(q), all_gather_with_grad(a)
    n = q_all.shape[0]
    target = torch.arange(rank * m, rank * m + m, device=q.device)
    rows = score_fn(q, a_all) * scale                   # (m, n): this rank's rows
    cols = score_fn(q_all, a).transpose(0, 1) * scale   # (m, n): this rank's columns
    ce_rows = F.cross_entropy(rows, target, label_smoothing=label_smoothing, reduction="sum")
    ce_cols = F.cross_entropy(cols, target, label_smoothing=label_smoothing, reduction="sum")
    return (ce_rows + ce_cols) * (0.5 * size / n)
