"""The tidy result row: one measured number with the protocol facts needed to compare it."""
from __future__ import annotations

import pandas as pd

RESULT_COLUMNS = ["dataset", "split", "orientation", "method", "variant", "metric", "value",
                  "r1p_convention", "labels", "seed", "config_hash"]


def result_frame(rows: list[dict], **protocol) -> pd.DataFrame:
    """Rows (dicts with at least dataset..value) completed with the protocol columns, fixed order."""
    frame = pd.DataFrame(rows)
    for key, value in protocol.items():
        frame[key] = value
    for col in RESULT_COLUMNS:
        if col not in frame:
            frame[col] = ""
    return frame[RESULT_COLUMNS]
