"""Stage 1: one shared backbone for both views, mean-pooled and L2-normalised (the baseline)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from cbev.models.backbone import create_backbone


class RetrievalModel(nn.Module):
    def __init__(self, backbone_cfg: dict) -> None:
        super().__init__()
        # timm's classifier-free model: last stage, global average pool, and ConvNeXt's head norm.
        self.backbone = create_backbone(backbone_cfg, features_only=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, D) unit vectors; works for aerials and panoramas alike."""
        return F.normalize(self.backbone(images), dim=1)
