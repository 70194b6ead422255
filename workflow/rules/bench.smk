# Runtime benchmark (`snakemake bench`): encoders, matching, retrieval and training speed on this
# machine beside the paper's H100 numbers, the paper's scalability estimate recomputed, and the
# default run's wall time per rule (results/benchmarks/*.tsv, read when present: not an input, so
# the benchmark never waits for the default run). The smoke flavour measures at reduced sizes (--quick).

BENCH_DIR = "results/bench"
BENCH_CSVS = expand(f"{BENCH_DIR}/{{name}}.csv", name=["runtime", "matching", "machine"])


rule bench_runtime:
    output:
        BENCH_CSVS,
    log:
        "logs/bench_runtime.log",
    benchmark:
        "results/benchmarks/bench_runtime.tsv"
    conda:
        ENV
    threads: 2
    resources:
        gpu=1,
        mem_mb=16000,
        runtime=60,
    params:
        out=lambda wc: BENCH_DIR,
        device=lambda wc: config["device"],
        quick=lambda wc: "--quick" if config["flavour"] == "smoke" else "",
    shell:
        "python benchmarks/bench_runtime.py --device {params.device} --threads {threads} {params.quick} "
        "--out-dir {params.out:q} > {log:q} 2>&1"


rule bench_table:
    input:
        BENCH_CSVS,
    output:
        "tables/runtime.md",
    log:
        "logs/bench_table.log",
    localrule: True
    conda:
        ENV
    params:
        results=lambda wc: BENCH_DIR,
        rule_benchmarks=lambda wc: "results/benchmarks",
    shell:
        "python benchmarks/bench_runtime.py --from-csv {params.results:q} --rule-benchmarks {params.rule_benchmarks:q} "
        "--markdown {output:q} > {log:q} 2>&1"


rule bench:
    input:
        rules.bench_table.output,
        BENCH_CSVS,
