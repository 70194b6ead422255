# Data: the synthetic world (when a dataset root is null) and one preprocessing job per dataset.


rule synthesize:
    output:
        directory(f"{DATA}/synthetic/{{dataset}}"),
    log:
        "logs/synthesize_{dataset}.log",
    benchmark:
        "results/benchmarks/synthesize_{dataset}.tsv"
    # every training of its dataset waits for it (priorities do not pass to a job's inputs)
    priority: AHEAD_OF_TRAINING
    conda:
        ENV
    params:
        cfg=cfg_json("synthetic"),
    shell:
        "python -m cbev synth --dataset {wildcards.dataset} --out {output:q} "
        "--config-json {params.cfg:q} 2>&1 | tee {log:q}"


rule prepare_dataset:
    input:
        synthetic_source,
    output:
        queries=f"{PREPARED}/{{dataset}}/queries.csv",
        references=f"{PREPARED}/{{dataset}}/references.csv",
        arrays=expand(f"{PREPARED}/{{{{dataset}}}}/{{name}}.npy", name=ARRAY_NAMES),
    log:
        "logs/prepare_{dataset}.log",
    benchmark:
        "results/benchmarks/prepare_{dataset}.tsv"
    # short, and every training of its dataset waits for it
    priority: AHEAD_OF_TRAINING
    conda:
        ENV
    threads: prepare_threads
    resources:
        mem_mb=8000,
        runtime=240,
    params:
        out=lambda wc: f"{PREPARED}/{wc.dataset}",
        cfg=cfg_json("seed", "data_dir", "datasets", "prepare"),
    shell:
        "python -m cbev prepare --dataset {wildcards.dataset} --out {params.out:q} "
        "--threads {threads} --config-json {params.cfg:q} 2>&1 | tee {log:q}"


# Whether a dataset's aerial arrays are byte-identical (see metric_chain_is_default): the DAG of Table 6's
# metric-size chain is settled once the dataset is prepared.
checkpoint aerial_digests:
    input:
        lambda wc: [prepared(wc.dataset, f"{a}.npy") for a in AERIAL_ARRAYS],
    output:
        "results/data/aerial_digests/{dataset}.json",
    log:
        "logs/aerial_digests_{dataset}.log",
    priority: AHEAD_OF_TRAINING
    conda:
        ENV
    params:
        prepared=lambda wc: f"{PREPARED}/{wc.dataset}",
    shell:
        "python -m cbev array-digests --prepared {params.prepared:q} --out {output:q} > {log:q} 2>&1"


rule prepare:
    input:
        expand(f"{PREPARED}/{{dataset}}/references.csv", dataset=DATASETS),
