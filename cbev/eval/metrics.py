"""Retrieval and pose metrics (the protocol of the README's Method section) and the two-stage reranking of
stage-1 candidates.

Conventions: a query's rank is the number of references strictly more similar than its positive, so R@k
hits when rank < k. Recall and hit rate are percentages. Pose errors are computed on matching pairs only.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import torch

from cbev.errors import ConfigError

ONE_PERCENT_CONVENTIONS = ("sample4geo", "vigor")


def _numpy(x, dtype=None) -> np.ndarray:
    array = x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)
    return array.astype(dtype, copy=False) if dtype is not None else array


def _int_array(x, name: str, ndim: int) -> np.ndarray:
    array = _numpy(x)
    if array.ndim != ndim or not (np.issubdtype(array.dtype, np.integer) or array.size == 0):
        raise ValueError(f"{name} must be a {ndim}-D integer array, got shape {array.shape}, dtype {array.dtype}")
    return array.astype(np.int64, copy=False)


def recall_at_k(ranks, ks: Iterable[int]) -> dict[int, float]:
    """Percentage of queries whose positive is among the top k (rank < k), for each k in `ks`."""
    ranks = _int_array(ranks, "ranks", 1)
    if ranks.size == 0:
        raise ValueError("recall needs at least one query")
    if (ranks < 0).any():
        raise ValueError("ranks must be >= 0")
    out = {}
    for k in ks:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"recall cut-offs must be positive integers, got {k!r}")
        out[int(k)] = 100.0 * float(np.count_nonzero(ranks < k)) / ranks.size
    return out


def one_percent_k(n_refs: int, convention: str = "sample4geo") -> int:
    """The k of R@1%: 'sample4geo' floor(R / 100) (at least 1); 'vigor' (official code) int(0.01 R) + 1."""
    if isinstance(n_refs, bool) or not isinstance(n_refs, (int, np.integer)) or n_refs < 1:
        raise ValueError(f"the number of references must be a positive integer, got {n_refs!r}")
    if convention == "sample4geo":
        return max(1, int(n_refs) // 100)
    if convention == "vigor":
        return int(0.01 * int(n_refs)) + 1  # the float product, exactly as the official code computes it
    raise ConfigError(f"unknown R@1% convention {convention!r}; expected one of {ONE_PERCENT_CONVENTIONS}",
                      key="one_percent")


def _semi_matrix(semi_positives, n_queries: int) -> np.ndarray:
    """Semi-positives as a (Q, S) int64 matrix padded with -1."""
    if torch.is_tensor(semi_positives) or isinstance(semi_positives, np.ndarray):
        matrix = _int_array(semi_positives, "semi_positives", 2)
        if matrix.shape[0] != n_queries:
            raise ValueError(f"semi_positives has {matrix.shape[0]} rows for {n_queries} queries")
        return matrix
    if not isinstance(semi_positives, Sequence) or len(semi_positives) != n_queries:
        raise ValueError(f"semi_positives must be a padded matrix or a sequence of {n_queries} index lists")
    rows = []
    for i, item in enumerate(semi_positives):
        # The dataset index stores them as space-separated row indices ('' when none).
        values = item.split() if isinstance(item, str) else _numpy(item).ravel()
        try:
            rows.append(np.asarray([int(v) for v in values], dtype=np.int64))
        except (TypeError, ValueError):
            raise ValueError(f"semi_positives[{i}] is not a list of integer indices: {item!r}") from None
    width = max((len(r) for r in rows), default=0)
    matrix = np.full((n_queries, width), -1, dtype=np.int64)
    for i, r in enumerate(rows):
        matrix[i, :len(r)] = r
    return matrix


def hit_rate(indices_top1, positives, semi_positives) -> float:
    """VIGOR hit rate: percentage of queries whose top-1 reference is the positive or a semi-positive.

    indices_top1: (Q,) or (Q, k) (column 0 is used). semi_positives: a (Q, S) matrix padded with -1, or a
    sequence of Q index lists (or space-separated strings, as in the dataset index).
    """
    top1 = _numpy(indices_top1)
    top1 = _int_array(top1[:, 0] if top1.ndim == 2 else top1, "indices_top1", 1)
    positives = _int_array(positives, "positives", 1)
    if top1.shape != positives.shape or top1.size == 0:
        raise ValueError(f"indices_top1 and positives must hold the same positive number of queries, "
                         f"got {top1.shape[0]} and {positives.shape[0]}")
    semi = _semi_matrix(semi_positives, top1.size)
    hits = (top1 == positives) | ((semi == top1[:, None]) & (semi >= 0)).any(axis=1)
    return 100.0 * float(np.count_nonzero(hits)) / top1.size


def angle_errors(pred_deg, true_deg) -> np.ndarray:
    """Absolute angular difference in degrees, in [0, 180]: min(|d|, 360 - |d|) with d wrapped to [0, 360)."""
    d = np.mod(_numpy(pred_deg, np.float64) - _numpy(true_deg, np.float64), 360.0)
    return np.minimum(d, 360.0 - d)


def rerank_scores(prior_scores: torch.Tensor, bev_scores: torch.Tensor, use_prior: bool = True, *,
                  prior_temperature: float) -> torch.Tensor:
    """Final scores of the k candidates of each query (Q, k): log posterior up to a per-query constant.

    Bayes over the candidates: log p(ref | query) = log prior + log likelihood + const, with
    log prior = log_softmax(stage-1 similarity / prior_temperature) over the k candidates and
    log likelihood = the BEV retrieval score s (already a logit: logsumexp of S / temperature).
    Without the prior, the BEV term alone.
    """
    prior_scores, bev_scores = torch.as_tensor(prior_scores), torch.as_tensor(bev_scores)
    if prior_scores.ndim != 2 or prior_scores.shape != bev_scores.shape:
        raise ValueError(f"prior and BEV scores must both be (Q, k), got {tuple(prior_scores.shape)} and "
                         f"{tuple(bev_scores.shape)}")
    if prior_temperature <= 0:
        raise ValueError("the prior's temperature must be positive")
    final = bev_scores.double()
    if use_prior:
        final = final + torch.log_softmax(prior_scores.double() / prior_temperature, dim=1)
    return final


def rerank(prior_scores: torch.Tensor, bev_scores: torch.Tensor, use_prior: bool = True, *,
           prior_temperature: float) -> torch.Tensor:
    """Order (Q, k) of candidate positions by decreasing final score; ties keep the stage-1 order."""
    final = rerank_scores(prior_scores, bev_scores, use_prior, prior_temperature=prior_temperature)
    return torch.argsort(final, dim=1, descending=True, stable=True)


def rerank_ranks(candidate_indices: torch.Tensor, final_scores: torch.Tensor, positives,
                 stage1_ranks) -> torch.Tensor:
    """Rank of the positive after reranking: candidates with a strictly higher final score.

    A positive outside the k candidates stays behind all of them: max(stage-1 rank, k).
    """
    candidate_indices = torch.as_tensor(candidate_indices)
    final_scores = torch.as_tensor(final_scores)
    positives = torch.as_tensor(positives).to(torch.int64)
    stage1_ranks = torch.as_tensor(stage1_ranks).to(torch.int64)
    n_queries, k = candidate_indices.shape
    if final_scores.shape != candidate_indices.shape or positives.shape != (n_queries,) \
            or stage1_ranks.shape != (n_queries,):
        raise ValueError("candidate_indices and final_scores must be (Q, k); positives and stage1_ranks (Q,)")
    is_positive = candidate_indices == positives[:, None]
    found = is_positive.any(1)
    where = is_positive.to(torch.int8).argmax(1)  # first match; candidates of a query are distinct
    pos_score = final_scores.gather(1, where[:, None])
    reranked = (final_scores > pos_score).sum(1)
    return torch.where(found, reranked, stage1_ranks.clamp(min=k))
