"""The stage-1 prior's temperature, fitted on the validation queries (eval.prior_temperature: validation).

C-BEV's reranking adds log_softmax(stage-1 similarity / T) to the BEV score (Bayes). The temperature a model
was trained at says how sharp its logits were on the training pairs, which a model that memorised makes far
too sharp for unseen places. Fitting T to the held-out validation queries (the T that maximises the
likelihood of each query's positive among the training-area aerials) gives the prior the confidence the
model has earned: a stage 1 near chance gets a flat prior, a good one a sharp prior.
"""
from __future__ import annotations

import numpy as np
import torch

TEMPERATURES = np.logspace(-3, 1, 161)  # 0.001 to 10, 40 steps per decade


def fit_temperature(similarities: torch.Tensor, positives: torch.Tensor) -> float:
    """The T of TEMPERATURES with the least mean negative log-likelihood of the positives under
    softmax(similarities / T) over each row: similarities (Q, R), positives (Q,) column indices."""
    if similarities.ndim != 2 or len(similarities) == 0 or len(positives) != len(similarities):
        raise ValueError(f"need (Q, R) similarities with Q > 0 and Q positives, got {tuple(similarities.shape)} "
                         f"and {len(positives)}")
    sims = similarities.double()
    pos = sims.gather(1, torch.as_tensor(positives, dtype=torch.int64)[:, None])[:, 0]
    nll = [float((torch.logsumexp(sims / t, dim=1) - pos / t).mean()) for t in TEMPERATURES]
    return float(TEMPERATURES[int(np.argmin(nll))])
