# Pretraining: one model per stage trained on a world of its own, whose weights start every training of
# that stage (config `pretrain`; the synthetic stand-in for the paper's ImageNet-pretrained ConvNeXt).


rule synthesize_pretrain_world:
    output:
        directory(f"{PRETRAIN}/synthetic/vigor"),
    log:
        "logs/pretrain_synthesize.log",
    benchmark:
        "results/benchmarks/pretrain_synthesize.tsv"
    # the head of the run's longest chain (world, pretraining, every C-BEV training): first of all
    priority: AHEAD_OF_TRAINING + 1
    conda:
        ENV
    params:
        cfg=pretrain_config_json("stage1", ("synthetic",)),
    shell:
        "python -m cbev synth --dataset vigor --out {output:q} --config-json {params.cfg:q} > {log:q} 2>&1"


rule prepare_pretrain_world:
    input:
        f"{PRETRAIN}/synthetic/vigor",
    output:
        queries=f"{PRETRAIN}/prepared/vigor/queries.csv",
        references=f"{PRETRAIN}/prepared/vigor/references.csv",
        arrays=expand(f"{PRETRAIN}/prepared/vigor/{{name}}.npy", name=ARRAY_NAMES),
    log:
        "logs/pretrain_prepare.log",
    benchmark:
        "results/benchmarks/pretrain_prepare.tsv"
    priority: AHEAD_OF_TRAINING
    conda:
        ENV
    threads: 1  # seconds of work: see prepare_threads
    resources:
        mem_mb=8000,
        runtime=240,
    params:
        out=lambda wc, output: str(Path(output.queries).parent),
        cfg=pretrain_config_json("stage1", ("seed", "data_dir", "datasets", "prepare")),
    shell:
        "python -m cbev prepare --dataset vigor --out {params.out:q} --threads {threads} "
        "--config-json {params.cfg:q} > {log:q} 2>&1"


rule pretrain:
    input:
        queries=rules.prepare_pretrain_world.output.queries,
        rest=rules.prepare_pretrain_world.output,
        weights=backbone_weights,
    output:
        model="results/pretrain/{stage}/model.pt",
        log_csv="results/pretrain/{stage}/log.csv",
    log:
        "logs/pretrain_{stage}.log",
    benchmark:
        "results/benchmarks/pretrain_{stage}.tsv"
    priority: AHEAD_OF_TRAINING
    conda:
        ENV
    threads: 1
    resources:
        gpu=launcher_gpus(),
        mem_mb=16000,
        runtime=1440,
    params:
        prepared=lambda wc, input: str(Path(input.queries).parent),
        benchmark=config["pretrain"]["benchmark"],
        out=lambda wc, output: str(Path(output.model).parent),
        aerial=lambda wc: "aerial_stage1" if wc.stage == "stage1" else "aerial_stage2",
        cfg=lambda wc: pretrain_config_json(wc.stage),
        launcher=config["train"]["launcher"],
    shell:
        "{params.launcher} -m cbev train {wildcards.stage} --prepared {params.prepared:q} "
        "--benchmark {params.benchmark} --orientation known --out {params.out:q} --aerial {params.aerial} "
        "--threads {threads} --config-json {params.cfg:q} > {log:q} 2>&1"
