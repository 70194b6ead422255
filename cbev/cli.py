"""Command line: the entry points the Snakemake rules call, usable by hand too.

Every command reads the default config (config/config.yaml), the overlays given with --config
(in order) and a JSON overlay given with --config-json (what the rules pass), validates the
result, and reports bad input as one line naming the file and line or key, with exit status 2.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Callable

from cbev.errors import CbevError, ConfigError, DataError

COMMANDS: dict[str, Callable[[argparse.Namespace, dict], int | None]] = {}
TORCH_COMMANDS = {"train", "evaluate", "figure", "localize"}


def command(name: str):
    def register(fn):
        COMMANDS[name] = fn
        return fn
    return register


def threads_per_process(threads: int, environ: dict | None = None) -> int:
    """A command's CPU threads, shared among the processes torchrun starts on this machine (its
    LOCAL_WORLD_SIZE), so that N processes together use `threads`, not N times as many."""
    environ = os.environ if environ is None else environ
    try:
        local = int(environ.get("LOCAL_WORLD_SIZE", "1"))
    except ValueError:
        local = 1
    return max(1, threads // max(1, local))


def _prepare_torch(threads: int | None) -> None:
    """Thread count and allocator settings of the commands that run models."""
    from cbev.malloc import keep_freed_memory

    keep_freed_memory()
    if threads:
        import torch

        torch.set_num_threads(threads_per_process(threads))


@command("check-config")
def _check_config(args: argparse.Namespace, config: dict) -> None:
    from cbev.config import config_source
    from cbev.data.layout import check_roots
    from cbev.data.synthetic import check_vigor_options

    check_roots(config)  # a root that is no dataset fails here, as in the workflow's dry run
    source = config_source(args.config, overrides=args.config_json is not None)
    check_vigor_options(config["synthetic"]["vigor"], source=source)  # e.g. a style override of no such field
    print(f"config OK (flavour {config['flavour']})")


@command("doctor")
def _doctor(args: argparse.Namespace, config: dict) -> int:
    from cbev.doctor import report

    return report(config)


@command("fetch-weights")
def _fetch_weights(args: argparse.Namespace, config: dict) -> None:
    """Download the configured timm weights once (where there is network) into model.backbone.weights_dir."""
    import timm

    from cbev.io import torch_save
    from cbev.models.backbone import weights_file

    cfg = config["model"]["backbone"]
    target = Path(args.out) if args.out else weights_file(cfg)
    if target is None:
        raise ConfigError("nothing to fetch: model.backbone.pretrained is false or weights_dir is null",
                          key="model.backbone.weights_dir")
    model = timm.create_model(cfg["name"], pretrained=True)  # timm's own download (Hugging Face hub)
    torch_save(model.state_dict(), target)
    print(f"{cfg['name']}: {sum(t.numel() for t in model.state_dict().values()):,} values -> {target}")


@command("synth")
def _synth(args: argparse.Namespace, config: dict) -> None:
    from cbev.data.registry import entry

    # Writers put dataset <name> into <out_dir>/<name>; --out names that folder itself.
    out = Path(args.out)
    if out.name != args.dataset:
        raise CbevError(f"--out must end in /{args.dataset}", key="--out")
    entry(args.dataset).write_synthetic(out.parent, config["synthetic"], config["synthetic"]["seed"])


@command("prepare")
def _prepare(args: argparse.Namespace, config: dict) -> None:
    from cbev.data.prepare import prepare_dataset

    index = prepare_dataset(args.dataset, config, Path(args.out), threads=args.threads or 1)
    print(f"{args.dataset}: {len(index.queries)} panoramas, {len(index.references)} aerials -> {args.out}")


@command("array-digests")
def _array_digests(args: argparse.Namespace, config: dict) -> None:
    from cbev.data.prepare import array_digests
    from cbev.io import atomic_open

    digests = array_digests(args.prepared)
    with atomic_open(args.out) as f:
        json.dump(digests, f, indent=1, sort_keys=True)
        f.write("\n")
    same = len(set(digests.values())) == 1
    print(f"{args.prepared}: the aerial arrays are {'byte-identical' if same else 'different'} -> {args.out}")


@command("collect")
def _collect(args: argparse.Namespace, config: dict) -> None:
    import pandas as pd

    from cbev.io import write_csv
    from cbev.results import read_results

    from cbev.results import aggregate_seeds

    rows = aggregate_seeds(pd.concat([read_results(p) for p in args.inputs], ignore_index=True))
    write_csv(rows, args.out, float_format="%.4f")
    if args.markdown:
        from cbev.io import write_text
        from cbev.results import metrics_markdown

        write_text(args.markdown, metrics_markdown(rows))


@command("table5")
def _table5(args: argparse.Namespace, config: dict) -> None:
    from cbev.report.side_lengths import side_length_rows
    from cbev.io import write_csv

    rows = side_length_rows({name: Path(p) for name, p in (s.split("=", 1) for s in args.prepared)},
                            config)
    write_csv(rows, args.out, float_format="%.4f")


@command("render-table")
def _render_table(args: argparse.Namespace, config: dict) -> None:
    import pandas as pd

    from cbev.io import write_text
    from cbev.report.published import load_published
    from cbev.results import read_results
    from cbev.report.tables import render_compare, write_table

    ours = pd.concat([read_results(p) for p in args.results]) if args.results else None
    published = load_published()
    write_table(args.number, ours, published, Path(args.out_dir))
    # The compare form: ours, the paper's, and the difference, for the paper's own rows.
    markdown, _ = render_compare(args.number, ours, published)
    write_text(Path(args.out_dir) / f"table{args.number}_compare.md", markdown)


@command("sample-figure")
def _sample_figure(args: argparse.Namespace, config: dict) -> None:
    from cbev.data.synthetic.sample_figure import write_sample_figure

    write_sample_figure(Path(args.root), Path(args.out), n=args.n, seed=config["seed"])


@command("figure")
def _figure(args: argparse.Namespace, config: dict) -> None:
    from cbev.report.figures import make_figure

    png, pdf = make_figure(args.name, config, args.out, published=args.published, results=args.results,
                           prepared=args.prepared, stage1=args.stage1, stage2=args.stage2,
                           benchmark=args.benchmark, orientation=args.orientation, n=args.n, logs=args.logs)
    print(f"figure {args.name}: wrote {png} and {pdf}")


@command("train")
def _train(args: argparse.Namespace, config: dict) -> None:
    from cbev.train import distributed
    from cbev.train.trainer import train

    path = train(args.stage, config, Path(args.prepared), args.benchmark, args.orientation, Path(args.out),
                 aerial_array=args.aerial, mining_model=args.mining_model, init_model=args.init_model,
                 pretrained_model=args.pretrained_model)
    if distributed.is_main():
        print(f"{args.stage}: wrote {path}")
    distributed.cleanup()


@command("evaluate")
def _evaluate(args: argparse.Namespace, config: dict) -> None:
    from cbev.eval.evaluate import Setting, evaluate, per_query_frame
    from cbev.io import write_csv

    setting = Setting(dataset=args.label_dataset or Path(args.prepared).name, split=args.label_split or args.benchmark,
                      benchmark=args.benchmark, orientation=args.orientation, variant=args.variant,
                      aerial_stage1=args.aerial_stage1, aerial_stage2=args.aerial_stage2,
                      pose_only=args.pose_only)
    per_query = {} if args.per_query else None
    rows = evaluate(config, Path(args.prepared), setting, Path(args.stage1),
                    Path(args.stage2) if args.stage2 else None, per_query=per_query)
    if args.per_query:
        write_csv(per_query_frame(per_query), args.per_query, float_format="%.4f")
    write_csv(rows, args.out, float_format="%.4f")
    print(rows.to_string(index=False))


@command("localize")
def _localize(args: argparse.Namespace, config: dict) -> None:
    import pandas as pd
    from tabulate import tabulate

    from cbev.config import pose_temperature
    from cbev.inference import load_model, model_info, resolve_device
    from cbev.io import write_csv
    from cbev.localize import csv_aerials, load_panorama, localize, vigor_aerials

    info = model_info(args.model)
    if info["stage"] != "stage2":
        raise DataError(f"a {info['stage']} model cannot localise; give a stage-2 (C-BEV) model.pt", path=args.model)
    sizes = config["prepare"]["sizes"][info["dataset"]]
    aerials = (csv_aerials(args.aerial_csv) if args.aerial_csv else []) + vigor_aerials(args.aerial or [])
    if not aerials:
        raise ConfigError("give aerial images (--aerial, VIGOR-named) or a list of them (--aerial-csv)",
                          key="aerial")
    device = resolve_device(config["device"])
    pano = load_panorama(args.pano, tuple(sizes["pano_size"]), sizes.get("pano_band_deg"))
    results = localize(load_model(args.model, device), pano, aerials, sizes, args.heading, device,
                       pose_temperature(config))
    table = pd.DataFrame([{"aerial": str(r.aerial.path), "probability": r.probability, "score": r.score,
                           "lat": r.lat, "lon": r.lon, "heading_deg": r.heading_deg, "east_m": r.east_m,
                           "north_m": r.north_m} for r in results])
    print(tabulate(table, headers="keys", tablefmt="github", showindex=False,
                   floatfmt=("", ".4f", ".3f", ".7f", ".7f", ".1f", ".2f", ".2f")))
    if args.out_csv:
        write_csv(table, args.out_csv, float_format="%.8f")
    if args.out_png:
        from cbev.report.figures.localization import draw_localization
        from cbev.report.figures.output import save_figure

        png, pdf = save_figure(draw_localization(pano, results, args.top), args.out_png)
        print(f"wrote {png} and {pdf}")


@command("compare")
def _compare(args: argparse.Namespace, config: dict) -> int:
    from cbev.report import compare

    if args.check:
        # The verdict of a written report (the workflow's `compare` rule): exit 1 if anything fails.
        report = compare.read_report(args.check)
        print(f"{compare.summary_line(report)} (see {Path(args.check).with_suffix('.md')})", file=sys.stderr)
        return 1 if compare.report_failed(report) else 0
    for name in ("results", "out_md", "out_csv"):
        if not getattr(args, name):
            raise CbevError("required unless --check is given", key="--" + name.replace("_", "-"))
    flavour = args.flavour or config["flavour"]
    reference = args.expected or compare.default_reference(flavour)
    spread = args.spread or (compare.spread_reference(flavour) if config["compare"].get("spread_sd") is not None
                             else None)
    result = compare.compare_results(compare.read_result_files(args.results), reference, config["compare"],
                                     spread)
    compare.write_report(result, args.out_md, args.out_csv)  # written whatever the verdict
    print(result.summary(), file=sys.stderr if result.failed else sys.stdout)
    return 1 if result.failed and not args.exit_zero else 0


@command("claims")
def _claims(args: argparse.Namespace, config: dict) -> None:
    from cbev.report import claims

    frame = claims.write_claims(claims.read_claim_inputs(args.results), config["claims"], args.out_md,
                                args.out_csv)
    print(claims.summary_line(frame))


@command("baselines")
def _baselines(args: argparse.Namespace, config: dict) -> None:
    from cbev.report import baselines
    from cbev.report.training_logs import read_training_logs

    frame = baselines.write_baselines(read_training_logs(args.logs), config["claims"]["fair_baseline"],
                                      args.out_md, args.out_csv)
    print(baselines.summary_line(frame))


@command("update-expected")
def _update_expected(args: argparse.Namespace, config: dict) -> None:
    from cbev.report import compare

    flavour = args.flavour or config["flavour"]
    out = Path(args.out) if args.out else compare.default_reference(flavour)
    rows = compare.write_expected(compare.read_result_files(args.results), flavour, out)
    print(f"{out}: {len(rows)} expected rows of flavour {flavour}")


@command("config-doc")
def _config_doc(args: argparse.Namespace, config: dict) -> None:
    from cbev.config import checkout_path, load_config, load_schema
    from cbev.io import write_text
    from cbev.report.config_doc import render_config_doc

    text = render_config_doc(load_schema(), load_config(), load_config([checkout_path("config/paper.yaml")]))
    if args.out is None:
        print(text, end="")
    else:
        write_text(args.out, text)
        print(f"{args.out}: every configuration key")


@command("conda-env")
def _conda_env(args: argparse.Namespace, config: dict) -> None:
    from cbev.conda_env import render
    from cbev.io import write_text

    write_text(args.out, render(args.lock))
    print(f"{args.out}: the conda environment of {args.lock}")


def _report_outputs(parser: argparse.ArgumentParser, row: str) -> None:
    """--out-md and --out-csv of a report with one row per `row` (claims, baselines)."""
    parser.add_argument("--out-md", required=True, help=f"the report (summary line, then one row per {row})")
    parser.add_argument("--out-csv", required=True, help="the same rows as CSV, machine-readable")


def build_parser() -> argparse.ArgumentParser:
    from cbev.data.registry import names
    from cbev.report.table_specs import TABLES

    dataset_names = names()
    parser = argparse.ArgumentParser(prog="cbev", description=__doc__.splitlines()[0])
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", action="append", default=[], metavar="YAML",
                        help="config overlay merged on top of config/config.yaml (repeatable)")
    common.add_argument("--config-json", default=None, metavar="JSON",
                        help="config overlay as a JSON string (what the workflow passes)")
    common.add_argument("--threads", type=int, default=None, help="CPU threads for torch and image work")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("check-config", parents=[common], help="validate the configuration and exit")
    p = sub.add_parser("synth", parents=[common], help="write one synthetic dataset in its real format")
    p.add_argument("--dataset", required=True, choices=dataset_names)
    p.add_argument("--out", required=True)
    p = sub.add_parser("prepare", parents=[common], help="validate a dataset and write its prepared arrays")
    p.add_argument("--dataset", required=True, choices=dataset_names)
    p.add_argument("--out", required=True)
    p = sub.add_parser("array-digests", parents=[common],
                       help="SHA-256 of a prepared dataset's aerial arrays -> JSON (are they identical?)")
    p.add_argument("--prepared", required=True, help="a prepared dataset folder, e.g. data/prepared/cvact")
    p.add_argument("--out", required=True, help="the JSON file")
    p = sub.add_parser("train", parents=[common], help="train stage 1 (baseline) or stage 2 (C-BEV)")
    p.add_argument("stage", choices=["stage1", "stage2"])
    p.add_argument("--prepared", required=True, help="a prepared dataset folder, e.g. data/prepared/vigor")
    p.add_argument("--benchmark", required=True, help="same / cross (VIGOR), main (CVUSA), val / test (CVACT)")
    p.add_argument("--orientation", required=True, choices=["known", "unknown"])
    p.add_argument("--out", required=True, help="output folder (model.pt, log.csv, checkpoints/)")
    p.add_argument("--aerial", default=None, choices=["aerial_stage1", "aerial_stage2", "aerial_cross"],
                   help="aerial array to train on (default: the stage's own)")
    p.add_argument("--mining-model", default=None, help="stage-1 model.pt whose embeddings mine stage-2 negatives")
    p.add_argument("--init-model", default=None, help="model.pt of the same stage whose weights start the training")
    p.add_argument("--pretrained-model", default=None,
                   help="model.pt of the same stage, trained on other data, whose fitting tensors start the training")
    sub.add_parser("doctor", parents=[common],
                   help="device, driver, kernel compiler, weights and dataset roots of a config: OK / problem per line")
    p = sub.add_parser("fetch-weights", parents=[common],
                       help="download the configured timm weights into model.backbone.weights_dir (needs network)")
    p.add_argument("--out", default=None, help="the weights file (default: <weights_dir>/<name>.pth)")
    p = sub.add_parser("evaluate", parents=[common], help="retrieval, reranking and pose errors -> result CSV")
    p.add_argument("--prepared", required=True, help="the test dataset's prepared folder")
    p.add_argument("--benchmark", required=True)
    p.add_argument("--orientation", required=True, choices=["known", "unknown"])
    p.add_argument("--stage1", required=True, help="stage-1 model.pt")
    p.add_argument("--stage2", default=None, help="stage-2 model.pt (omit for the baseline alone)")
    p.add_argument("--variant", default="")
    p.add_argument("--label-dataset", default=None, help="dataset label of the rows (e.g. cvusa->cvact)")
    p.add_argument("--label-split", default=None)
    p.add_argument("--aerial-stage1", default="aerial_stage1")
    p.add_argument("--aerial-stage2", default="aerial_stage2")
    p.add_argument("--pose-only", action="store_true",
                   help="only the pose errors on matching pairs (what Table 7 reports): no retrieval or reranking")
    p.add_argument("--out", required=True)
    p.add_argument("--per-query", default=None, metavar="CSV",
                   help="also write one row per test query here: its city, the rank of its positive (baseline, "
                        "C-BEV with and without the prior) and its pose errors")
    p = sub.add_parser("collect", parents=[common], help="concatenate result CSVs into one")
    p.add_argument("inputs", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--markdown", default=None, help="also write the rows as one Markdown table of metrics here")
    p = sub.add_parser("table5", parents=[common], help="aerial side lengths per split (Table 5) as result rows")
    p.add_argument("--prepared", nargs="+", required=True, metavar="NAME=DIR")
    p.add_argument("--out", required=True)
    p = sub.add_parser("render-table", parents=[common], help="render table N (Markdown and LaTeX)")
    p.add_argument("number", type=int, choices=sorted(TABLES))
    p.add_argument("--results", nargs="*", default=[])
    p.add_argument("--out-dir", required=True)
    p = sub.add_parser("sample-figure", parents=[common], help="PNG of aerial + panorama pairs, camera marked")
    p.add_argument("--root", required=True, help="a VIGOR-format dataset root")
    p.add_argument("--out", required=True)
    p.add_argument("-n", type=int, default=4)
    from cbev.report.figures import FIGURES

    p = sub.add_parser("figure", parents=[common],
                       help="draw one of the paper's figures (or the training curves) as PNG and PDF")
    p.add_argument("name", choices=FIGURES)
    p.add_argument("--out", required=True, help="the PNG path (figures/<name>.png); the PDF goes beside it")
    p.add_argument("--published", default=None, help="published numbers (summary_bars; default results/published.csv)")
    p.add_argument("--results", nargs="*", default=[], help="our result CSVs (summary_bars); missing ones are skipped")
    p.add_argument("--prepared", nargs="*", default=[], metavar="[NAME=]DIR",
                   help="prepared folders: NAME=DIR per dataset (dataset_maps) or one VIGOR folder")
    p.add_argument("--stage1", default=None, help="stage-1 model.pt (reranking_examples)")
    p.add_argument("--stage2", default=None, help="stage-2 model.pt (reranking_examples, pose_maps, bev_illustration)")
    p.add_argument("--benchmark", default="same", help="test benchmark of the model figures")
    p.add_argument("--orientation", default="unknown", choices=["known", "unknown"])
    p.add_argument("-n", type=int, default=None, help="queries shown (default: 4 reranking rows, 6 pose maps)")
    p.add_argument("--logs", nargs="*", default=[], metavar="LOG_CSV",
                   help="the trainings' log.csv files (training_curves; results/models/<setting>/<orientation>/"
                        "<stage>/<variant>/seed<N>/log.csv)")
    p = sub.add_parser("localize", parents=[common],
                       help="a panorama against aerial images with a trained C-BEV model: lat / lon, heading, score")
    p.add_argument("--model", required=True, help="a stage-2 model.pt (results/models/.../stage2/.../model.pt)")
    p.add_argument("--pano", required=True, help="the street-view panorama (equirectangular, as the model's data)")
    p.add_argument("--aerial", nargs="*", default=[], help="aerial images named as VIGOR's: satellite_<lat>_<lon>.png")
    p.add_argument("--aerial-csv", default=None, help="a CSV of aerials: path, lat, lon, side_m")
    p.add_argument("--heading", type=float, default=None,
                   help="the camera's heading, degrees clockwise from north (needed by known-orientation models)")
    p.add_argument("--out-csv", default=None, help="write the poses here, best aerial first")
    p.add_argument("--out-png", default=None, help="draw the pose probability over the best aerials here (+ PDF)")
    p.add_argument("--top", type=int, default=3, help="aerials drawn in the PNG")
    p = sub.add_parser("compare", parents=[common],
                       help="our results against the expected or the paper's numbers (exit 1 unless all PASS)")
    p.add_argument("--results", nargs="+", default=[], help="result CSVs (results/data/table*.csv)")
    p.add_argument("--expected", default=None, help="reference CSV (default: results/published.csv for "
                   "flavour paper, else tests/expected/<flavour>.csv)")
    p.add_argument("--flavour", default=None, help="picks the default --expected (default: the config's flavour)")
    p.add_argument("--spread", default=None, metavar="SEEDS_CSV",
                   help="seeds file for compare.spread_sd (default: tests/expected/<flavour>_seeds.csv)")
    p.add_argument("--out-md", default=None, help="the report (summary line, then non-PASS rows first)")
    p.add_argument("--out-csv", default=None, help="the same rows as CSV, with the cells' key fields")
    p.add_argument("--exit-zero", action="store_true", help="exit 0 when the comparison fails (errors still 2)")
    p.add_argument("--check", default=None, metavar="REPORT_CSV",
                   help="only read a written compare.csv: exit 1 if anything in it fails")
    p = sub.add_parser("claims", parents=[common],
                       help="the paper's claims against our results: HOLDS, FAILS or N/A each")
    p.add_argument("--results", nargs="+", required=True,
                   help="result CSVs (results/data/table*.csv; with several seeds also the per-seed "
                        "results/eval/.../seedN.csv)")
    _report_outputs(p, "claim")
    p = sub.add_parser("baselines", parents=[common],
                       help="has each stage-1 training (the baseline) stopped rising? STOPPED, RISING or N/A each")
    p.add_argument("--logs", nargs="+", required=True,
                   help="the stage-1 trainings' log.csv files (results/models/<setting>/<orientation>/stage1/"
                        "<variant>/seed<N>/log.csv)")
    _report_outputs(p, "training")
    p = sub.add_parser("config-doc", parents=[common],
                       help="the reference of every configuration key (config/README.md) from the schema")
    p.add_argument("--out", default=None, help="write it here (default: print it)")
    p = sub.add_parser("conda-env", parents=[common],
                       help="write the workflow's conda environment file from environment.lock")
    p.add_argument("--lock", default="environment.lock")
    p.add_argument("--out", default="workflow/envs/cbev.yaml")
    p = sub.add_parser("update-expected", parents=[common],
                       help="rewrite tests/expected/<flavour>.csv from the current results")
    p.add_argument("--results", nargs="+", required=True)
    p.add_argument("--flavour", default=None, help="default: the config's flavour")
    p.add_argument("--out", default=None, help="default: tests/expected/<flavour>.csv")
    return parser


class Terminated(BaseException):
    """SIGTERM (a SLURM time-out, `kill`): unwinds like an exception so that every `finally` runs
    and no temporary file is left behind."""


def _terminate(signum, frame) -> None:
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread (an embedding application): leave signals alone
        previous = None
    try:
        from cbev.config import load_config

        overlay = json.loads(args.config_json) if args.config_json else None
        config = load_config(args.config, overrides=overlay, consistency=overlay is None)
        if args.command in TORCH_COMMANDS:  # importing torch costs seconds: only where it is used
            _prepare_torch(args.threads)
        status = COMMANDS[args.command](args, config)
    except CbevError as exc:
        print(f"cbev {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"cbev {args.command}: terminated (SIGTERM); partial outputs removed", file=sys.stderr)
        return 128 + signal.SIGTERM
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return status or 0


if __name__ == "__main__":
    sys.exit(main())
