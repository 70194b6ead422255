"""Inference with trained models, for evaluation, figures, benchmarks and `cbev localize`: a model from its
model.pt, stage-1 embeddings and stage-2 feature maps of image arrays."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cbev.data.dataset import ImageDataset
from cbev.device import resolve_device
from cbev.models.factory import embed, model_from_payload

__all__ = ["load_model", "model_info", "embed", "bev_maps", "resolve_device"]


def load_model(path: str | Path, device: torch.device) -> torch.nn.Module:
    """A trained model (stage 1 or 2) from its model.pt, in eval mode on `device`."""
    payload = torch.load(path, map_location=device, weights_only=True)
    return model_from_payload(payload).to(device).eval()


def model_info(path: str | Path) -> dict:
    """What a model.pt was trained as: stage, dataset, benchmark, orientation (its weights left out)."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    return {k: payload.get(k) for k in ("stage", "dataset", "benchmark", "orientation")}


@torch.no_grad()
def bev_maps(model: torch.nn.Module, images: np.ndarray, rows: np.ndarray, device: torch.device,
             headings: np.ndarray | None = None, batch_size: int = 64,
             desc: str = "") -> tuple[torch.Tensor, torch.Tensor | None]:
    """A stage-2 model's F_A of aerial `images[rows]` (headings None) or (F_B, mask) of panoramas turned
    to `headings`, on the CPU.

    The maps are written into one tensor allocated at the first batch: a list of batches and its
    concatenation would hold them twice (about 2 x 27 GB of F_A for VIGOR at the paper's sizes)."""
    loader = torch.utils.data.DataLoader(ImageDataset(images, rows, headings), batch_size=batch_size)
    maps, mask, start = None, None, 0
    for x in tqdm(loader, desc=desc, leave=False, disable=not desc):
        if headings is None:
            f = model.encode_aerial(x.to(device))
        else:
            f, m = model.encode_pano(x.to(device))
            mask = m[:1].float().cpu()
        if maps is None:
            maps = torch.empty((len(rows), *f.shape[1:]), dtype=torch.float32)
        maps[start:start + len(f)] = f.float().cpu()
        start += len(f)
    return maps, mask
