"""Two gloo processes on the CPU against one process on the whole batch."""
import functools
import os
import socket
from datetime import timedelta

import torch
import torch.multiprocessing as mp

from cbev.train.distributed import (all_gather_with_grad, cleanup, distributed_symmetric_infonce,
                                    init_distributed, is_main, world)
from cbev.train.losses import similarity_logits, symmetric_infonce

N, D_IN, D_OUT, WORLD = 8, 5, 4, 2


def _data():
    g = torch.Generator().manual_seed(0)
    xq = torch.randn(N, D_IN, generator=g, dtype=torch.float64)
    xa = torch.randn(N, D_IN, generator=g, dtype=torch.float64)
    return xq, xa


def _model() -> torch.nn.Linear:
    torch.manual_seed(1)
    return torch.nn.Linear(D_IN, D_OUT).double()


def neg_sq_distance(q: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """A pair score that is not a cosine (as stage 2's BEV scores are not)."""
    return -torch.cdist(q, a) ** 2


SCORES = {"cosine": functools.partial(similarity_logits, temperature=0.05),
          "distance": neg_sq_distance}


def _worker(rank: int, port: int, out_dir: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(WORLD), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    here = init_distributed(backend="gloo", timeout=timedelta(seconds=60))
    assert here.world_size == WORLD and world().rank == rank and is_main() == (rank == 0)
    m = N // WORLD
    xq, xa = _data()
    mine = slice(rank * m, rank * m + m)
    result = {}

    # The gather's gradient: every rank's loss sum(w * gathered) reaches each slice.
    x = xq[mine].clone().requires_grad_(True)
    w = torch.arange(N * D_IN, dtype=torch.float64).reshape(N, D_IN)
    gathered = all_gather_with_grad(x)
    (gathered * w).sum().backward()
    result["gathered"] = gathered.detach()
    result["gather_grad"] = x.grad

    model = torch.nn.parallel.DistributedDataParallel(_model())
    for name, score in SCORES.items():
        model.zero_grad()
        loss = distributed_symmetric_infonce(model(xq[mine]), model(xa[mine]), score,
                                             label_smoothing=0.1)
        loss.backward()  # DDP averages the gradients over the ranks
        result[name] = (loss.detach(), model.module.weight.grad.clone(), model.module.bias.grad.clone())
    torch.save(result, os.path.join(out_dir, f"rank{rank}.pt"))
    cleanup()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_rank_step_equals_one_process_on_the_whole_batch(tmp_path):
    mp.spawn(_worker, args=(_free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in range(WORLD)]
    xq, xa = _data()
    m = N // WORLD

    w = torch.arange(N * D_IN, dtype=torch.float64).reshape(N, D_IN)
    for r, res in enumerate(ranks):
        torch.testing.assert_close(res["gathered"], xq, rtol=0, atol=0)
        torch.testing.assert_close(res["gather_grad"], WORLD * w[r * m:(r + 1) * m], rtol=0, atol=0)

    for name, score in SCORES.items():
        model = _model()
        loss = symmetric_infonce(score(model(xq), model(xa)), label_smoothing=0.1)
        loss.backward()
        rank_losses = torch.stack([res[name][0] for res in ranks])
        assert abs(rank_losses.mean().item() - loss.item()) < 1e-5, name
        for res in ranks:
            _, weight_grad, bias_grad = res[name]
            torch.testing.assert_close(weight_grad, model.weight.grad, rtol=0, atol=1e-5)
            torch.testing.assert_close(bias_grad, model.bias.grad, rtol=0, atol=1e-5)
        # the check has teeth: the two halves alone give other gradients
        half = _model()
        symmetric_infonce(score(half(xq[:m]), half(xa[:m])), label_smoothing=0.1).backward()
        assert (half.weight.grad - model.weight.grad).abs().max() > 1e-3, name


def test_one_process_world_falls_back_to_the_plain_loss():
    assert world().world_size == 1 and is_main()
    xq, xa = _data()
    x = xq.clone()
    assert all_gather_with_grad(x) is x
    score = SCORES["cosine"]
    torch.testing.assert_close(distributed_symmetric_infonce(xq, xa, score),
                               symmetric_infonce(score(xq, xa)))
