import math

import pytest
import torch
import torch.nn.functional as F

from cbev.train.losses import in_batch_recall_at_1, similarity_logits, symmetric_infonce


def _smoothed_ce_by_hand(scores: torch.Tensor, eps: float) -> float:
    """Mean over rows of (1 - eps) * -log p(diagonal) + eps * mean_j -log p(j), plain Python."""
    n = scores.shape[0]
    total = 0.0
    for i in range(n):
        row = [float(v) for v in scores[i]]
        top = max(row)
        log_z = top + math.log(sum(math.exp(v - top) for v in row))
        nll = [log_z - v for v in row]
        total += (1 - eps) * nll[i] + eps * sum(nll) / n
    return total / n


def test_symmetric_infonce_equals_hand_computation_both_ways():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(7, 7, generator=g, dtype=torch.float64) * 3
    loss = symmetric_infonce(logits, label_smoothing=0.1)
    by_hand = 0.5 * (_smoothed_ce_by_hand(logits, 0.1) + _smoothed_ce_by_hand(logits.T, 0.1))
    assert loss.item() == pytest.approx(by_hand, rel=1e-12)
    target = torch.arange(7)
    reference = 0.5 * (F.cross_entropy(logits, target, label_smoothing=0.1)
                       + F.cross_entropy(logits.T, target, label_smoothing=0.1))
    assert loss.item() == pytest.approx(reference.item(), rel=1e-12)


def test_rows_and_columns_differ_so_symmetry_matters():
    # an asymmetric matrix: the row and column losses are not equal, the loss is their mean
    logits = torch.tensor([[5.0, 4.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]], dtype=torch.float64)
    rows = _smoothed_ce_by_hand(logits, 0.0)
    cols = _smoothed_ce_by_hand(logits.T, 0.0)
    assert rows != pytest.approx(cols)
    assert symmetric_infonce(logits, label_smoothing=0.0).item() == pytest.approx(0.5 * (rows + cols))


def test_scale_multiplies_the_scores():
    g = torch.Generator().manual_seed(1)
    scores = torch.randn(5, 5, generator=g, dtype=torch.float64)
    assert symmetric_infonce(scores, scale=100.0).item() == pytest.approx(
        symmetric_infonce(scores * 100.0).item(), rel=1e-12)


def test_similarity_logits_is_cosine_over_temperature():
    g = torch.Generator().manual_seed(2)
    q = torch.randn(4, 6, generator=g, dtype=torch.float64)
    a = torch.randn(4, 6, generator=g, dtype=torch.float64) * 5  # norms must not matter
    logits = similarity_logits(q, a, temperature=0.01)
    for i in range(4):
        for j in range(4):
            cosine = F.cosine_similarity(q[i], a[j], dim=0)
            assert logits[i, j].item() == pytest.approx(cosine.item() / 0.01, rel=1e-12)


def test_similarity_logits_stay_float32_under_bfloat16_autocast():
    g = torch.Generator().manual_seed(4)
    q, a = torch.randn(5, 8, generator=g), torch.randn(5, 8, generator=g)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits = similarity_logits(q.bfloat16(), a.bfloat16(), temperature=0.01)
    assert logits.dtype == torch.float32
    reference = similarity_logits(q.bfloat16().float(), a.bfloat16().float(), temperature=0.01)
    torch.testing.assert_close(logits, reference, rtol=1e-6, atol=1e-5)


def test_loss_gradient_pulls_matching_pairs_together():
    g = torch.Generator().manual_seed(3)
    q = torch.randn(6, 8, generator=g, dtype=torch.float64, requires_grad=True)
    a = torch.randn(6, 8, generator=g, dtype=torch.float64)
    loss = symmetric_infonce(similarity_logits(q, a, temperature=0.1))
    loss.backward()
    with torch.no_grad():
        stepped = q - 0.01 * q.grad
        after = symmetric_infonce(similarity_logits(stepped, a, temperature=0.1))
    assert after < loss


def test_in_batch_recall_at_1_counts_strictly_higher_scores():
    logits = torch.tensor([[3.0, 1.0, 0.0],    # hit
                           [2.0, 1.0, 0.0],    # miss: 2 > 1
                           [0.0, 4.0, 4.0]])   # tie with the positive counts as a hit
    assert in_batch_recall_at_1(logits) == pytest.approx(2 / 3)


def test_bad_shapes_and_values_are_rejected():
    with pytest.raises(ValueError, match="n, n"):
        symmetric_infonce(torch.zeros(3, 4))
    with pytest.raises(ValueError, match="label_smoothing"):
        symmetric_infonce(torch.zeros(3, 3), label_smoothing=1.0)
    with pytest.raises(ValueError, match="temperature"):
        similarity_logits(torch.ones(2, 3), torch.ones(2, 3), temperature=0.0)
