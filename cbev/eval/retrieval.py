"""Stage-1 retrieval: exact top-k and rank of the positive, streamed so the query x reference matrix never exists whole.

Similarity is the inner product (cosine for L2-normalised embeddings, which the caller provides).
The order of the top-k is decreasing score, ties broken by the lower reference index, so results are
deterministic whatever the chunking. The rank of the positive is the number of references strictly more
similar than it (the README's protocol), so a query whose positive ties with others is not penalised.

Cost per query chunk: one GEMM (chunk x D by D x R), a top-k along the references (a max over column groups,
then torch.topk over the group maxima and the best groups' columns) and one in-place comparison-and-sum for
the rank; the GEMM dominates for embedding sizes in the hundreds or more
(benchmarks/bench_retrieval.py measures the ratio).
"""
from __future__ import annotations

import math
import sys

import numpy as np
import torch
from tqdm import tqdm

DEFAULT_MEMORY_BUDGET = 256 * 2**20  # bytes of working memory for one block of scores
MIN_QUERY_ROWS = 32  # fewer rows per GEMM than this wastes the matrix-multiply kernels
_FLOAT32_EXACT = 2**24  # counts up to this are exact when summed in float32


def _ordered(values: torch.Tensor, indices: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Sort (value, index) pairs row-wise by decreasing value, then increasing index; keep the first k."""
    by_index = torch.argsort(indices, dim=1, stable=True)
    values, indices = values.gather(1, by_index), indices.gather(1, by_index)
    by_value = torch.argsort(values, dim=1, descending=True, stable=True)[:, :k]
    return values.gather(1, by_value), indices.gather(1, by_value)


def _group_size(width: int, k: int) -> int:
    """Columns per group for the grouped top-k (measured fastest near sqrt(width / k) / 2 for k ~ 100)."""
    return int(min(64, max(2, round(0.5 * math.sqrt(width / k)))))


def _grouped_topk(scores: torch.Tensor, k: int, group: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The k largest values of each row (exact) with their columns, by way of group maxima.

    Columns are split into groups (group g holds columns g, g + m, g + 2m, ... for m = width // group; the
    width % group last columns are groups of one). The k largest values all lie in the k groups with the
    largest maxima: an element outside them is beaten by those k maxima. So a top-k over the m group maxima
    and one over the k * group candidates replace a top-k over the whole row, which costs several times
    more (torch.topk is far slower per element than the max reduction). Values are exact; where values tie
    at the k-th place the columns may be any of the tied ones, which the caller resolves.
    """
    n, width = scores.shape
    m = width // group
    main = m * group
    maxima = scores[:, :main].unflatten(1, (group, m)).amax(1)
    if main < width:
        maxima = torch.cat([maxima, scores[:, main:]], 1)
    _, groups = torch.topk(maxima, k, dim=1, sorted=False)
    offsets = torch.arange(group, device=scores.device)
    cols = groups[:, :, None] + m * offsets  # (n, k, group)
    # A one-column group (g >= m is column main + g - m) fills its other slots with -1, scored -inf.
    single = torch.where(offsets == 0, main + groups[:, :, None] - m, -1)
    cols = torch.where((groups >= m)[:, :, None], single, cols).flatten(1)
    candidates = scores.gather(1, cols.clamp(min=0)).masked_fill_(cols < 0, float("-inf"))
    values, where = torch.topk(candidates, k, dim=1, sorted=True)
    return values, cols.gather(1, where)


def _block_topk(scores: torch.Tensor, k: int, fallback_rows: int,
                group: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Deterministic top-k of each row of `scores` (ties: lower column first)."""
    n_cols = scores.shape[1]
    if k >= n_cols:
        cols = torch.arange(n_cols, device=scores.device).expand_as(scores)
        return _ordered(scores, cols, n_cols)
    # One extra element tells whether the k-th value also occurs outside the top-k: only then is the
    # chosen set not unique (torch.topk breaks ties arbitrarily), and those rows take the exact path.
    group = _group_size(n_cols, k + 1) if group is None else group
    if group >= 2 and n_cols // group >= k + 1:
        values, indices = _grouped_topk(scores, k + 1, group)
    else:
        values, indices = torch.topk(scores, k + 1, dim=1, largest=True, sorted=True)
    ambiguous = torch.nonzero(values[:, k] == values[:, k - 1]).squeeze(1)
    values, indices = _ordered(values[:, :k], indices[:, :k], k)
    for start in range(0, ambiguous.numel(), fallback_rows):
        rows = ambiguous[start:start + fallback_rows]
        # A stable descending sort keeps equal scores in column order.
        exact_values, exact_indices = torch.sort(scores[rows], dim=1, descending=True, stable=True)
        values[rows] = exact_values[:, :k]
        indices[rows] = exact_indices[:, :k]
    return values, indices


def _count_greater_inplace(scores: torch.Tensor, threshold: torch.Tensor) -> torch.Tensor:
    """Number of entries per row strictly above `threshold` (one per row); overwrites `scores`."""
    # An in-place comparison summed as floats is several times faster on CPU than counting a bool mask;
    # float32 sums of 0/1 are exact below 2**24, which the block width never exceeds.
    acc = scores.dtype if scores.dtype in (torch.float32, torch.float64) else torch.float32
    return scores.gt_(threshold[:, None]).sum(1, dtype=acc).to(torch.int64)


def _as_index_tensor(positives, n_queries: int, n_refs: int) -> torch.Tensor:
    positives = torch.as_tensor(np.asarray(positives) if not torch.is_tensor(positives) else positives)
    if positives.dtype.is_floating_point or positives.dtype == torch.bool or positives.dtype.is_complex:
        raise ValueError(f"positives must be integer indices, got dtype {positives.dtype}")
    if positives.shape != (n_queries,):
        raise ValueError(f"positives must have shape ({n_queries},), got {tuple(positives.shape)}")
    positives = positives.to(torch.int64).cpu()
    if n_queries and (positives.min() < 0 or positives.max() >= n_refs):
        bad = int(torch.nonzero((positives < 0) | (positives >= n_refs))[0, 0])
        raise ValueError(f"positives[{bad}] = {int(positives[bad])} is not a reference index in [0, {n_refs})")
    return positives


def choose_chunks(n_queries: int, n_refs: int, element_size: int,
                  memory_budget: int = DEFAULT_MEMORY_BUDGET) -> tuple[int, int]:
    """Query rows and reference columns per block so that one block's working memory fits `memory_budget`."""
    per_score = element_size + 2  # the score itself, plus headroom for top-k and the tie fallback
    rows = min(max(n_queries, 1), max(MIN_QUERY_ROWS, memory_budget // max(1, per_score * n_refs)))
    cols = min(n_refs, max(1, memory_budget // (per_score * rows)))
    return rows, cols


def retrieve(queries: torch.Tensor, references: torch.Tensor, positives, k: int, *,
             chunk_size: int | None = None, ref_chunk_size: int | None = None, max_rank: int | None = None,
             device: str | torch.device | None = None, memory_budget: int = DEFAULT_MEMORY_BUDGET,
             progress: bool | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Top-k references of every query by inner product, and the rank of each query's positive.

    queries (Q, D) and references (R, D): floating tensors of one dtype. positives (Q,): index of each
    query's positive reference. Returns, on the CPU, indices (Q, k) int64 and scores (Q, k) sorted by
    decreasing score (ties: lower index first), and ranks (Q,) int64 = number of references strictly more
    similar than the positive, clamped to `max_rank` when given.

    chunk_size / ref_chunk_size: query rows / reference columns per block; chosen from `memory_budget`
    (bytes for one block of scores) when None. References are split only when even MIN_QUERY_ROWS rows
    of all references exceed the budget. In that case the positive's score is its own dot product
    (the same value is put into its column so it never outranks itself); otherwise it is read from the GEMM.
    With max_rank <= k, ranks come from the top-k alone and the counting pass is skipped.
    device: where the products run (default: the queries' device). progress: tqdm bar over the queries;
    None shows it only when stderr is a terminal.
    """
    if not (torch.is_tensor(queries) and torch.is_tensor(references)):
        raise ValueError("queries and references must be torch tensors")
    if queries.ndim != 2 or references.ndim != 2:
        raise ValueError(f"queries and references must be 2-D, got shapes {tuple(queries.shape)} and "
                         f"{tuple(references.shape)}")
    if queries.shape[1] != references.shape[1]:
        raise ValueError(f"embedding sizes differ: queries {queries.shape[1]}, references {references.shape[1]}")
    if not queries.dtype.is_floating_point or queries.dtype != references.dtype:
        raise ValueError(f"queries and references must share one floating dtype, got {queries.dtype} and "
                         f"{references.dtype}")
    n_queries, n_refs = queries.shape[0], references.shape[0]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= n_refs:
        raise ValueError(f"k must be an integer in [1, {n_refs}] (the number of references), got {k!r}")
    k = int(k)
    if max_rank is not None and (isinstance(max_rank, bool) or not isinstance(max_rank, (int, np.integer))
                                 or max_rank < 1):
        raise ValueError(f"max_rank must be a positive integer or None, got {max_rank!r}")
    for name, value in (("chunk_size", chunk_size), ("ref_chunk_size", ref_chunk_size)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise ValueError(f"{name} must be a positive integer or None, got {value!r}")
    positives = _as_index_tensor(positives, n_queries, n_refs)
    if not all(torch.isfinite(torch.stack(torch.aminmax(x))).all() for x in (queries, references) if x.numel()):
        raise ValueError("queries and references must be finite (NaN or inf found)")

    device = torch.device(device) if device is not None else queries.device
    rows, cols = choose_chunks(n_queries, n_refs, queries.element_size(), memory_budget)
    rows = int(chunk_size) if chunk_size is not None else rows
    if ref_chunk_size is not None:
        cols = int(ref_chunk_size)
    elif chunk_size is not None:
        cols = min(n_refs, max(1, memory_budget // ((queries.element_size() + 2) * rows)))
    rows = min(rows, max(n_queries, 1))
    cols = min(cols, n_refs, _FLOAT32_EXACT)
    fallback_rows = max(1, memory_budget // (16 * cols))  # sort of whole rows: value + int64 index each

    refs = references.to(device)
    out_indices = torch.empty((n_queries, k), dtype=torch.int64)
    out_scores = torch.empty((n_queries, k), dtype=queries.dtype)
    out_ranks = torch.empty(n_queries, dtype=torch.int64)
    # One flat buffer reused by every block (a fresh 256 MB tensor per block costs page faults each time).
    block = torch.empty(rows * cols, dtype=queries.dtype, device=device)
    count_from_topk = max_rank is not None and max_rank <= k
    show = sys.stderr.isatty() if progress is None else progress

    with tqdm(total=n_queries, unit="query", desc="retrieve", disable=not show) as bar:
        for q0 in range(0, n_queries, rows):
            q = queries[q0:q0 + rows].to(device)
            pos = positives[q0:q0 + rows].to(device)
            n = q.shape[0]
            if cols == n_refs:
                scores = torch.mm(q, refs.T, out=block[:n * cols].view(n, cols))
                pos_score = scores.gather(1, pos[:, None]).squeeze(1)
                top_scores, top_indices = _block_topk(scores, k, fallback_rows)
                ranks = None if count_from_topk else _count_greater_inplace(scores, pos_score)
            else:
                pos_score = (q * refs[pos]).sum(1)
                top_scores = top_indices = None
                ranks = None if count_from_topk else torch.zeros(n, dtype=torch.int64, device=device)
                for r0 in range(0, n_refs, cols):
                    width = min(cols, n_refs - r0)
                    scores = torch.mm(q, refs[r0:r0 + width].T, out=block[:n * width].view(n, width))
                    inside = torch.nonzero((pos >= r0) & (pos < r0 + width)).squeeze(1)
                    scores[inside, pos[inside] - r0] = pos_score[inside]
                    values, indices = _block_topk(scores, min(k, width), fallback_rows)
                    indices += r0
                    if top_scores is None:
                        top_scores, top_indices = values, indices
                    else:  # merge: the global top-k lies in the union of the blocks' top-k
                        top_scores, top_indices = _ordered(torch.cat([top_scores, values], 1),
                                                           torch.cat([top_indices, indices], 1), k)
                    if ranks is not None:
                        ranks += _count_greater_inplace(scores, pos_score)
            if count_from_topk:
                # If the positive scores at least the k-th value, everything above it is in the top-k;
                # otherwise all k listed references beat it, so its rank is >= k >= max_rank.
                above = (top_scores > pos_score[:, None]).sum(1)
                ranks = torch.where(pos_score >= top_scores[:, -1], above, torch.full_like(above, max_rank))
            if max_rank is not None:
                ranks = ranks.clamp_(max=max_rank)
            out_indices[q0:q0 + n] = top_indices.cpu()
            out_scores[q0:q0 + n] = top_scores.cpu()
            out_ranks[q0:q0 + n] = ranks.cpu()
            bar.update(n)
    return out_indices, out_scores, out_ranks
