"""Symmetric InfoNCE over the n x n pair scores of a batch (both stages).

Row i of a score matrix is street-view query i, column j is aerial j, and the diagonal holds
the matching pairs. Stage 1 scores are cosine similarities divided by a temperature
(`similarity_logits`). Stage 2 scores are the retrieval scores s = logsumexp(S) of the BEV
score volumes, passed to the loss as they are: the loss applies no temperature of its own.
The sharpness of stage 2 comes from the volume S itself (inner products of globally
L2-normalised BEV maps, scaled where the volume is built); `scale` multiplies the scores if a
loop wants a factor on s nonetheless. Note that a factor on S inside the logsumexp is not the
same thing as a factor on s.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor



def _check_square(logits: Tensor) -> int:
    if logits.ndim != 2 or logits.shape[0] != logits.shape[1]:
        raise ValueError(f"pair scores must be an (n, n) matrix, got shape {tuple(logits.shape)}")
    return logits.shape[0]


def _full_precision(x: Tensor) -> Tensor:
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def similarity_logits(q: Tensor, a: Tensor, temperature: float = 0.01) -> Tensor:
    """Stage-1 scores: cosine similarity of L2-normalised embeddings divided by `temperature`.

    Computed in float32 even under autocast: at temperature 0.01 the logits reach 100, where
    bfloat16 steps by 0.5.
    """
    if temperature <= 0:
        raise ValueError(f"temperature must be positive, got {temperature}")
    with torch.autocast(device_type=q.device.type, enabled=False):
        q, a = F.normalize(_full_precision(q), dim=-1), F.normalize(_full_precision(a), dim=-1)
        return q @ a.transpose(-1, -2) / temperature


def symmetric_infonce(logits: Tensor, label_smoothing: float = 0.1, scale: float = 1.0) -> Tensor:
    """Mean of the cross-entropies over rows (query -> aerial) and columns (aerial -> query)."""
    n = _check_square(logits)
    if not 0.0 <= label_smoothing < 1.0:
        raise ValueError(f"label_smoothing must lie in [0, 1), got {label_smoothing}")
    scores = _full_precision(logits)
    scores = scores * scale if scale != 1.0 else scores
    target = torch.arange(n, device=logits.device)
    rows = F.cross_entropy(scores, target, label_smoothing=label_smoothing)
    cols = F.cross_entropy(scores.transpose(0, 1), target, label_smoothing=label_smoothing)
    return 0.5 * (rows + cols)


@torch.no_grad()
def in_batch_recall_at_1(logits: Tensor) -> float:
    """Share of queries (rows) whose matching aerial has no strictly higher score in its row.

    Same rank rule as the evaluation: rank = number of references strictly more similar.
    """
    _check_square(logits)
    positive = logits.diagonal().unsqueeze(1)
    rank = (logits > positive).sum(dim=1)
    return (rank == 0).float().mean().item()


class PairScorer:
    """Pair scores of a stage: (queries' outputs, aerials' outputs) -> (n_q, n_a) logits."""

    def __init__(self, stage: str, model: torch.nn.Module, temperature: float) -> None:
        self.stage, self.model, self.temperature = stage, model, temperature
        self.mask = None

    def encode(self, batch: dict, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        pano, aerial = batch["pano"].to(device), batch["aerial"].to(device)
        if self.stage == "stage1":
            return self.model(pano), self.model(aerial)
        f_bev, self.mask, f_aerial = self.model(pano, aerial)  # through DDP's forward, or no gradient sync
        return f_bev, f_aerial

    def __call__(self, q: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        if self.stage == "stage1":
            return similarity_logits(q, a, self.temperature)
        net = self.model.module if hasattr(self.model, "module") else self.model
        mask = self.mask[:1].expand(q.shape[0], -1, -1, -1)
        return net.pair_scores(a.float(), q.float(), mask.float())
