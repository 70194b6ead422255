"""Backbones from timm: ConvNeXt-B in the paper config, a small timm ConvNeXt for the synthetic world."""
from __future__ import annotations

import timm
import torch
import torch.nn as nn

from cbev.errors import DataError
from cbev.models.weights import weights_file


INPUT_NORMS = ("dataset", "image")
STANDARDISE_EPS = 0.1  # in units of the dataset-normalised input (about 0.02 of the 0-1 range)


def create_backbone(cfg: dict, features_only: bool = False, out_indices: tuple[int, ...] | None = None) -> nn.Module:
    """timm.create_model from a config section {name, pretrained, depths?, dims?}.

    `depths` / `dims` override the architecture of timm's ConvNeXt (a small ConvNeXt without
    pretrained weights for CPU runs); `ls_init_value` its layer-scale init (timm's 1e-6 suits
    fine-tuning; a net trained from scratch in a few minutes learns faster with 1); `drop_path_rate` timm's
    stochastic depth (rising linearly over the blocks to this rate); `grad_checkpointing` timm's
    activation checkpointing; `input_norm` "image" standardises each input image first (`standardise_images`);
    `instance_norm_stages` the ConvNeXt stages whose outputs get half their channels instance-normalised.
    Weights are loaded only when `pretrained` is true: from `weights_dir` when set (see `weights_file`), else
    by timm's download.
    """
    kwargs = {}
    if cfg.get("depths"):
        kwargs["depths"] = tuple(cfg["depths"])
    if cfg.get("dims"):
        kwargs["dims"] = tuple(cfg["dims"])
    if cfg.get("drop_path_rate"):
        kwargs["drop_path_rate"] = float(cfg["drop_path_rate"])
    if cfg.get("ls_init_value") is not None:
        kwargs["ls_init_value"] = float(cfg["ls_init_value"])
    if features_only:
        kwargs["features_only"] = True
        if out_indices is not None:
            kwargs["out_indices"] = out_indices
    else:
        kwargs["num_classes"] = 0  # pooled features, no classifier
    local = weights_file(cfg)
    if local is not None:  # offline nodes: never the network, the file `cbev fetch-weights` wrote
        if not local.is_file():
            raise DataError("pretrained weights not found (run `snakemake weights` where there is "
                            "network)", path=local, key="model.backbone.weights_dir")
        kwargs["pretrained_cfg_overlay"] = {"file": str(local)}
    model = timm.create_model(cfg["name"], pretrained=bool(cfg.get("pretrained", False)), **kwargs)
    if cfg.get("grad_checkpointing"):
        # timm's activation checkpointing: recompute each stage in the backward pass (less memory for
        # batch 128 of ConvNeXt-B at 384 px, about a third more compute); the results are the same
        model.set_grad_checkpointing(True)
    norm = cfg.get("input_norm", "dataset")
    if norm not in INPUT_NORMS:
        raise ValueError(f"model.backbone.input_norm must be one of {INPUT_NORMS}, not {norm!r}")
    if norm == "image":  # a hook, not a wrapper: state dicts and timm's feature_info stay the backbone's own
        model.register_forward_pre_hook(lambda module, args: (standardise_images(args[0]),) + args[1:])
    for index in cfg.get("instance_norm_stages", []):
        stage = _stage(model, index)
        if stage is not None:  # a features_only model ends at its last out index
            stage.register_forward_hook(lambda module, args, out: half_instance_norm(out))
    return model


def _stage(model: nn.Module, index: int) -> nn.Module | None:
    """ConvNeXt stage `index` of a timm model, whole (`stages[i]`) or features_only (`stages_i`)."""
    if hasattr(model, f"stages_{index}"):
        return getattr(model, f"stages_{index}")
    stages = getattr(model, "stages", None)
    return stages[index] if stages is not None and index < len(stages) else None


def half_instance_norm(x: torch.Tensor) -> torch.Tensor:
    """The first half of the channels instance-normalised, the rest kept, (B, C, H, W) -> same.

    IBN-Net's idea for features that transfer to an unseen domain: instance normalisation in the early
    stages removes each image's feature contrast and style, the other half keeps what the contrast says.
    """
    half = x.shape[1] // 2
    return torch.cat([torch.nn.functional.instance_norm(x[:, :half]), x[:, half:]], dim=1)


def standardise_images(x: torch.Tensor) -> torch.Tensor:
    """Each image's channels to zero mean and unit spread over its pixels, (B, C, H, W) -> same.

    The input's instance normalisation: a city whose roofs or light are brighter as a whole, or a camera
    with another colour response, gives the encoder the same input statistics as the training cities.
    """
    centred = x - x.mean(dim=(2, 3), keepdim=True)
    std = centred.square().mean(dim=(2, 3), keepdim=True).sqrt()  # torch.std's Welford is 8 x slower on CPU
    return centred / (std + STANDARDISE_EPS)


STRIDE_TO_INDEX = {4: 0, 8: 1, 16: 2, 32: 3}  # ConvNeXt stage outputs
