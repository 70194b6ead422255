"""Stage 2, C-BEV: aerial encoder N_A -> F_A, panorama encoder N_B -> polar BEV -> F_B, FFT matching.

Choices the paper leaves open (all config values, section `model.stage2`):
- The encoders are timm ConvNeXt feature pyramids. The map at the target stride is the sum of every
  stage at or below stride 32, each projected by a 1x1 conv and bilinearly upsampled to the target
  stride (a light FPN), so a stride-4 or stride-8 map still sees the deep stages.
- `normalize`: "global" L2-normalises each map as a whole (the paper's wording); "cell" first makes every
  cell's feature vector unit length, so that every window of F_A holds the same energy and a score is the
  mean cosine over the template's cells rather than a cosine weighted by how much energy a window holds.
- Pose logits are S / temperature; the retrieval score is s = logsumexp(S / temperature) and the
  contrastive loss takes s as it is (the paper's temperature 0.01 applies to both stages).
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from cbev.models.backbone import STRIDE_TO_INDEX, create_backbone
from cbev.models.bev_projection import BEVProjection
from cbev.models.matching import score_volume_pairwise


class StridedEncoder(nn.Module):
    """Fully convolutional map at `stride` with `channels` channels, fusing the deeper ConvNeXt stages up to
    the one at `max_stride` (timm then builds none beyond it)."""

    def __init__(self, backbone_cfg: dict, stride: int, channels: int, max_stride: int = 32) -> None:
        super().__init__()
        if stride not in STRIDE_TO_INDEX or max_stride not in STRIDE_TO_INDEX or max_stride < stride:
            raise ValueError(f"stride {stride} and max_stride {max_stride} must be in {sorted(STRIDE_TO_INDEX)}, "
                             "max_stride at least stride")
        first, last = STRIDE_TO_INDEX[stride], STRIDE_TO_INDEX[max_stride]
        self.backbone = create_backbone(backbone_cfg, features_only=True,
                                        out_indices=tuple(range(first, last + 1)))
        widths = self.backbone.feature_info.channels()
        self.lateral = nn.ModuleList(nn.Conv2d(w, channels, 1) for w in widths)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.backbone(x)
        size = feats[0].shape[-2:]
        out = self.lateral[0](feats[0])
        for conv, f in zip(self.lateral[1:], feats[1:]):
            out = out + F.interpolate(conv(f), size=size, mode="bilinear", align_corners=False)
        return out


def global_normalize(x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """L2-normalise each map as a whole (over channels and cells; masked cells are zeroed)."""
    if mask is not None:
        x = x * mask
    norm = x.flatten(1).norm(dim=1).clamp_min(1e-6)
    return x / norm.view(-1, *([1] * (x.dim() - 1)))


class CBEVModel(nn.Module):
    def __init__(self, backbone_cfg: dict, stride: int, channels: int, pano_stride: int,
                 pano_channels: int, depth_bins: int, l_B: int, n_t: int, n_theta: int,
                 temperature: float, normalize: str = "global", pano_max_stride: int = 32) -> None:
        super().__init__()
        if normalize not in ("global", "cell"):
            raise ValueError(f"normalize must be 'global' or 'cell', not {normalize!r}")
        self.per_cell = normalize == "cell"
        self.aerial_encoder = StridedEncoder(backbone_cfg, stride, channels)
        self.pano_encoder = StridedEncoder(backbone_cfg, pano_stride, pano_channels, pano_max_stride)
        self.bev = BEVProjection(pano_channels, channels, depth_bins, l_B)
        self.l_B, self.n_t, self.n_theta, self.temperature = l_B, n_t, n_theta, temperature

    def encode_aerial(self, aerial: torch.Tensor) -> torch.Tensor:
        """F_A (B, c, l_A, l_A), globally L2-normalised."""
        f_aerial = self.aerial_encoder(aerial)
        return global_normalize(F.normalize(f_aerial, dim=1) if self.per_cell else f_aerial)

    def encode_pano(self, pano: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """F_B (B, c, l_B, l_B), globally L2-normalised over its valid cells, and the mask."""
        f_bev, mask = self.bev(self.pano_encoder(pano))
        return self.normalize_bev(f_bev, mask), mask

    def normalize_bev(self, f_bev: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The `normalize` rule applied to a raw BEV map (B, c, l_B, l_B) and its mask."""
        return global_normalize(F.normalize(f_bev, dim=1) if self.per_cell else f_bev, mask)

    def forward(self, pano: torch.Tensor, aerial: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(F_B, its mask, F_A) of a training batch in one call: DistributedDataParallel synchronises the
        gradients of what runs through forward, so a training step must encode through here."""
        f_bev, mask = self.encode_pano(pano)
        return f_bev, mask, self.encode_aerial(aerial)

    def pair_volumes(self, f_aerial: torch.Tensor, f_bev: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Pose logits of every (query, aerial) pair: (Q, A, n_theta, n_t, n_t)."""
        return score_volume_pairwise(f_aerial, f_bev, mask, self.n_theta, self.n_t) / self.temperature

    def pair_scores(self, f_aerial: torch.Tensor, f_bev: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Retrieval scores s = logsumexp of the pose logits: (Q, A)."""
        return torch.logsumexp(self.pair_volumes(f_aerial, f_bev, mask).flatten(2), dim=2)
