"""The paper's figures and the run's training curves, one module per figure; each draws a matplotlib
Figure from result files, prepared data, trained models or training logs, and
`cbev.report.figures.output.save_figure` writes it as PNG and PDF.

| name | paper | module |
|---|---|---|
| summary_bars | fig. 5 | summary_bars.py: top-1 recall of prior work, the paper and our runs |
| reranking_examples | fig. 4 | reranking_examples.py: stage-1 top-5 and the C-BEV top-1 of VIGOR queries |
| pose_maps | fig. 6 | pose_maps.py: pose probability over the search region |
| bev_illustration | fig. 3 | bev_illustration.py: panorama -> polar BEV -> cartesian BEV |
| dataset_maps | appendix | dataset_maps.py: aerial and panorama locations per dataset |
| training_curves | (ours) | training_curves.py: loss and validation metrics per epoch of every training |

Importing this package loads no plotting library; the figure modules do.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

FIGURES = ("summary_bars", "reranking_examples", "pose_maps", "bev_illustration", "dataset_maps",
           "training_curves")


def parse_prepared(items: Sequence[str]) -> dict[str, Path]:
    """'NAME=DIR' or 'DIR' (named after its folder) -> {name: folder}."""
    out: dict[str, Path] = {}
    for item in items:
        name, _, folder = item.rpartition("=") if "=" in item else ("", "", item)
        out[name or Path(folder).name] = Path(folder)
    return out


def make_figure(name: str, config: dict, out: str | Path, *, published: str | Path | None = None,
                results: Sequence[str | Path] = (), prepared: Sequence[str] = (), stage1: str | Path | None = None,
                stage2: str | Path | None = None, benchmark: str = "same", orientation: str = "unknown",
                n: int | None = None, logs: Sequence[str | Path] = ()) -> tuple[Path, Path]:
    """Draw figure `name` and write it to `out` (.png) and the PDF beside it; returns both paths.

    summary_bars reads `published` (default results/published.csv) and our `results` CSVs that exist;
    dataset_maps reads the `prepared` folders; the model figures read one prepared VIGOR folder and
    the trained models (reranking_examples: stage1 and stage2; pose_maps, bev_illustration: stage2);
    training_curves reads the trainings' `logs` (log.csv at the workflow's results/models/... paths).
    """
    from cbev.errors import ConfigError
    from cbev.report.figures.output import save_figure

    def need(value, key: str):
        if not value:
            raise ConfigError(f"figure {name} needs {key}", key=key)
        return value

    def one_prepared() -> Path:
        folders = parse_prepared(need(prepared, "--prepared"))
        if len(folders) != 1:
            raise ConfigError(f"figure {name} reads one prepared folder, got {len(folders)}", key="--prepared")
        return next(iter(folders.values()))

    if name == "summary_bars":
        from cbev.report.figures.summary_bars import draw_summary_bars, read_result_tables
        from cbev.report.published import DEFAULT_PATH, load_published

        fig = draw_summary_bars(load_published(published or DEFAULT_PATH), read_result_tables(results))
    elif name == "dataset_maps":
        from cbev.report.figures.dataset_maps import draw_dataset_maps

        fig = draw_dataset_maps(parse_prepared(need(prepared, "--prepared")))
    elif name == "reranking_examples":
        from cbev.report.figures.reranking_examples import reranking_figure

        fig = reranking_figure(one_prepared(), need(stage1, "--stage1"), need(stage2, "--stage2"), benchmark,
                               orientation, config, n or 4)
    elif name == "pose_maps":
        from cbev.report.figures.pose_maps import pose_figure

        fig = pose_figure(one_prepared(), need(stage2, "--stage2"), benchmark, orientation, config, n or 6)
    elif name == "bev_illustration":
        from cbev.report.figures.bev_illustration import bev_figure

        fig = bev_figure(one_prepared(), need(stage2, "--stage2"), benchmark, orientation, config)
    elif name == "training_curves":
        from cbev.report.figures.training_curves import draw_training_curves
        from cbev.report.training_logs import read_training_logs

        fig = draw_training_curves(read_training_logs(need(logs, "--logs")))
    else:
        raise ConfigError(f"unknown figure {name!r}; one of {', '.join(FIGURES)}", key="name")
    return save_figure(fig, out)
