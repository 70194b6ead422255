"""Training loop shared by both stages: mined batches, AdamW + warm-up cosine, resume, DDP.

`train(stage, ...)` is what `cbev train` (and so the Snakemake rules) call. Outputs in `out_dir`:
checkpoints/last.pt (rolling, atomic, everything a resumed run needs), log.csv (one row per epoch:
loss, lr, in-batch R@1, seconds of training and of data loading, the validation metrics of
cbev.train.validation and the seconds they took) and model.pt (the last epoch's weights with the model
config; nothing is selected on the validation numbers).
"""
from __future__ import annotations

import time
import warnings
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Iterator

import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from cbev.config import per_dataset, pose_temperature, stage_epochs
from cbev.data.dataset import PairDataset, PreparedData
from cbev.device import resolve_device
from cbev.errors import CbevError, ConfigError
from cbev.io import torch_save, write_csv
from cbev.models.factory import build_model, embed, model_from_payload
from cbev.train import distributed as dist_utils
from cbev.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from cbev.train.job_identity import job_digest
from cbev.train.losses import PairScorer, in_batch_recall_at_1
from cbev.train.sampler import HardNegativeBatchSampler
from cbev.train.schedule import cosine_with_warmup
from cbev.train.validation import Validator, not_measured, preserved_rng


class UnreadableCheckpoint(Exception):
    """A checkpoint file that cannot be read (truncated, from a newer torch, a transient I/O error)."""


def _checkpoint_hash(path: Path) -> str | None:
    """The job digest a checkpoint was written under; None for a cbev checkpoint without one."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UnreadableCheckpoint(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
    return payload.get("extra", {}).get("config_hash") if isinstance(payload, dict) else None


def _set_aside(path: Path, why: str) -> Path:
    """Rename a checkpoint that will not be resumed, never delete it (it may be a day of training)."""
    target = path.with_name(f"{path.name}.{why}")
    n = 1
    while target.exists():
        target, n = path.with_name(f"{path.name}.{why}.{n}"), n + 1
    path.rename(target)
    return target


@contextmanager
def _stage_keys(stage: str) -> Iterator[None]:
    """The sampler names its own settings (`batch_size`, `min_distance_m`): report them as the config keys
    of this stage's training section."""
    try:
        yield
    except ConfigError as exc:
        raise ConfigError(exc.message, key=f"train.{stage}.{exc.key}" if exc.key else None) from None


def rotate_augmentation(stage_cfg: dict, dataset: str, benchmark: str | None = None) -> bool:
    """`train.stageN.rotate_augmentation` for `dataset` (a folder named after no dataset rotates, as the paper)."""
    return bool(per_dataset(stage_cfg.get("rotate_augmentation", True), dataset, True, benchmark))


def _collate(items: list[dict]) -> dict:
    return {k: torch.stack([it[k] for it in items]) if torch.is_tensor(items[0][k])
            else torch.tensor([it[k] for it in items]) for k in items[0]}


def _load_init(net: torch.nn.Module, path: str | Path, stage: str, device: torch.device,
               partial: bool = False) -> None:
    """Copy the weights of model.pt at `path` (same stage) into `net`: all of them (same architecture), or
    with `partial` every tensor whose name and shape fit (a pretrained model whose heads may differ, e.g.
    another stride's); every backbone tensor must fit either way."""
    payload = torch.load(path, map_location=device, weights_only=True)
    if payload.get("stage") != stage:
        raise CbevError(f"initial weights are a {payload.get('stage')} model, this run trains {stage}", path=path)
    if partial:
        own = net.state_dict()
        fits = {k: v for k, v in payload["model"].items() if k in own and own[k].shape == v.shape}
        missing = sorted(k for k in own if ".backbone." in f".{k}" and k not in fits)
        if missing:
            raise CbevError(f"pretrained weights do not fit this {stage} model's backbone "
                            f"({len(missing)} tensors, first {missing[0]})", path=path)
        net.load_state_dict(fits, strict=False)
        print(f"pretrained weights: {len(fits)} of {len(own)} tensors from {path}")
        return
    try:
        net.load_state_dict(payload["model"])
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise CbevError(f"initial weights do not fit this {stage} model ({first})", path=path) from None


def train(stage: str, config: dict, prepared: str | Path, benchmark: str, orientation: str,
          out_dir: str | Path, aerial_array: str | None = None, mining_model: str | Path | None = None,
          min_distance_m: float | None = None,
          init_model: str | Path | None = None, pretrained_model: str | Path | None = None) -> Path:
    """Train one stage on `benchmark` of a prepared dataset; return the path of model.pt.

    Stage 2 mines its hard negatives with the stage-1 model at `mining_model` (its embeddings of
    the training queries and aerials, computed once); without one it mines by GPS. `init_model`: a
    model.pt of the same stage and architecture whose weights start the training (e.g. the known-orientation
    model for an unknown-orientation run); `pretrained_model`: a model.pt of the same stage trained on other
    data, whose fitting tensors start the training where `init_model` is not given (the synthetic stand-in for
    the paper's ImageNet weights). Resuming a checkpoint takes precedence over both.
    """
    if stage not in ("stage1", "stage2"):
        raise ValueError(f"stage must be 'stage1' or 'stage2', not {stage!r}")
    device = resolve_device(config["device"])
    # gloo whenever training runs on the CPU, also on a machine that has GPUs
    world = dist_utils.init_distributed(backend="nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        device = torch.device("cuda", world.local_rank)
    tcfg = config["train"][stage]
    if tcfg["batch_size"] % world.size:
        # every rank must hold the same share: the all-gather of embeddings needs equal shapes
        raise ConfigError(f"batch size {tcfg['batch_size']} does not split evenly over {world.size} processes",
                          key=f"train.{stage}.batch_size")
    seed = int(config["seed"])
    torch.manual_seed(seed)
    out_dir = Path(out_dir)
    data = PreparedData.open(prepared)
    dataset_name = Path(prepared).name
    n_epochs = stage_epochs(tcfg, dataset_name, from_known=orientation == "unknown" and init_model is not None,
                            benchmark=benchmark)
    rows = data.split_rows(benchmark, "train")
    aerial_array = aerial_array or ("aerial_stage1" if stage == "stage1" else "aerial_stage2")
    train_set = PairDataset(data, rows, aerial_array, orientation, augment=True,
                            flip=(stage == "stage1"), seed=seed, colour_jitter=tcfg.get("colour_jitter", 0.0),
                            rotate=rotate_augmentation(tcfg, dataset_name, benchmark),
                            shift=float(per_dataset(tcfg.get("shift_augmentation", 0.0), dataset_name, 0.0,
                                                    benchmark)))
    queries = data.queries.iloc[rows]
    # Stage 2 fills each batch with the hardest neighbours of a single query (the paper's wording);
    # stage 1 mixes nearest and drawn neighbours of several seeds (the sampler's defaults).
    hardest = {"neighbour_select": tcfg["batch_size"] - 1,
               "neighbour_nearest": tcfg["batch_size"] - 1} if stage == "stage2" else {}
    with _stage_keys(stage):
        sampler = HardNegativeBatchSampler.from_frames(
            queries, data.references, tcfg["batch_size"], seed=seed,
            min_distance_m=tcfg["min_distance_m"] if min_distance_m is None else min_distance_m, **hardest)
        first = sampler.batches(0)
    model = build_model(stage, config["model"], dataset_name, orientation).to(device)
    net = model
    if world.size > 1:
        # Depthwise conv weights (c, 1, k, k) get gradients whose stride on the size-1 dim differs from
        # the bucket's; for a size-1 dim the stride is immaterial, the warning is noise.
        warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    # Each query is in at most one batch of an epoch, so no epoch yields more batches than this; the
    # schedule must not reach lr 0 before the last epoch whatever mining yields.
    steps_per_epoch = len(rows) // tcfg["batch_size"]
    if len(first) == 0:
        raise ValueError(f"{len(rows)} training queries make no full batch of {tcfg['batch_size']}")
    optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg["lr"], weight_decay=tcfg["weight_decay"])
    scheduler = cosine_with_warmup(optimizer, warmup_steps=int(tcfg["warmup_epochs"] * steps_per_epoch),
                                   total_steps=n_epochs * steps_per_epoch)
    scorer = PairScorer(stage, model, tcfg.get("temperature", 0.0))  # stage 2: the model's own
    pos_rows = queries["pos"].to_numpy()

    def mine_with(embedder: torch.nn.Module, embedder_aerial: str) -> None:
        q_emb = embed(embedder, data.arrays["pano"], rows, device, desc="embed queries")
        aerial_ids = np.unique(pos_rows)
        a_emb = torch.zeros(int(aerial_ids.max()) + 1, q_emb.shape[1])
        a_emb[aerial_ids] = embed(embedder, data.arrays[embedder_aerial], aerial_ids, device, desc="embed aerials")
        sampler.set_neighbours(sampler.embedding_table(q_emb, a_emb))

    start_epoch, start_batch, history = 0, 0, []
    resumed_losses, resumed_recalls = [], []  # batches of the resumed epoch trained before its checkpoint
    ckpt_dir = out_dir / "checkpoints"
    # A checkpoint is resumed only if it was written by this very job (same config, arguments, input
    # files and code); another is set aside (renamed), never mixed in.
    run_hash = job_digest(config, {"stage": stage, "benchmark": benchmark, "orientation": orientation,
                                   "aerial": aerial_array, "min_distance_m": min_distance_m},
                          prepared, {"mining": mining_model, "init": init_model, "pretrained": pretrained_model})
    # Rank 0 decides, as it alone writes checkpoints: every rank then resumes the same one, or none.
    last = latest_checkpoint(ckpt_dir) if dist_utils.is_main() else None
    if last is not None:
        try:
            foreign = _checkpoint_hash(last) != run_hash
            why = "foreign"
        except UnreadableCheckpoint as exc:
            foreign, why = True, "unreadable"
            print(f"cannot read {last} ({exc})")
        if foreign:
            aside = _set_aside(last, why)
            print(f"ignoring {last}: written by another configuration, data or code" if why == "foreign"
                  else f"ignoring {last}: unreadable", f"(kept as {aside.name})")
            last = None
    last = dist_utils.broadcast_from_main(last)
    if stage == "stage2" and mining_model is not None:
        payload = torch.load(mining_model, map_location=device, weights_only=True)
        miner = model_from_payload(payload).to(device)
        # the stage-1 model sees the aerials it was trained on (Table 6's baseline*: the metric-size ones)
        mine_with(miner, payload.get("aerial", "aerial_stage1"))
        del miner
    mined = (sampler.neighbours, sampler.neighbour_source)  # restored after the random epochs
    if last is not None:
        state = load_checkpoint(last, model=net, optimizer=optimizer, scheduler=scheduler, sampler=sampler,
                                map_location=device)
        start_epoch, start_batch = state["extra"]["epoch"], state["extra"]["batch"]
        history = state["extra"]["history"]
        resumed_losses, resumed_recalls = state["extra"].get("losses", []), state["extra"].get("recalls", [])
    elif init_model is not None:
        _load_init(net, init_model, stage, device)
    elif pretrained_model is not None:
        _load_init(net, pretrained_model, stage, device, partial=True)
    autocast = (torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else nullcontext())
    # Validation runs on rank 0 (the other ranks receive its numbers) and draws no training randomness.
    validate = bool(config["train"]["validate"])
    # Held-out blocks: validation queries whose positive training has embedded are left out.
    by_block = (config["prepare"].get("val_by") or {}).get(benchmark, "block") == "block"
    validator = (Validator.build(stage, data, benchmark, orientation, aerial_array,
                                 int(config["train"]["val_queries"]), seed, device, pose_temperature(config),
                                 exclude_shared=by_block)
                 if validate and dist_utils.is_main() else None)
    every = int(tcfg["mining_every"])

    # Random batches for the first `random_epochs`: negatives mined on random weights are mostly
    # the query's own surroundings (overlapping tiles), which a net trained from scratch cannot tell apart.
    random_epochs = int(tcfg.get("random_epochs", 0))
    for epoch in range(start_epoch, n_epochs):
        if epoch < random_epochs:
            if sampler.neighbours is not None:
                sampler.set_neighbours(None)
        elif sampler.neighbours is None and mined[0] is not None:
            sampler.set_neighbours(mined[0], source=mined[1])
        sampler.set_epoch(epoch)
        train_set.set_epoch(epoch)
        if (stage == "stage1" and start_batch == 0 and epoch >= max(every, random_epochs)
                and (epoch % every == 0 or epoch == random_epochs)):
            mine_with(net, aerial_array)  # embeddings of the current model, recomputed every e epochs
        with _stage_keys(stage):
            batches = sampler.batches(epoch)
        local = [b[world.rank * len(b) // world.size:(world.rank + 1) * len(b) // world.size] for b in batches]
        loader = DataLoader(train_set, batch_sampler=local[start_batch:], collate_fn=_collate,
                            num_workers=config["train"]["num_workers"])
        # An epoch resumed inside logs the means over all its batches, as an uninterrupted one does.
        t0 = time.time()
        losses, recalls = (list(resumed_losses), list(resumed_recalls)) if start_batch else ([], [])
        bar = tqdm(loader, desc=f"{stage} epoch {epoch + 1}/{n_epochs}", leave=False,
                   disable=not dist_utils.is_main(), initial=start_batch, total=len(batches))
        data_seconds, fetched = 0.0, time.time()
        for i, batch in enumerate(bar, start=start_batch):
            data_seconds += time.time() - fetched  # waiting for the loader (decode, augment, collate)
            with autocast:
                q, a = scorer.encode(batch, device)
                loss = dist_utils.distributed_symmetric_infonce(
                    q, a, scorer, label_smoothing=tcfg["label_smoothing"])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            # Logged over the whole batch of all ranks, as a one-process run logs it.
            losses.append(dist_utils.all_reduce_mean(loss).item())
            with torch.no_grad():
                q_all, a_all = dist_utils.all_gather_with_grad(q.detach()), dist_utils.all_gather_with_grad(a.detach())
                recalls.append(in_batch_recall_at_1(scorer(q_all, a_all)))
            bar.set_postfix(loss=f"{losses[-1]:.3f}", r1=f"{recalls[-1]:.2f}")
            if (i + 1) % tcfg["checkpoint_every"] == 0 and i + 1 < len(batches) and dist_utils.is_main():
                save_checkpoint(ckpt_dir / "last.pt", model=net, optimizer=optimizer, scheduler=scheduler,
                                sampler=sampler.state_dict(position=i + 1), epoch=epoch, step=i + 1,
                                extra={"epoch": epoch, "batch": i + 1, "history": history,
                                       "losses": losses, "recalls": recalls, "config_hash": run_hash})
            fetched = time.time()
        seconds, t_val = round(time.time() - t0, 3), time.time()
        val = not_measured(stage)
        if validator is not None:
            with preserved_rng(device):
                val = validator(net)
        if validate:
            val = dist_utils.broadcast_from_main(val)
        history = history + [{"epoch": epoch + 1, "loss": float(np.mean(losses)) if losses else float("nan"),
                              "lr": optimizer.param_groups[0]["lr"],
                              "in_batch_r1": float(np.mean(recalls)) if recalls else float("nan"),
                              "seconds": seconds, "data_seconds": round(data_seconds, 3), **val,
                              "val_seconds": round(time.time() - t_val, 3)}]
        start_batch = 0
        if dist_utils.is_main():
            save_checkpoint(ckpt_dir / "last.pt", model=net, optimizer=optimizer, scheduler=scheduler,
                            sampler=sampler.state_dict(position=0), epoch=epoch + 1, step=0,
                            extra={"epoch": epoch + 1, "batch": 0, "history": history,
                                   "config_hash": run_hash})
            shown = "".join(f" {name} {history[-1][name]:.2f}" for name in val)
            print(f"{stage} epoch {epoch + 1}: loss {history[-1]['loss']:.4f} "
                  f"in-batch R@1 {history[-1]['in_batch_r1']:.3f}{shown} ({history[-1]['seconds']:.1f} s"
                  f" + validation {history[-1]['val_seconds']:.1f} s)")
    final = out_dir / "model.pt"
    if dist_utils.is_main():
        write_csv(pd.DataFrame(history), out_dir / "log.csv")
        calibrated = None
        if stage == "stage1":
            # Built here even when per-epoch validation is off: the prior's temperature needs it once.
            calib = validator or Validator.build(stage, data, benchmark, orientation, aerial_array,
                                                 int(config["train"]["val_queries"]), seed, device,
                                                 exclude_shared=by_block)
            with preserved_rng(device):
                calibrated = calib.prior_temperature(net)
            if calibrated is not None:
                print(f"stage1: prior temperature {calibrated:.4g} fitted on {len(calib.rows)} validation queries")
        torch_save({"model": net.state_dict(), "stage": stage, "model_config": config["model"],
                    "dataset": dataset_name, "benchmark": benchmark, "orientation": orientation,
                    "aerial": aerial_array, "prior_temperature": calibrated}, final)
        # A finished job's checkpoint is retired: a rerun (a changed input, -R, --forcerun) trains anew.
        (ckpt_dir / "last.pt").unlink(missing_ok=True)
        if ckpt_dir.is_dir() and not any(ckpt_dir.iterdir()):
            ckpt_dir.rmdir()
    dist_utils.barrier()
    return final
