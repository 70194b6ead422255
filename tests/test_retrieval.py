"""Streamed top-k retrieval against a brute-force full similarity matrix."""
import numpy as np
import pytest
import torch

import cbev.eval
from cbev.eval.retrieval import MIN_QUERY_ROWS, _block_topk, _grouped_topk, choose_chunks, retrieve


def brute_force(queries: torch.Tensor, references: torch.Tensor, positives: torch.Tensor, k: int):
    """Full matrix; order by decreasing score then increasing index; rank = count strictly above the positive."""
    scores = (queries @ references.T).numpy()
    n_refs = scores.shape[1]
    order = np.stack([np.lexsort((np.arange(n_refs), -row)) for row in scores])[:, :k]
    top = np.take_along_axis(scores, order, 1)
    pos_scores = scores[np.arange(len(scores)), positives.numpy()]
    ranks = (scores > pos_scores[:, None]).sum(1)
    return torch.from_numpy(order), torch.from_numpy(top), torch.from_numpy(ranks)


def tied_problem(n_queries=37, n_refs=53, dim=6, seed=0):
    """Small-integer embeddings: every product is exact in float32 and ties are frequent."""
    g = torch.Generator().manual_seed(seed)
    queries = torch.randint(-2, 3, (n_queries, dim), generator=g).float()
    references = torch.randint(-2, 3, (n_refs, dim), generator=g).float()
    references[10] = references[3]  # duplicated references tie exactly for every query
    references[40] = references[3]
    positives = torch.randint(0, n_refs, (n_queries,), generator=g)
    positives[:5] = 40  # a positive tied with lower-index duplicates
    return queries, references, positives


def assert_same(result, expected):
    for got, want in zip(result, expected):
        assert got.dtype == want.dtype and torch.equal(got, want)


def test_reexported_from_package():
    assert cbev.eval.retrieve is retrieve


@pytest.mark.parametrize("k", [1, 5, 12, 53])
@pytest.mark.parametrize("chunks", [(None, None), (7, None), (37, 53), (100, None), (5, 8), (1, 1), (6, 53)])
def test_matches_brute_force_with_ties(k, chunks):
    queries, references, positives = tied_problem()
    chunk_size, ref_chunk_size = chunks  # 7 and 8 divide neither 37 nor 53
    result = retrieve(queries, references, positives, k, chunk_size=chunk_size, ref_chunk_size=ref_chunk_size,
                      progress=False)
    assert_same(result, brute_force(queries, references, positives, k))
    indices, scores, ranks = result
    assert indices.shape == scores.shape == (37, k) and ranks.shape == (37,)
    assert indices.dtype == ranks.dtype == torch.int64


def test_tied_positive_counts_only_strictly_better():
    queries, references, positives = tied_problem()
    indices, _, ranks = retrieve(queries, references, positives, 53, progress=False)
    scores = queries[:5] @ references.T
    assert torch.equal(ranks[:5], (scores > scores[:, 40:41]).sum(1))
    # References 3, 10 and 40 are identical: they are listed in index order, and the two lower duplicates
    # listed before positive 40 do not count against it.
    for row, rank in zip(indices[:5], ranks[:5]):
        where = [int(torch.nonzero(row == j)) for j in (3, 10, 40)]
        assert where[0] < where[1] < where[2] and rank <= where[2] - 2


def test_all_references_equal():
    queries = torch.ones(9, 4)
    references = torch.ones(11, 4) / 2
    indices, scores, ranks = retrieve(queries, references, torch.arange(9), 4, chunk_size=4, progress=False)
    assert torch.equal(indices, torch.arange(4).expand(9, 4))
    assert torch.equal(scores, torch.full((9, 4), 2.0))
    assert torch.equal(ranks, torch.zeros(9, dtype=torch.int64))


def test_random_unit_vectors_float64():
    g = torch.Generator().manual_seed(1)
    queries = torch.nn.functional.normalize(torch.randn(70, 16, generator=g, dtype=torch.float64), dim=1)
    references = torch.nn.functional.normalize(torch.randn(301, 16, generator=g, dtype=torch.float64), dim=1)
    positives = torch.randint(0, 301, (70,), generator=g)
    want = brute_force(queries, references, positives, 20)
    for kwargs in ({}, {"chunk_size": 9}, {"chunk_size": 9, "ref_chunk_size": 41}):
        indices, scores, ranks = retrieve(queries, references, positives, 20, progress=False, **kwargs)
        assert torch.equal(indices, want[0])
        torch.testing.assert_close(scores, want[1])
        assert torch.equal(ranks, want[2])


def test_budget_splits_references():
    queries, references, positives = tied_problem(n_queries=70)
    budget = 2000  # below MIN_QUERY_ROWS rows of all 53 references: forces reference blocks
    rows, cols = choose_chunks(70, 53, 4, budget)
    assert rows == MIN_QUERY_ROWS and cols < 53
    result = retrieve(queries, references, positives, 6, memory_budget=budget, progress=False)
    assert_same(result, brute_force(queries, references, positives, 6))


def test_choose_chunks_respects_budget():
    rows, cols = choose_chunks(52605, 90618, 4, 256 * 2**20)
    assert cols == 90618 and rows * cols * 4 <= 256 * 2**20
    assert choose_chunks(10, 90618, 4, 256 * 2**20) == (10, 90618)


@pytest.mark.parametrize("max_rank", [1, 4, 12, 60])
@pytest.mark.parametrize("chunks", [(None, None), (5, 8)])
def test_max_rank_clamps(max_rank, chunks):
    queries, references, positives = tied_problem()
    want_indices, want_scores, want_ranks = brute_force(queries, references, positives, 12)
    indices, scores, ranks = retrieve(queries, references, positives, 12, max_rank=max_rank,
                                      chunk_size=chunks[0], ref_chunk_size=chunks[1], progress=False)
    assert torch.equal(indices, want_indices) and torch.equal(scores, want_scores)
    assert torch.equal(ranks, want_ranks.clamp(max=max_rank))


def test_no_queries():
    indices, scores, ranks = retrieve(torch.zeros(0, 3), torch.eye(3), torch.zeros(0, dtype=torch.int64), 2)
    assert indices.shape == (0, 2) and scores.shape == (0, 2) and ranks.shape == (0,)


@pytest.mark.parametrize("k", [0, 54, -1, 2.0])
def test_bad_k(k):
    queries, references, positives = tied_problem()
    with pytest.raises(ValueError, match="k must be"):
        retrieve(queries, references, positives, k)


@pytest.mark.parametrize("bad", [-1, 53])
def test_positive_out_of_range(bad):
    queries, references, positives = tied_problem()
    positives[7] = bad
    with pytest.raises(ValueError, match=r"positives\[7\]"):
        retrieve(queries, references, positives, 3)


def test_bad_inputs():
    queries, references, positives = tied_problem()
    with pytest.raises(ValueError, match="shape"):
        retrieve(queries, references, positives[:-1], 3)
    with pytest.raises(ValueError, match="integer"):
        retrieve(queries, references, positives.float(), 3)
    with pytest.raises(ValueError, match="embedding sizes"):
        retrieve(queries, references[:, :5], positives, 3)
    with pytest.raises(ValueError, match="dtype"):
        retrieve(queries, references.double(), positives, 3)
    with pytest.raises(ValueError, match="chunk_size"):
        retrieve(queries, references, positives, 3, chunk_size=0)
    queries[2, 1] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        retrieve(queries, references, positives, 3)


@pytest.mark.parametrize("group", [None, 2, 3, 5, 8, 17, 60])
@pytest.mark.parametrize("k", [1, 3, 6])
def test_block_topk_any_group_size(group, k):
    # Widths with and without a remainder of one-column groups; integer scores with many ties.
    g = torch.Generator().manual_seed(k)
    for width in (53, 48, 61):
        scores = torch.randint(-4, 5, (29, width), generator=g).float()
        scores[3] = 1.0  # a row that is one big tie
        values, indices = _block_topk(scores, k, fallback_rows=4, group=group)
        order = np.stack([np.lexsort((np.arange(width), -row)) for row in scores.numpy()])[:, :k]
        assert torch.equal(indices, torch.from_numpy(order))
        assert torch.equal(values, scores.gather(1, indices))


def test_grouped_topk_values_exact():
    g = torch.Generator().manual_seed(9)
    scores = torch.randn(40, 1003, generator=g)
    for group in (2, 7, 9):
        values, indices = _grouped_topk(scores, 11, group)
        want_values, want_indices = torch.topk(scores, 11, dim=1)
        assert torch.equal(values, want_values) and torch.equal(indices, want_indices)


def test_grouped_topk_one_column_groups():
    # Width 61 in groups of 8: columns 56..60 are groups of one, whose padding must never be picked.
    scores = torch.zeros(2, 61)
    scores[:, 0] = 10.0
    scores[:, 56:] = torch.tensor([9.0, 8.0, 7.0, 6.0, 5.0])
    values, indices = _grouped_topk(scores, 4, 8)
    assert indices.tolist() == [[0, 56, 57, 58]] * 2
    assert values.tolist() == [[10.0, 9.0, 8.0, 7.0]] * 2


def test_device_and_progress_flags_do_not_change_results(capsys):
    queries, references, positives = tied_problem()
    want = brute_force(queries, references, positives, 4)
    assert_same(retrieve(queries, references, positives, 4, device="cpu", progress=True, chunk_size=10), want)
    assert "37/37" in capsys.readouterr().err  # the bar counts queries
