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


rule prepare:
    input:
        expand(f"{PREPARED}/{{dataset}}/references.csv", dataset=DATASETS),
