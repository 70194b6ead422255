"""`model.backbone.drop_path_rate`: timm's stochastic depth reaches the ConvNeXt blocks (a probability rising
linearly to the rate at the last block), acts in training only, and is absent at 0 (the default)."""
import torch
from timm.layers import DropPath

from cbev.models.backbone import create_backbone

SMALL = {"name": "convnext_atto", "pretrained": False, "depths": [1, 1, 2, 1], "dims": [16, 32, 64, 96],
         "ls_init_value": 1.0}


def _drop_probs(model: torch.nn.Module) -> list[float]:
    return [m.drop_prob for m in model.modules() if isinstance(m, DropPath)]


def test_rate_rises_linearly_over_the_blocks_to_the_last():
    torch.manual_seed(0)
    model = create_backbone({**SMALL, "drop_path_rate": 0.2})
    # 5 blocks: 0, 0.05, 0.1, 0.15, 0.2; the first has none (its rate is 0).
    assert torch.allclose(torch.tensor(_drop_probs(model)), torch.tensor([0.05, 0.1, 0.15, 0.2]))


def test_drops_in_training_only():
    torch.manual_seed(0)
    model = create_backbone({**SMALL, "drop_path_rate": 0.5})
    x = torch.randn(4, 3, 32, 32)
    model.train()
    torch.manual_seed(1)
    a = model(x)
    torch.manual_seed(2)
    b = model(x)
    assert not torch.allclose(a, b)
    model.eval()
    assert torch.equal(model(x), model(x))


def test_default_has_no_drop_path():
    torch.manual_seed(0)
    assert _drop_probs(create_backbone(SMALL)) == []
