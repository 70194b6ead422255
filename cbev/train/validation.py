"""Per-epoch validation on the held-out split of the training queries (`split_<benchmark>` == 'val').

`prepare` carves the validation queries off the training queries by whole spatial blocks, so their
places are unseen in training; their positives are training-area aerials (the `train_<benchmark>`
references). Each epoch's log.csv row gets:

- stage 1, `val_r1`: R@1 (%) of every validation query against every training-area aerial of the
  benchmark, by cosine of the stage-1 embeddings, and `val_median_rank_pct`: the median rank of the
  positive among them in % of their number (a random ranking 50 %), which moves where a weak stage 1's
  R@1 is a query or two;
- stage 2, `val_r1` and `val_median_m`: on a fixed subset of `train.val_queries` validation queries
  (a seeded sample, the same every epoch), R@1 (%) among one fixed candidate set of `train.val_queries`
  training-area aerials (the subset's positives, topped up with a seeded sample of the other
  training-area aerials), by the C-BEV retrieval score alone (no stage-1 prior: training has no stage-1
  model to take one from), and the median position error (m) of the expected pose read off each query's
  score volume with its positive, as the evaluation computes it. The median is NaN where the model
  estimates no position (one translation hypothesis: CVUSA, CVACT) or the aerial array has no camera pixels.

Ranks follow the evaluation's rule: a query's rank is the number of candidates strictly more similar
than its positive, R@1 the share of rank 0 (chance is 1 / the number of candidates). Unknown orientation:
each validation panorama gets one fixed seeded heading (`fixed_test_headings`), as the test queries do.
A benchmark without validation queries logs NaN. Nothing is selected on these numbers: training keeps
its last epoch's model.

Held-out blocks (`exclude_shared`): a validation query whose positive aerial is also a training query's
positive or semi-positive is left out. VIGOR's tiles overlap by half and reach across block borders, so
such a query asks for an aerial training has already embedded: on the synthetic cross-area split 128 of
375 queries did, and they gave the validation R@1 (4.7 % against 0.4 % on the others). A benchmark
validated by single panoramas (`prepare.val_by`) shares its aerials on purpose and keeps them all.

Validation consumes no random numbers of the generators training draws from: `preserved_rng` restores
torch's (CPU and CUDA), numpy's global and python's generators afterwards (a DataLoader draws its base
seed from torch's), so a training is the same with and without it.
"""
from __future__ import annotations

import contextlib
import random
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import pandas as pd
import torch

from cbev.data.dataset import ImageDataset, PreparedData, fixed_test_headings
from cbev.data.index import parse_semi
from cbev.models.factory import embed
from cbev.models.matching import score_volume
from cbev.models.pose import expected_pose, position_errors_m

VAL_COLUMNS = {"stage1": ("val_r1", "val_median_rank_pct"), "stage2": ("val_r1", "val_median_m")}
BATCH = 64         # images per stage-2 encoder batch
PAIR_CHUNK = 8     # stage-2 queries scored against all candidates at a time


def not_measured(stage: str) -> dict[str, float]:
    """The validation columns of an epoch without validation (switched off, or no validation queries)."""
    return {name: float("nan") for name in VAL_COLUMNS[stage]}


@contextlib.contextmanager
def preserved_rng(device: torch.device) -> Iterator[None]:
    """Run the body and restore every generator training uses to its state before it."""
    devices = [device.index if device.index is not None else torch.cuda.current_device()] \
        if device.type == "cuda" else []
    numpy_state, python_state = np.random.get_state(), random.getstate()
    try:
        with torch.random.fork_rng(devices=devices):
            yield
    finally:
        np.random.set_state(numpy_state)
        random.setstate(python_state)


@contextlib.contextmanager
def _eval_mode(model: torch.nn.Module) -> Iterator[None]:
    """The body with `model` in eval mode; the model is left in the mode it was in."""
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def positive_ranks(queries: torch.Tensor, references: torch.Tensor, positives: torch.Tensor,
                   chunk: int = 1024) -> torch.Tensor:
    """Number of references strictly more similar (inner product) than each query's positive: (Q,) int64.

    Computed `chunk` queries at a time, so the query x reference matrix never exists whole.
    """
    positives = torch.as_tensor(positives, dtype=torch.int64)
    out = []
    for start in range(0, len(queries), chunk):
        scores = queries[start:start + chunk] @ references.T
        out.append(_ranks(scores, positives[start:start + chunk]))
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.int64)


def _ranks(scores: torch.Tensor, positives: torch.Tensor) -> torch.Tensor:
    positive = scores.gather(1, positives.to(scores.device)[:, None])
    return (scores > positive).sum(1).cpu()


def shared_positive(queries: pd.DataFrame, rows: np.ndarray, train_rows: np.ndarray) -> np.ndarray:
    """(len(rows),) bool: the query's positive is a positive or semi-positive of a training query."""
    seen = [queries["pos"].to_numpy()[train_rows]]
    if "semi" in queries:
        seen += parse_semi(queries["semi"].iloc[train_rows])
    return np.isin(queries["pos"].to_numpy()[rows], np.concatenate(seen))


def recall_at_1(ranks: torch.Tensor) -> float:
    """R@1 in percent: the share of queries whose positive has rank 0."""
    return 100.0 * float((ranks == 0).double().mean()) if len(ranks) else float("nan")


def _batches(array: np.ndarray, rows: np.ndarray, headings: np.ndarray | None) -> Iterator[torch.Tensor]:
    """Normalised images of `rows` in batches of BATCH."""
    images = ImageDataset(array, rows, headings)
    for start in range(0, len(images), BATCH):
        yield torch.stack([images[i] for i in range(start, min(start + BATCH, len(images)))])


@dataclass
class Validator:
    """The fixed validation set of one training job and the metrics of a model on it."""

    stage: str
    data: PreparedData
    aerial_array: str
    device: torch.device
    rows: np.ndarray             # validation queries (rows of queries.csv)
    headings: np.ndarray         # their fixed headings (zeros with known orientation)
    candidates: np.ndarray       # aerials they are ranked against (rows of references.csv)
    positives: np.ndarray        # each query's positive as an index into `candidates`
    pose_columns: tuple[str, str, str] | None  # camera row, column and m_per_px columns, if any
    pose_temperature: float | None = None     # the pose readout's (eval.pose_temperature); None: the model's

    @classmethod
    def build(cls, stage: str, data: PreparedData, benchmark: str, orientation: str, aerial_array: str,
              n_queries: int, seed: int, device: torch.device,
              pose_temperature: float | None = None, exclude_shared: bool = False) -> "Validator":
        rows = data.split_rows(benchmark, "val")
        if exclude_shared:
            rows = rows[~shared_positive(data.queries, rows, data.split_rows(benchmark, "train"))]
        width = data.arrays["pano"].shape[2]
        headings = (fixed_test_headings(len(rows), width, seed) if orientation == "unknown"
                    else np.zeros(len(rows)))
        train_refs = data.reference_rows(benchmark, "train")
        pos = data.queries["pos"].to_numpy()[rows]
        if not np.isin(pos, train_refs).all():
            raise ValueError(f"a validation query's positive is not a training-area aerial of {benchmark!r}")
        if stage == "stage1":
            candidates = train_refs
        else:
            rng = np.random.default_rng(seed)
            pick = np.sort(rng.choice(len(rows), size=min(n_queries, len(rows)), replace=False))
            rows, headings, pos = rows[pick], headings[pick], pos[pick]
            own = np.unique(pos)
            others = np.setdiff1d(train_refs, own)
            extra = rng.choice(others, size=min(max(0, n_queries - len(own)), len(others)), replace=False)
            candidates = np.concatenate([own, np.sort(extra)])
        local = np.full(len(data.references), -1, dtype=np.int64)
        local[candidates] = np.arange(len(candidates))
        suffix = aerial_array.removeprefix("aerial_")
        names = (f"cam_row_{suffix}", f"cam_col_{suffix}", f"m_per_px_{suffix}")
        has_pose = names[0] in data.queries and names[1] in data.queries and names[2] in data.references
        return cls(stage, data, aerial_array, device, rows, headings, candidates, local[pos],
                   names if has_pose else None, pose_temperature)

    @property
    def chance(self) -> float:
        """R@1 (%) of a model that ranks at random."""
        return 100.0 / len(self.candidates) if len(self.candidates) else float("nan")

    @torch.no_grad()
    def __call__(self, model: torch.nn.Module) -> dict[str, float]:
        """The validation columns of `model` (the bare module, not a DDP wrapper), in eval mode; the model
        is left in the mode it was in."""
        if len(self.rows) == 0:
            return not_measured(self.stage)
        with _eval_mode(model):
            return self._stage1(model) if self.stage == "stage1" else self._stage2(model)

    def _encode(self, fn, array: str, rows: np.ndarray, headings: np.ndarray | None) -> list:
        return [fn(x.to(self.device)) for x in _batches(self.data.arrays[array], rows, headings)]

    def _embeddings(self, model: torch.nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
        q = embed(model, self.data.arrays["pano"], self.rows, self.device, headings=self.headings,
                  desc="embed validation queries")
        r = embed(model, self.data.arrays[self.aerial_array], self.candidates, self.device,
                  desc="embed validation aerials")
        return q, r

    def _stage1(self, model: torch.nn.Module) -> dict[str, float]:
        q, r = self._embeddings(model)
        ranks = positive_ranks(q, r, torch.from_numpy(self.positives))
        return {"val_r1": recall_at_1(ranks),
                "val_median_rank_pct": 100.0 * float(ranks.double().median()) / len(self.candidates)}

    @torch.no_grad()
    def prior_temperature(self, model: torch.nn.Module) -> float | None:
        """The stage-1 prior's temperature fitted on the validation queries (cbev.train.calibration); None
        without validation queries."""
        if self.stage != "stage1" or len(self.rows) == 0:
            return None
        from cbev.train.calibration import fit_temperature

        with _eval_mode(model):
            q, r = self._embeddings(model)
        return fit_temperature(q @ r.T, torch.from_numpy(self.positives))

    def _stage2(self, model: torch.nn.Module) -> dict[str, float]:
        f_aerial = torch.cat([f.float() for f in self._encode(model.encode_aerial, self.aerial_array,
                                                               self.candidates, None)])
        encoded = self._encode(model.encode_pano, "pano", self.rows, self.headings)
        f_bev = torch.cat([f.float() for f, _ in encoded])
        mask = encoded[0][1][:1].float()
        positives = torch.from_numpy(self.positives).to(self.device)
        ranks, rows, cols = [], [], []
        for start in range(0, len(f_bev), PAIR_CHUNK):
            fb = f_bev[start:start + PAIR_CHUNK]
            m = mask.expand(len(fb), -1, -1, -1)
            pos = positives[start:start + PAIR_CHUNK]
            ranks.append(_ranks(model.pair_scores(f_aerial, fb, m), pos))
            if self.pose_columns is not None and model.n_t > 1:
                # The pose of each query on its positive, as cbev.eval.evaluate reads it off.
                vol = score_volume(f_aerial[pos], fb, m, model.n_theta, model.n_t) / (
                    self.pose_temperature or model.temperature)
                pose = expected_pose(vol, f_aerial.shape[-1], model.l_B)
                rows.append(pose.row.cpu().numpy())
                cols.append(pose.col.cpu().numpy())
        out = {"val_r1": recall_at_1(torch.cat(ranks)), "val_median_m": float("nan")}
        if rows:
            row_col, col_col, mpp_col = self.pose_columns
            q = self.data.queries.iloc[self.rows]
            stride = self.data.arrays[self.aerial_array].shape[1] / f_aerial.shape[-1]
            mpp = self.data.references[mpp_col].to_numpy()[self.candidates[self.positives]]
            err = position_errors_m(np.concatenate(rows), np.concatenate(cols), stride,
                                    q[row_col].to_numpy(), q[col_col].to_numpy(), mpp)
            out["val_median_m"] = float(np.median(err))
        return out
