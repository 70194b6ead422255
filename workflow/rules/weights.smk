# Pretrained backbone weights for offline compute nodes: fetched once on the submit host (a local rule,
# where there is network) into model.backbone.weights_dir; every training then loads that file.


rule fetch_weights:
    output:
        f"{config['model']['backbone'].get('weights_dir') or 'weights'}/{{name}}.pth",
    log:
        "logs/fetch_weights_{name}.log",
    localrule: True
    conda:
        ENV
    params:
        cfg=cfg_json("model"),
    shell:
        "python -m cbev fetch-weights --out {output:q} --config-json {params.cfg:q} > {log:q} 2>&1"


rule weights:
    input:
        backbone_weights,
    localrule: True
