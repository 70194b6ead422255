"""The model outputs the figures draw: stage-1 candidates and C-BEV scores of a few test queries,
pose volumes of matching pairs, and the intermediate maps of the panorama -> BEV projection.

Everything follows `cbev.eval.evaluate` (the same test set, headings, candidates, reranking and
pose read-out), restricted to the queries a figure shows.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cbev.config import pose_temperature, prior_temperature
from cbev.data.dataset import PreparedData, roll_heading, to_tensor
from cbev.eval.evaluate import Setting, evaluation_set
from cbev.eval.metrics import rerank_scores
from cbev.eval.retrieval import retrieve
from cbev.models.bev_projection import polar_attention
from cbev.models.matching import score_volume, score_volume_candidates
from cbev.models.pose import Pose, expected_pose, pose_probability_map
from cbev.inference import bev_maps, embed, load_model


@dataclass(frozen=True)
class TestQueries:
    """The test set of one benchmark: query rows, the test reference rows, each query's positive
    (a row of the prepared references) and its heading (degrees; 0 with known orientation)."""

    rows: np.ndarray
    refs: np.ndarray
    positives: np.ndarray
    headings: np.ndarray

    @classmethod
    def of(cls, data: PreparedData, benchmark: str, orientation: str, seed: int) -> "TestQueries":
        rows, refs, local, headings = evaluation_set(data, Setting(dataset="", split=benchmark, benchmark=benchmark,
                                                              orientation=orientation), seed)
        if len(rows) == 0:
            raise ValueError(f"benchmark {benchmark!r} has no test queries")
        return cls(rows, refs, refs[local], headings)

    def sample(self, n: int, seed: int) -> np.ndarray:
        """Positions (into `rows`) of n seeded random test queries (all of them, in order, when fewer)."""
        if n >= len(self.rows):
            return np.arange(len(self.rows))
        return np.random.default_rng(seed).choice(len(self.rows), size=n, replace=False)


@dataclass(frozen=True)
class Reranking:
    """Stage-1 candidates of some queries and their C-BEV reranking (rows of the prepared data)."""

    rows: np.ndarray          # (n,) query rows
    headings: np.ndarray      # (n,) degrees
    positives: np.ndarray     # (n,) reference row of each query's positive
    candidates: np.ndarray    # (n, k) reference rows in stage-1 order
    stage1_ranks: np.ndarray  # (n,) rank of the positive in stage 1 (0 = top-1)
    final: np.ndarray         # (n, k) C-BEV scores (BEV score + stage-1 log prior) of the candidates

    @property
    def cbev_top1(self) -> np.ndarray:
        """Position in the stage-1 list of each query's top-1 after reranking."""
        return self.final.argmax(axis=1)


def _device(config: dict) -> torch.device:
    from cbev.device import resolve_device

    return resolve_device(config["device"])


def rerank_examples(data: PreparedData, stage1: str | Path, stage2: str | Path, benchmark: str,
                    orientation: str, config: dict, n: int, pool: int = 64) -> Reranking:
    """n test queries with their stage-1 candidates and C-BEV scores.

    The queries are drawn (seeded) from a random pool of `pool` test queries, those whose positive is
    among the stage-1 top 5 first (so that the figure can show it), then the others, in pool order.
    k = eval.k candidates are reranked, as in the evaluation.
    """
    device = _device(config)
    seed = int(config["seed"])
    test = TestQueries.of(data, benchmark, orientation, seed)
    local = np.full(len(data.references), -1, dtype=np.int64)
    local[test.refs] = np.arange(len(test.refs))
    picked = test.sample(max(n, pool), seed)
    k = min(int(config["eval"]["k"]), len(test.refs))

    model1 = load_model(stage1, device)
    q_emb = embed(model1, data.arrays["pano"], test.rows[picked], device, headings=test.headings[picked])
    r_emb = embed(model1, data.arrays["aerial_stage1"], test.refs, device)
    del model1
    cand, prior, ranks = retrieve(q_emb, r_emb, local[test.positives[picked]], k, progress=False)
    in_top5 = ranks.numpy() < min(5, k)
    order = np.concatenate([np.flatnonzero(in_top5), np.flatnonzero(~in_top5)])[:n]
    cand, prior, ranks, picked = cand[order], prior[order], ranks[order], picked[order]

    model2 = load_model(stage2, device)
    with torch.no_grad():
        uniq, inverse = torch.unique(cand, return_inverse=True)
        f_aerial, _ = bev_maps(model2, data.arrays["aerial_stage2"], test.refs[uniq.numpy()], device)
        f_bev, mask = bev_maps(model2, data.arrays["pano"], test.rows[picked], device,
                               headings=test.headings[picked])
        bev = torch.empty(len(picked), k, dtype=torch.float64)
        for i in range(len(picked)):  # one query at a time: k candidate maps can be large
            vol = score_volume_candidates(f_aerial[inverse[i]][None], f_bev[i:i + 1], mask,
                                          model2.n_theta, model2.n_t) / model2.temperature
            bev[i] = torch.logsumexp(vol.flatten(2), dim=2)[0]
    final = rerank_scores(prior, bev, True, prior_temperature=prior_temperature(config, stage1))
    return Reranking(rows=test.rows[picked], headings=test.headings[picked], positives=test.positives[picked],
                     candidates=test.refs[cand.numpy()], stage1_ranks=ranks.numpy(), final=final.numpy())


@dataclass(frozen=True)
class PoseExamples:
    """Pose distributions of matching pairs (query, positive) on the stage-2 aerial array."""

    rows: np.ndarray          # (n,) query rows
    positives: np.ndarray     # (n,) reference rows
    headings: np.ndarray      # (n,) true headings, degrees clockwise from north
    probability: np.ndarray   # (n, n_t, n_t) probability of each translation (summed over rotations)
    pose: Pose                # expected pose, in aerial-map cells and degrees
    hypothesis_px: np.ndarray  # (n_t,) pixel coordinate (rows and columns alike) of each translation
    stride: float             # aerial pixels per map cell
    n_theta: int


def pose_examples(data: PreparedData, stage2: str | Path, benchmark: str, orientation: str, config: dict,
                  n: int) -> PoseExamples:
    """n seeded random test pairs with their pose probability maps and expected poses."""
    from cbev.models.pose import hypothesis_cells

    device = _device(config)
    seed = int(config["seed"])
    test = TestQueries.of(data, benchmark, orientation, seed)
    picked = np.sort(test.sample(n, seed))
    model = load_model(stage2, device)
    f_aerial, _ = bev_maps(model, data.arrays["aerial_stage2"], test.positives[picked], device)
    f_bev, mask = bev_maps(model, data.arrays["pano"], test.rows[picked], device, headings=test.headings[picked])
    with torch.no_grad():
        vol = score_volume(f_aerial, f_bev, mask.expand(len(picked), -1, -1, -1), model.n_theta,
                           model.n_t) / pose_temperature(config)
    l_A = f_aerial.shape[-1]
    stride = data.arrays["aerial_stage2"].shape[1] / l_A
    # Cell i of a stride-s map covers pixels [s i, s (i + 1)): its centre is at s (i + 0.5).
    cells = hypothesis_cells(l_A, model.l_B, model.n_t, dtype=torch.float64).numpy()
    return PoseExamples(rows=test.rows[picked], positives=test.positives[picked], headings=test.headings[picked],
                        probability=pose_probability_map(vol).double().numpy(),
                        pose=expected_pose(vol.double(), l_A, model.l_B), hypothesis_px=(cells + 0.5) * stride,
                        stride=stride, n_theta=model.n_theta)


@dataclass(frozen=True)
class BEVStages:
    """The panorama -> BEV projection of one panorama, step by step (batch dim dropped)."""

    f_p: torch.Tensor         # (c, h, w) panorama features after the feature head
    depth: torch.Tensor       # (d, h, w) attention weights of each depth bin over each column
    polar: torch.Tensor       # (c, d, w) polar BEV F_B^polar: depth bins x azimuths
    f_bev: torch.Tensor       # (c, l_B, l_B) cartesian BEV F_B (before the global normalisation)
    mask: torch.Tensor        # (l_B, l_B) valid cells


@torch.no_grad()
def bev_stages(model: torch.nn.Module, pano: np.ndarray, heading: float = 0.0) -> BEVStages:
    """Run a stage-2 model's panorama branch on one uint8 panorama (H, W, 3), keeping the polar map.

    The same operations as `BEVProjection.forward` (feature head, depth logits, column attention,
    polar -> cartesian), exposed one by one.
    """
    device = next(model.parameters()).device
    x = to_tensor(roll_heading(pano, heading) if heading else np.asarray(pano))[None].to(device)
    f = model.pano_encoder(x)
    proj = model.bev
    f_p, logits = proj.feature_head(f), proj.depth_head(f)
    polar = polar_attention(f_p, logits)
    f_bev, mask = proj.to_cartesian(polar)
    return BEVStages(f_p=f_p[0].float().cpu(), depth=torch.softmax(logits, dim=2)[0].float().cpu(),
                     polar=polar[0].float().cpu(), f_bev=f_bev[0].float().cpu(), mask=mask[0, 0].float().cpu())


def open_model(path: str | Path, config: dict) -> torch.nn.Module:
    """A trained model in eval mode on the configured device."""
    return load_model(path, _device(config))
