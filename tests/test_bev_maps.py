"""Evaluation's map collection: equal to encoding every row at once, without a second copy."""
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from cbev.data.dataset import PreparedData, to_tensor
from cbev.inference import bev_maps


class _Encoder:
    def encode_aerial(self, x):
        return x[:, :2] * 2.0

    def encode_pano(self, x):
        return x[:, 1:] - 1.0, torch.ones(len(x), 1, 4, 4, dtype=torch.bool)


def test_maps_fill_one_tensor_in_row_order(monkeypatch):
    rng = np.random.default_rng(0)
    arrays = {"aerial_stage2": rng.integers(0, 256, (7, 4, 4, 3), dtype=np.uint8),
              "pano": rng.integers(0, 256, (5, 4, 8, 3), dtype=np.uint8)}
    data = PreparedData(Path("x"), pd.DataFrame({"pos": range(5)}), pd.DataFrame({"x": range(7)}), arrays)
    rows = np.array([6, 0, 3, 2, 5])
    want = torch.stack([to_tensor(arrays["aerial_stage2"][r]) for r in rows])[:, :2] * 2.0

    def no_cat(*a, **k):  # a list of batches plus its concatenation holds every map twice
        raise AssertionError("maps concatenated")
    monkeypatch.setattr(torch, "cat", no_cat)
    got, mask = bev_maps(_Encoder(), data.arrays["aerial_stage2"], rows, torch.device("cpu"), batch_size=2)
    assert mask is None and torch.equal(got, want)
    f, mask = bev_maps(_Encoder(), data.arrays["pano"], np.arange(5), torch.device("cpu"),
                       headings=np.zeros(5), batch_size=3)
    assert f.shape == (5, 2, 4, 8) and mask.shape == (1, 1, 4, 4)
