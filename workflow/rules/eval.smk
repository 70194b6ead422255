# Evaluation: stage-1 retrieval, C-BEV reranking and pose errors, one result CSV per job.


rule evaluate:
    input:
        prepared=lambda wc: prepared_inputs(split_setting(wc.test)[0]),
        stage1=lambda wc: model_path(wc.train, wc.orientation, "stage1", wc.variant, wc.seed),
        stage2=stage2_model,
    output:
        "results/eval/{test}/{orientation}/{train}/{variant}/seed{seed}.csv",
    log:
        "logs/eval/{test}_{orientation}_{train}_{variant}_seed{seed}.log",
    benchmark:
        "results/benchmarks/eval_{test}_{orientation}_{train}_{variant}_seed{seed}.tsv"
    conda:
        ENV
    threads: 1
    resources:
        gpu=1,
        mem_mb=eval_mem_mb,
        runtime=240,
    params:
        prepared=lambda wc: f"{PREPARED}/{split_setting(wc.test)[0]}",
        benchmark=lambda wc: split_setting(wc.test)[1],
        labels=lambda wc: result_labels(wc.train, wc.test),
        aerial=lambda wc: aerial_arrays(wc.variant),
        variant=lambda wc: "" if wc.variant == "default" else wc.variant,
        pose_only=lambda wc: "--pose-only" if pose_only(wc.variant) else "",
        stage2=lambda wc, input: f"--stage2 {shlex.quote(input.stage2)}" if input.stage2 else "",
        cfg=lambda wc: variant_config_json(wc.variant, "stage2", wc.seed, evaluation=True),
    shell:
        "python -m cbev evaluate --prepared {params.prepared:q} --benchmark {params.benchmark} "
        "--orientation {wildcards.orientation} --stage1 {input.stage1:q} {params.stage2} "
        "--variant={params.variant} {params.labels} --aerial-stage1 {params.aerial[0]} "
        "--aerial-stage2 {params.aerial[1]} {params.pose_only} --threads {threads} --config-json {params.cfg:q} "
        "--out {output:q} > {log:q} 2>&1"


rule collect_table:
    input:
        lambda wc: table_eval_csvs(int(wc.number)),
    output:
        "results/data/table{number}.csv",
    log:
        "logs/collect_table{number}.log",
    wildcard_constraints:
        number="|".join(map(str, EVALUATED_TABLES)),
    conda:
        ENV
    shell:
        "python -m cbev collect {input:q} --out {output:q} > {log:q} 2>&1"


# `snakemake unseen_cities` (not part of `tables`): the cross-area models on cities no training saw, the
# pretraining world's test-style cities. The split's own validation holds out blocks of the training
# cities, so it cannot judge a cross-area choice; this can (validation only: no table reads it).
rule evaluate_unseen_cities:
    input:
        prepared=unseen_city_inputs,
        stage1=lambda wc: model_path("vigor-cross", wc.orientation, "stage1", "default", wc.seed),
        stage2=lambda wc: model_path("vigor-cross", wc.orientation, "stage2", "default", wc.seed),
    output:
        "results/validation/unseen_cities/{orientation}/seed{seed}.csv",
    log:
        "logs/validation/unseen_cities_{orientation}_seed{seed}.log",
    benchmark:
        "results/benchmarks/validation_unseen_cities_{orientation}_seed{seed}.tsv"
    conda:
        ENV
    threads: 1
    resources:
        gpu=1,
        mem_mb=16000,
        runtime=240,
    params:
        prepared=f"{PRETRAIN}/prepared/vigor",
        cfg=lambda wc: variant_config_json("default", "stage2", wc.seed, evaluation=True),
    shell:
        "python -m cbev evaluate --prepared {params.prepared:q} --benchmark cross "
        "--orientation {wildcards.orientation} --stage1 {input.stage1:q} --stage2 {input.stage2:q} "
        "--label-dataset vigor --label-split cross-unseen --threads {threads} --config-json {params.cfg:q} "
        "--out {output:q} > {log:q} 2>&1"


rule unseen_cities:
    input:
        expand("results/validation/unseen_cities/{orientation}/seed{seed}.csv", orientation=ORIENTATIONS, seed=SEEDS),
    output:
        csv="results/data/unseen_cities.csv",
        md="tables/unseen_cities.md",
    log:
        "logs/validation/unseen_cities.log",
    conda:
        ENV
    shell:
        "python -m cbev collect {input:q} --out {output.csv:q} --markdown {output.md:q} > {log:q} 2>&1"
