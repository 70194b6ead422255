"""Runtime of the pipeline beside the paper's: encoders, matching per candidate, retrieval, training, the
scalability estimate, and (with --rule-benchmarks) the default run's wall time per rule.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_runtime.py --quick          # seconds, reduced sizes
    .venv/bin/python benchmarks/bench_runtime.py --out-dir results/bench --markdown tables/runtime.md
    .venv/bin/python benchmarks/bench_runtime.py --from-csv results/bench --rule-benchmarks results/benchmarks \
        --markdown tables/runtime.md                                                 # re-render only

Prints the Markdown table; --out-dir writes runtime.csv, matching.csv and machine.csv there, --markdown the
table. What is measured and how: cbev/bench/runtime.py. The machine may be shared: compare ratios measured
in the same run, not times across runs.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# Threads that sleep at OpenMP barriers instead of spinning (libgomp's default) keep the many small GEMMs
# of matching from stalling for whole scheduler slices on shared cores (as in bench_matching.py); it only
# takes effect when set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from cbev.bench import runtime  # noqa: E402
from cbev.io import write_text  # noqa: E402
from cbev.malloc import keep_freed_memory  # noqa: E402
from cbev.device import resolve_device  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="reduced sizes (synthetic model, k = 10, small retrieval)")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--threads", type=int, default=2, help="torch threads on the CPU")
    parser.add_argument("--repeat", type=int, help="repeats of every timing (default: per device and mode)")
    parser.add_argument("--scale", type=float, help="fraction of VIGOR's queries for retrieval (CPU default 0.01)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out-dir", help="write runtime.csv, matching.csv, machine.csv here")
    parser.add_argument("--markdown", help="write the Markdown table here (e.g. tables/runtime.md)")
    parser.add_argument("--rule-benchmarks", default="results/benchmarks",
                        help="Snakemake benchmark files of the default run (absent: said in the table)")
    parser.add_argument("--from-csv", metavar="DIR", help="render the CSVs of an earlier run, measure nothing")
    args = parser.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        parser.error("--repeat must be >= 1")
    if args.scale is not None and not 0 < args.scale <= 1:
        parser.error("--scale must be in (0, 1]")

    if args.from_csv:
        results = runtime.read_results(args.from_csv)
    else:
        keep_freed_memory()  # large temporaries would page-fault afresh on every call
        torch.set_num_threads(args.threads)
        overrides = {"seed": args.seed}
        if args.repeat is not None:
            overrides.update(repeat=args.repeat, encoder_repeat=args.repeat, matching_repeat=args.repeat)
        if args.scale is not None:
            overrides["retrieval_scale"] = args.scale
        settings = runtime.settings_for(resolve_device(args.device), args.quick, **overrides)
        results = runtime.run(settings, progress=lambda msg: print(msg, file=sys.stderr, flush=True))
        if args.out_dir:
            runtime.write_results(results, args.out_dir)
    rule_times = runtime.rule_wall_times(args.rule_benchmarks)
    text = runtime.render_markdown(results, rule_times, args.rule_benchmarks)
    print(text)
    if args.markdown:
        write_text(args.markdown, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
