"""Recall, R@1%, hit rate, pose errors and reranking: hand-computed values and brute-force references."""
import math

import numpy as np
import pytest
import torch

from cbev.errors import ConfigError
from cbev.eval import retrieve
from cbev.eval.metrics import (angle_errors, hit_rate, one_percent_k, recall_at_k, rerank,
                               rerank_ranks, rerank_scores)
from cbev.models.pose import position_errors_m


def test_recall_hand_values():
    ranks = torch.tensor([0, 1, 5, 99, 100])
    assert recall_at_k(ranks, [1, 2, 5, 6, 100, 101]) == {1: 20.0, 2: 40.0, 5: 40.0, 6: 60.0, 100: 80.0,
                                                          101: 100.0}
    assert recall_at_k(np.array([3]), (3, 4)) == {3: 0.0, 4: 100.0}


def test_recall_matches_top_k_membership():
    g = torch.Generator().manual_seed(3)
    queries = torch.nn.functional.normalize(torch.randn(200, 8, generator=g, dtype=torch.float64), dim=1)
    references = torch.nn.functional.normalize(torch.randn(150, 8, generator=g, dtype=torch.float64), dim=1)
    positives = torch.randint(0, 150, (200,), generator=g)
    indices, _, ranks = retrieve(queries, references, positives, 10, progress=False)
    recall = recall_at_k(ranks, [1, 5, 10])
    for k in (1, 5, 10):  # random unit vectors: no ties, so rank < k iff the positive is listed in the top k
        listed = (indices[:, :k] == positives[:, None]).any(1).double().mean().item() * 100
        assert recall[k] == pytest.approx(listed)


@pytest.mark.parametrize("bad", [[0], [1.5], [True]])
def test_recall_bad_cutoffs(bad):
    with pytest.raises(ValueError):
        recall_at_k([0, 1], bad)


def test_recall_bad_ranks():
    with pytest.raises(ValueError):
        recall_at_k([], [1])
    with pytest.raises(ValueError):
        recall_at_k([-1, 2], [1])
    with pytest.raises(ValueError):
        recall_at_k([0.0, 2.0], [1])


@pytest.mark.parametrize("n_refs, sample4geo, vigor", [
    (90618, 906, 907), (8884, 88, 89), (100, 1, 2), (99, 1, 1), (1, 1, 1), (250, 2, 3), (44055, 440, 441)])
def test_one_percent_k(n_refs, sample4geo, vigor):
    assert one_percent_k(n_refs) == one_percent_k(n_refs, "sample4geo") == sample4geo
    assert one_percent_k(n_refs, "vigor") == vigor


def test_one_percent_k_unknown_convention():
    with pytest.raises(ConfigError, match="one_percent"):
        one_percent_k(100, "ceil")
    with pytest.raises(ValueError):
        one_percent_k(0)


def test_hit_rate_hand_values():
    top1 = torch.tensor([5, 2, 7, 0, 4])
    positives = torch.tensor([5, 3, 1, 4, 4])
    semi_lists = [np.array([1, 2]), np.array([2]), np.array([], dtype=np.int64), np.array([9]), np.array([0])]
    # query 0: positive; 1: semi-positive; 2: miss; 3: miss (0 is not its semi-positive); 4: positive
    assert hit_rate(top1, positives, semi_lists) == 60.0
    assert hit_rate(top1, positives, ["1 2", "2", "", "9", "0"]) == 60.0
    padded = torch.tensor([[1, 2], [2, -1], [-1, -1], [9, -1], [0, -1]])
    assert hit_rate(top1, positives, padded) == 60.0
    assert hit_rate(torch.stack([top1, top1 + 1], 1), positives, padded) == 60.0  # column 0 is the top-1


def test_hit_rate_at_least_recall_at_1():
    g = torch.Generator().manual_seed(4)
    queries = torch.nn.functional.normalize(torch.randn(300, 4, generator=g), dim=1)
    references = torch.nn.functional.normalize(torch.randn(40, 4, generator=g), dim=1)
    positives = torch.randint(0, 40, (300,), generator=g)
    semi = torch.stack([(positives + 1) % 40, (positives + 2) % 40], 1)
    indices, _, ranks = retrieve(queries, references, positives, 1, progress=False)
    top1 = indices[:, 0]
    hits = (top1 == positives) | (top1 == semi[:, 0]) | (top1 == semi[:, 1])
    assert hit_rate(top1, positives, semi) == pytest.approx(hits.double().mean().item() * 100)
    assert hit_rate(top1, positives, semi) >= recall_at_k(ranks, [1])[1]


def test_hit_rate_bad_shapes():
    with pytest.raises(ValueError):
        hit_rate([1, 2], [1], [[], []])
    with pytest.raises(ValueError):
        hit_rate([1, 2], [1, 2], [[]])
    with pytest.raises(ValueError):
        hit_rate([1], [1], ["a b"])


def test_position_errors_hand_values():
    # Cell i of a stride-s map is centred at pixel s (i + 0.5): cell (1, 1) of a stride-2 map at pixel (3, 3).
    errors = position_errors_m(row_cells=[1.0, 4.5, -0.5], col_cells=[1.0, 4.5, 1.5], stride=2.0,
                               true_row_px=[0.0, 10.0, 0.0], true_col_px=[-1.0, 4.0, 0.0], m_per_px=[0.5, 2.0, 1.0])
    np.testing.assert_allclose(errors, [2.5, 12.0, 4.0])
    assert position_errors_m(1.0, 1.0, 2.0, 0.0, -1.0, 0.1) == pytest.approx(0.5)


def test_angle_errors_wrap():
    pred = np.array([350.0, 10.0, 180.0, -90.0, 725.0, 0.0, 359.0])
    true = np.array([10.0, 350.0, 0.0, 270.0, 0.0, 180.0, 0.0])
    np.testing.assert_allclose(angle_errors(pred, true), [20.0, 20.0, 180.0, 0.0, 5.0, 180.0, 1.0])


def test_rerank_hand_values():
    prior = torch.tensor([[5.0, 4.0, 3.0]])
    bev = torch.tensor([[0.0, 0.5, 1.4]])
    lse = 5 + math.log(1 + math.exp(-1) + math.exp(-2))
    final = rerank_scores(prior, bev, prior_temperature=1.0)
    torch.testing.assert_close(final, torch.tensor([[5 - lse, 4 - lse + 0.5, 3 - lse + 1.4]], dtype=torch.float64))
    assert rerank(prior, bev, prior_temperature=1.0).tolist() == [[0, 1, 2]]
    assert rerank(prior, bev, use_prior=False, prior_temperature=1.0).tolist() == [[2, 1, 0]]
    # The prior's temperature: similarities / 100 at temperature 0.01 are the same prior, the same order.
    assert rerank(prior / 100, bev, prior_temperature=0.01).tolist() == [[0, 1, 2]]
    # A BEV term ten times stronger outweighs the prior.
    assert rerank(prior, bev * 10, prior_temperature=1.0).tolist() == [[2, 1, 0]]
    # ... unless the prior is sharper still (a lower temperature).
    assert rerank(prior, bev * 10, prior_temperature=0.01).tolist() == [[0, 1, 2]]


def test_rerank_ties_keep_stage1_order_and_prior_shift_invariance():
    prior = torch.tensor([[0.9, 0.8, 0.7, 0.6], [0.3, 0.3, 0.2, 0.1]])
    bev = torch.tensor([[1.0, 2.0, 2.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    assert rerank(prior, bev, use_prior=False, prior_temperature=0.01).tolist() == [[1, 2, 0, 3], [0, 1, 2, 3]]
    # log-softmax drops per-query constants
    assert torch.equal(rerank(prior, bev, prior_temperature=0.01), rerank(prior + 0.25, bev, prior_temperature=0.01))


def test_rerank_ranks_hand_values():
    candidates = torch.tensor([[7, 3, 9], [1, 2, 4], [5, 6, 8]])
    final = torch.tensor([[0.1, 0.5, 0.3], [0.9, 0.1, 0.2], [0.4, 0.4, 0.1]])
    positives = torch.tensor([9, 8, 8])
    stage1 = torch.tensor([2, 150, 1])  # query 1: positive not retrieved; query 2: listed third
    assert rerank_ranks(candidates, final, positives, stage1).tolist() == [1, 150, 2]
    # A positive tied at the k-th score but left out of the list still ranks behind all k candidates.
    assert rerank_ranks(candidates, final, torch.tensor([9, 8, 0]), torch.tensor([2, 150, 1])).tolist() == [1, 150, 3]


def test_rerank_ranks_match_brute_force_position():
    g = torch.Generator().manual_seed(5)
    n_queries, k = 50, 8
    candidates = torch.stack([torch.randperm(100, generator=g)[:k] for _ in range(n_queries)])
    prior = torch.randn(n_queries, k, generator=g, dtype=torch.float64)
    bev = torch.randn(n_queries, k, generator=g, dtype=torch.float64)
    positives = torch.where(torch.arange(n_queries) % 5 == 0, torch.full((n_queries,), 100), candidates[:, 3])
    stage1 = torch.where(positives == 100, torch.tensor(40), torch.tensor(3))
    final = rerank_scores(prior, bev, prior_temperature=0.5)
    order = rerank(prior, bev, prior_temperature=0.5)
    ranks = rerank_ranks(candidates, final, positives, stage1)
    for q in range(n_queries):
        reordered = candidates[q, order[q]].tolist()
        want = reordered.index(int(positives[q])) if int(positives[q]) in reordered else 40
        assert ranks[q] == want
