# Training: stage 1 (the baseline) and stage 2 (C-BEV) for every setting and variant of the grid.


rule train:
    input:
        prepared=lambda wc: prepared_inputs(split_setting(wc.train)[0]),
        mining=mining_model,
        init=init_model,
        pretrained=pretrained_model,
        weights=backbone_weights,
    output:
        model="results/models/{train}/{orientation}/{stage}/{variant}/seed{seed}/model.pt",
        log_csv="results/models/{train}/{orientation}/{stage}/{variant}/seed{seed}/log.csv",
    log:
        "logs/train/{train}_{orientation}_{stage}_{variant}_seed{seed}.log",
    benchmark:
        "results/benchmarks/train_{train}_{orientation}_{stage}_{variant}_seed{seed}.tsv"
    priority: train_priority
    conda:
        ENV
    threads: 1
    resources:
        gpu=launcher_gpus(),
        mem_mb=16000,
        runtime=1440,
    params:
        prepared=lambda wc: f"{PREPARED}/{split_setting(wc.train)[0]}",
        benchmark=lambda wc: split_setting(wc.train)[1],
        out=lambda wc, output: str(Path(output.model).parent),
        aerial=lambda wc: aerial_arrays(wc.variant)[0 if wc.stage == "stage1" else 1],
        mining=lambda wc, input: f"--mining-model {shlex.quote(input.mining)}" if input.mining else "",
        init=lambda wc, input: f"--init-model {shlex.quote(input.init)}" if input.init else "",
        pretrained=lambda wc, input: f"--pretrained-model {shlex.quote(input.pretrained)}" if input.pretrained else "",
        cfg=lambda wc: variant_config_json(wc.variant, wc.stage, wc.seed),
        launcher=config["train"]["launcher"],
    shell:
        "{params.launcher} -m cbev train {wildcards.stage} --prepared {params.prepared:q} "
        "--benchmark {params.benchmark} --orientation {wildcards.orientation} --out {params.out:q} "
        "--aerial {params.aerial} {params.mining} {params.init} {params.pretrained} --threads {threads} --config-json {params.cfg:q} "
        "> {log:q} 2>&1"
