"""Model construction from the `model` config section, and stage-1 embeddings of image arrays."""
from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from tqdm import tqdm

from cbev.data.dataset import ImageDataset


def backbone_config(model_cfg: dict, stage: str) -> dict:
    """The backbone of `stage`'s encoders: `model.backbone`, with `model.stage1_dims` for stage 1 when set."""
    dims = model_cfg.get("stage1_dims")
    if stage == "stage1" and dims is not None:
        return {**model_cfg["backbone"], "dims": list(dims)}
    return model_cfg["backbone"]


def build_model(stage: str, model_cfg: dict, dataset: str, orientation: str) -> torch.nn.Module:
    """The stage's model from the `model` config section (sizes per dataset and orientation)."""
    from cbev.models.retrieval import RetrievalModel

    if stage == "stage1":
        return RetrievalModel(backbone_config(model_cfg, stage))
    from cbev.models.cbev_model import CBEVModel

    s2 = model_cfg["stage2"]
    return CBEVModel(model_cfg["backbone"], stride=s2["stride"], channels=s2["channels"][str(s2["stride"])],
                     pano_stride=s2["pano_stride"], pano_channels=s2["pano_channels"],
                     depth_bins=s2["depth_bins"], l_B=s2["l_B"][dataset], n_t=s2["n_t"][dataset],
                     n_theta=s2["n_theta_unknown"] if orientation == "unknown" else 1,
                     temperature=s2["temperature"], normalize=s2.get("normalize", "global"),
                     pano_max_stride=s2.get("pano_max_stride", 32))


def model_from_payload(payload: dict) -> torch.nn.Module:
    """The trained model a model.pt payload holds, built from its own `model_config` (without pretrained
    weights to fetch: the trained ones are loaded over them)."""
    cfg = payload["model_config"]
    cfg = {**cfg, "backbone": {**cfg["backbone"], "pretrained": False}}
    model = build_model(payload["stage"], cfg, payload["dataset"], payload["orientation"])
    model.load_state_dict(payload["model"])
    return model


@torch.no_grad()
def embed(model: torch.nn.Module, array: np.ndarray, rows: np.ndarray, device: torch.device,
          batch_size: int = 64, headings: np.ndarray | None = None, desc: str = "embed") -> torch.Tensor:
    """Stage-1 embeddings of `rows` of an image array (eval mode), on the CPU."""
    model.eval()
    loader = DataLoader(ImageDataset(array, rows, headings), batch_size=batch_size, shuffle=False)
    quiet = dist.is_available() and dist.is_initialized() and dist.get_rank() != 0  # one bar per job
    out = [model(x.to(device)).float().cpu() for x in tqdm(loader, desc=desc, leave=False, disable=quiet)]
    model.train()
    return torch.cat(out) if out else torch.zeros(0)
