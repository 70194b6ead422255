"""Table 5: minimum and maximum aerial side length (metres) of each train/test split."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from cbev.config import config_hash
from cbev.results import data_source, result_frame

# (dataset label, training source (dataset, benchmark), testing source (dataset, benchmark))
SPLITS = [
    ("vigor", "same", ("vigor", "same"), ("vigor", "same")),
    ("vigor", "cross", ("vigor", "cross"), ("vigor", "cross")),
    ("cvusa", "main", ("cvusa", "main"), ("cvusa", "main")),
    ("cvact", "val", ("cvact", "val"), ("cvact", "val")),
    ("cvact", "test", ("cvact", "test"), ("cvact", "test")),
    ("cvusa->cvact", "val", ("cvusa", "main"), ("cvact", "val")),
    ("cvact->cvusa", "main", ("cvact", "val"), ("cvusa", "main")),
]


def side_length_rows(prepared: dict[str, Path], config: dict) -> pd.DataFrame:
    """Result rows of Table 5 from the prepared reference indices (`prepared`: dataset -> folder)."""
    refs = {name: pd.read_csv(Path(folder) / "references.csv") for name, folder in prepared.items()}
    rows = []
    for dataset, split, (tr_ds, tr_b), (te_ds, te_b) in SPLITS:
        if tr_ds not in refs or te_ds not in refs:
            continue
        for part, ds, b in (("train", tr_ds, tr_b), ("test", te_ds, te_b)):
            sides = refs[ds].loc[refs[ds][f"{part}_{b}"].astype(bool), "side_m"]
            for stat, value in (("min", sides.min()), ("max", sides.max())):
                rows.append({"dataset": dataset, "split": split, "orientation": "", "method": "data",
                             "variant": "", "metric": f"{stat}_side_{part}_m", "value": round(float(value), 4)})
    frame = result_frame(rows, r1p_convention="", labels=config["datasets"]["vigor"]["labels"],
                         seed=config["seed"], config_hash=config_hash(config["datasets"]),
                         flavour=config["flavour"])
    frame["data_source"] = [data_source(config, *{d.split("->")[0], d.split("->")[-1]}) for d in frame["dataset"]]
    return frame
