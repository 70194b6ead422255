import math
import random

import numpy as np
import pytest
import torch

from cbev.errors import DataError
from cbev.train.checkpoint import (checkpoint_path, latest_checkpoint, load_checkpoint,
                                   save_checkpoint)
from cbev.train.losses import similarity_logits, symmetric_infonce
from cbev.train.sampler import HardNegativeBatchSampler
from cbev.train.schedule import cosine_with_warmup, warmup_cosine_factor

N_ROWS, BATCH = 64, 8


def _draws(np_rng: np.random.Generator) -> list:
    return [torch.rand(3).tolist(), torch.randn(2).tolist(), random.random(),
            np.random.random(), np_rng.random(2).tolist(), torch.randperm(6).tolist()]


def test_round_trip_restores_every_rng(tmp_path):
    torch.manual_seed(3)
    random.seed(4)
    np.random.seed(5)
    np_rng = np.random.default_rng(6)
    _draws(np_rng)  # move away from the seeded states
    model = torch.nn.Linear(2, 2)
    path = save_checkpoint(tmp_path / "c.pt", model=model, epoch=0, step=0, np_rng=np_rng)
    expected = _draws(np_rng)
    other_rng = np.random.default_rng(99)
    load_checkpoint(path, model=model, np_rng=other_rng)
    assert _draws(other_rng) == expected


class _Net(torch.nn.Module):
    """A tiny two-tower model whose forward uses the RNG (dropout)."""

    def __init__(self) -> None:
        super().__init__()
        self.body = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Dropout(0.3),
                                        torch.nn.Linear(16, 6))

    def forward(self, x):
        return self.body(x)


def _setup(total_steps: int):
    torch.manual_seed(0)
    net = _Net()
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-2)
    scheduler = cosine_with_warmup(optimizer, warmup_steps=3, total_steps=total_steps)
    ids = np.arange(N_ROWS)
    latlon = np.stack([np.linspace(47.0, 47.01, N_ROWS), np.full(N_ROWS, 8.0)], axis=1)
    sampler = HardNegativeBatchSampler(ids, BATCH, query_latlon=latlon, seed=1)
    return net, optimizer, scheduler, sampler


def _data():
    g = torch.Generator().manual_seed(42)
    return torch.randn(N_ROWS, 4, generator=g), torch.randn(N_ROWS, 4, generator=g)


def _train(net, optimizer, scheduler, sampler, epochs, start_epoch=0, stop_after=None):
    """Plain loop; returns the number of steps done. Stops after `stop_after` steps if given."""
    xq, xa = _data()
    steps = 0
    for epoch in range(start_epoch, epochs):
        sampler.set_epoch(epoch)
        for batch in sampler:
            loss = symmetric_infonce(similarity_logits(net(xq[batch]), net(xa[batch]), 0.1))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            scheduler.step()
            steps += 1
            if stop_after is not None and steps == stop_after:
                return epoch, steps
    return epochs, steps


def test_resumed_training_equals_uninterrupted_training(tmp_path):
    per_epoch = len(_setup(100)[3])
    total = 2 * per_epoch
    reference = _setup(total)
    _train(*reference, epochs=2)

    first = _setup(total)
    epoch, steps = _train(*first, epochs=2, stop_after=per_epoch + 2)  # mid second epoch
    net, optimizer, scheduler, sampler = first
    path = save_checkpoint(checkpoint_path(tmp_path, epoch, steps), model=net, optimizer=optimizer,
                           scheduler=scheduler, sampler=sampler, epoch=epoch, step=steps,
                           extra={"note": "mid-epoch"})
    torch.manual_seed(123)  # whatever happens between the runs must not matter

    resumed = _setup(total)
    payload = load_checkpoint(latest_checkpoint(tmp_path), model=resumed[0], optimizer=resumed[1],
                              scheduler=resumed[2], sampler=resumed[3])
    assert (payload["epoch"], payload["step"], payload["extra"]) == (epoch, steps, {"note": "mid-epoch"})
    _, more = _train(*resumed, epochs=2, start_epoch=payload["epoch"])
    assert steps + more == total
    for p, q in zip(reference[0].parameters(), resumed[0].parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    assert resumed[2].get_last_lr() == reference[2].get_last_lr()
    assert path.is_file() and not list(tmp_path.glob("*.tmp"))


def test_wrapped_model_is_saved_without_the_wrapper_prefix(tmp_path):
    inner = torch.nn.Linear(3, 2)
    wrapped = torch.nn.DataParallel(inner)  # has `.module`, like DistributedDataParallel
    save_checkpoint(tmp_path / "w.pt", model=wrapped, epoch=1, step=5)
    fresh = torch.nn.Linear(3, 2)
    load_checkpoint(tmp_path / "w.pt", model=fresh, restore_rng=False)
    torch.testing.assert_close(fresh.weight, inner.weight)
    assert set(torch.load(tmp_path / "w.pt", weights_only=True)["model"]) == {"weight", "bias"}


def test_latest_checkpoint_orders_by_epoch_then_step(tmp_path):
    assert latest_checkpoint(tmp_path / "missing") is None
    assert latest_checkpoint(tmp_path) is None
    model = torch.nn.Linear(1, 1)
    save_checkpoint(tmp_path / "last.pt", model=model, epoch=0, step=0)
    assert latest_checkpoint(tmp_path) == tmp_path / "last.pt"  # a rolling checkpoint alone
    for epoch, step in [(0, 900), (2, 10), (1, 500), (2, 9)]:
        save_checkpoint(checkpoint_path(tmp_path, epoch, step), model=model, epoch=epoch, step=step)
    (tmp_path / ".checkpoint_e0009_s000000001.pt.x.tmp").write_bytes(b"partial")
    (tmp_path / "notes.pt").write_bytes(b"x")
    assert latest_checkpoint(tmp_path) == checkpoint_path(tmp_path, 2, 10)


def test_bad_checkpoints_are_reported(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(DataError, match="not a cbev checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    (tmp_path / "cut.pt").write_bytes(b"\x80\x02truncated")
    with pytest.raises(DataError, match="cannot read"):
        load_checkpoint(tmp_path / "cut.pt")


def test_schedule_warms_up_linearly_then_decays_by_cosine_to_zero():
    warmup, total = 4, 14
    assert [warmup_cosine_factor(s, warmup, total) for s in range(warmup)] == [0.25, 0.5, 0.75, 1.0]
    assert warmup_cosine_factor(warmup, warmup, total) == 1.0
    assert warmup_cosine_factor(9, warmup, total) == pytest.approx(0.5)  # half way through decay
    assert warmup_cosine_factor(total, warmup, total) == pytest.approx(0.0, abs=1e-15)
    assert warmup_cosine_factor(total + 5, warmup, total) == pytest.approx(0.0, abs=1e-15)

    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=0.1)
    scheduler = cosine_with_warmup(optimizer, warmup, total)
    seen = []
    for _ in range(total):
        seen.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    expected = [0.1 * ((s + 1) / warmup if s < warmup
                       else 0.5 * (1 + math.cos(math.pi * (s - warmup) / (total - warmup))))
                for s in range(total)]
    assert seen == pytest.approx(expected, rel=1e-12)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-15)
    with pytest.raises(ValueError, match="total_steps"):
        cosine_with_warmup(optimizer, 10, 10)
