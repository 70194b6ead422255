"""One forward and backward step of each stage at the paper's sizes (ConvNeXt-B, no weights, batch 2)."""
import pytest
import torch

from cbev.config import REPO_ROOT, load_config
from cbev.train.losses import similarity_logits, symmetric_infonce
from cbev.models.factory import build_model


@pytest.fixture(scope="module")
def paper_model_config():
    config = load_config([REPO_ROOT / "config" / "paper.yaml"])
    config["model"]["backbone"]["pretrained"] = False  # never download in tests
    return config["model"]


def test_stage1_paper_scale(paper_model_config):
    torch.manual_seed(0)
    model = build_model("stage1", paper_model_config, "vigor", "known")
    pano, aerial = torch.randn(2, 3, 384, 768), torch.randn(2, 3, 384, 384)
    q, a = model(pano), model(aerial)
    assert q.shape == a.shape == (2, 1024)  # ConvNeXt-B's last stage
    loss = symmetric_infonce(similarity_logits(q, a, 0.01), 0.1)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


@pytest.mark.parametrize("dataset, pano_hw, n_t, l_B", [("vigor", (384, 768), 28, 19),
                                                         ("cvusa", (140, 768), 1, 48)])
def test_stage2_paper_scale(paper_model_config, dataset, pano_hw, n_t, l_B):
    torch.manual_seed(0)
    model = build_model("stage2", paper_model_config, dataset, "unknown")
    assert model.n_theta == 32
    f_bev, mask = model.encode_pano(torch.randn(2, 3, *pano_hw))
    f_aerial = model.encode_aerial(torch.randn(2, 3, 384, 384))
    assert f_aerial.shape == (2, 32, 48, 48)  # stride 8, c = 32, l_A = 48
    assert f_bev.shape == (2, 32, l_B, l_B) and mask.shape == (2, 1, l_B, l_B)
    volume = model.pair_volumes(f_aerial, f_bev, mask)
    assert volume.shape == (2, 2, 32, n_t, n_t)
    loss = symmetric_infonce(model.pair_scores(f_aerial, f_bev, mask), 0.1)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_grad_checkpointing_gives_the_same_gradients():
    """timm's activation checkpointing, switched on by model.backbone.grad_checkpointing, changes memory
    only: the same loss and gradients (checked on the small synthetic backbone, both stages' forms)."""
    import torch
    from cbev.models.backbone import create_backbone

    small = {"name": "convnext_atto", "pretrained": False, "depths": [1, 1, 2, 1], "dims": [16, 32, 64, 96],
             "ls_init_value": 1.0}
    for kwargs in ({}, {"features_only": True, "out_indices": (0, 1)}):
        grads = []
        for on in (False, True):
            torch.manual_seed(0)
            net = create_backbone({**small, "grad_checkpointing": on}, **kwargs)
            flag = net.grad_checkpointing if kwargs else net.stages[0].grad_checkpointing
            assert flag is on
            x = torch.randn(2, 3, 64, 64)
            out = net(x)
            loss = sum(o.square().mean() for o in out) if isinstance(out, list) else out.square().mean()
            loss.backward()
            grads.append([p.grad.clone() for p in net.parameters() if p.grad is not None])
        assert len(grads[0]) == len(grads[1]) > 0
        for a, b in zip(*grads):
            torch.testing.assert_close(a, b)

