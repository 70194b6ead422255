# Reporting: result rows -> tables (Markdown, LaTeX) and figures.


rule side_lengths:
    input:
        expand(f"{PREPARED}/{{dataset}}/references.csv", dataset=DATASETS),
    output:
        "results/data/table5.csv",
    params:
        prepared=" ".join(f"{d}={PREPARED}/{d}" for d in DATASETS),
        cfg=cfg_json("seed", "datasets"),
    log:
        "logs/side_lengths.log",
    conda:
        ENV
    shell:
        "python -m cbev table5 --prepared {params.prepared} --out {output} "
        "--config-json {params.cfg:q} 2>&1 | tee {log}"


rule render_table:
    input:
        results="results/data/table{number}.csv",
        published="results/published.csv",
    output:
        md="tables/table{number}.md",
        tex="tables/table{number}.tex",
    log:
        "logs/render_table{number}.log",
    conda:
        ENV
    shell:
        "python -m cbev render-table {wildcards.number} --results {input.results} "
        "--out-dir tables 2>&1 | tee {log}"


rule sample_figure:
    input:
        synthetic_folder("vigor"),
    output:
        report("figures/vigor_samples.png", caption="../report/vigor_samples.rst", category="Data"),
    params:
        root=lambda wc: dataset_root("vigor"),
        cfg=cfg_json("seed"),
    log:
        "logs/sample_figure.log",
    conda:
        ENV
    shell:
        "python -m cbev sample-figure --root {params.root} --out {output} "
        "--config-json {params.cfg:q} 2>&1 | tee {log}"


rule table5:
    input:
        "tables/table5.md",
        "tables/table5.tex",


rule figures:
    input:
        "figures/vigor_samples.png",


rule tables:
    input:
        rules.table5.input,
        rules.figures.input,
