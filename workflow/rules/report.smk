# Reporting: result rows -> tables (Markdown, LaTeX), the comparison, and figures.


rule side_lengths:
    input:
        expand(f"{PREPARED}/{{dataset}}/references.csv", dataset=DATASETS),
    output:
        "results/data/table5.csv",
    log:
        "logs/side_lengths.log",
    conda:
        ENV
    params:
        prepared=[f"{d}={PREPARED}/{d}" for d in DATASETS],  # one quoted argument each
        cfg=cfg_json("flavour", "seed", "datasets"),
    shell:
        "python -m cbev table5 --prepared {params.prepared:q} --out {output:q} "
        "--config-json {params.cfg:q} > {log:q} 2>&1"


rule render_table:
    input:
        results="results/data/table{number}.csv",
        published="results/published.csv",
    output:
        md=report("tables/table{number}.md", category="Tables"),
        tex="tables/table{number}.tex",
        compare=report("tables/table{number}_compare.md", category="Tables vs paper"),
    log:
        "logs/render_table{number}.log",
    conda:
        ENV
    shell:
        "python -m cbev render-table {wildcards.number} --results {input.results:q} " "--out-dir tables > {log:q} 2>&1"


rule sample_figure:
    input:
        synthetic_folder("vigor"),
    output:
        report("figures/vigor_samples.png", caption="../report/vigor_samples.rst", category="Figures"),
    log:
        "logs/sample_figure.log",
    conda:
        ENV
    params:
        root=lambda wc: dataset_root("vigor"),
        cfg=cfg_json("seed"),
    shell:
        "python -m cbev sample-figure --root {params.root:q} --out {output:q} "
        "--config-json {params.cfg:q} > {log:q} 2>&1"


rule table1:
    input:
        "tables/table1.md",
        "tables/table1.tex",


rule table2:
    input:
        "tables/table2.md",
        "tables/table2.tex",


rule table3:
    input:
        "tables/table3.md",
        "tables/table3.tex",


rule table4:
    input:
        "tables/table4.md",
        "tables/table4.tex",


rule table5:
    input:
        "tables/table5.md",
        "tables/table5.tex",


rule table6:
    input:
        "tables/table6.md",
        "tables/table6.tex",


rule table7:
    input:
        "tables/table7.md",
        "tables/table7.tex",


rule ablation_stride:
    input:
        [p for j in EVALS[EVALS.table == 3].itertuples() for p in eval_csvs(j)],


rule ablation_prior:
    input:
        [p for j in table_evaluations(config, 3)[lambda d: d.variant == "default"].itertuples() for p in eval_csvs(j)],


rule ablation_k:
    input:
        rules.ablation_prior.input,


rule ablation_boundary:
    input:
        [p for j in EVALS[EVALS.table == 7].itertuples() for p in eval_csvs(j)],


rule ablation_pixel_size:
    input:
        [p for j in EVALS[EVALS.table == 6].itertuples() for p in eval_csvs(j)],


rule figures:
    input:
        "figures/vigor_samples.png",
        FIGURE_FILES,
        TRAINING_CURVE_FILES,


rule tables:
    input:
        expand("tables/table{n}.{ext}", n=sorted(TABLES), ext=["md", "tex"]),
        "tables/claims.md",
        "tables/baselines.md",
        rules.figures.input,


# What `compare` checks against: the paper's numbers for real data, else the committed expected
# numbers of this flavour (a missing file is an error; `snakemake update_expected` writes it).
COMPARE_REFERENCE = (
    "results/published.csv" if config["flavour"] == "paper" else f"tests/expected/{config['flavour']}.csv"
)
RESULT_TABLES = expand("results/data/table{n}.csv", n=sorted(TABLES))
# compare.spread_sd set: the seeds file whose spread makes a cell SPREAD instead of FAIL (cbev/report/compare.py);
# the paper's numbers have no seeds.
COMPARE_SPREAD = (
    [str(spread_reference(config["flavour"]))]
    if config["compare"].get("spread_sd") is not None and config["flavour"] != "paper"
    else []
)


# `snakemake compare` = compare_report + compare. Snakemake deletes the outputs of a failed job,
# so the report is made by a job that succeeds whatever the verdict (--exit-zero; errors in the
# input still fail it), and the verdict is a second job without outputs (it runs whenever asked)
# that fails the run on any non-PASS cell: tables/compare.md and tables/compare.csv stay to read,
# and the summary is printed (and kept in logs/compare.log).
rule compare_report:
    input:
        results=RESULT_TABLES,
        reference=COMPARE_REFERENCE,
        spread=COMPARE_SPREAD,
    output:
        md=report("tables/compare.md", category="Comparison"),
        csv="tables/compare.csv",
    log:
        "logs/compare_report.log",
    localrule: True
    conda:
        ENV
    params:
        flavour=lambda wc: config["flavour"],
        spread=lambda wc, input: f"--spread {shlex.quote(input.spread[0])}" if input.spread else "",
        cfg=cfg_json("flavour", "compare"),
    shell:
        "python -m cbev compare --results {input.results:q} --expected {input.reference:q} "
        "--flavour {params.flavour} {params.spread} --out-md {output.md:q} --out-csv {output.csv:q} --exit-zero "
        "--config-json {params.cfg:q} > {log:q} 2>&1"


rule compare:
    input:
        rules.compare_report.output.csv,
    log:
        "logs/compare.log",
    localrule: True
    conda:
        ENV
    shell:
        "python -m cbev compare --check {input:q} 2>&1 | tee {log:q}"


# `snakemake claims`: each claim of the paper (tables 1-4, 6, 7) HOLDS, FAILS or is N/A on our rows
# (cbev/report/claims.py). The collected tables hold the means over seeds; with several seeds the
# per-seed rows come too, so that differences are judged paired by seed.
CLAIM_TABLES = expand("results/data/table{n}.csv", n=(1, 2, 3, 4, 6, 7))
CLAIM_RUNS = sorted({p for n in (1, 2, 3, 4, 6, 7) for p in table_eval_csvs(n)}) if len(SEEDS) > 1 else []


rule claims:
    input:
        tables=CLAIM_TABLES,
        runs=CLAIM_RUNS,
    output:
        md=report("tables/claims.md", category="Claims"),
        csv="tables/claims.csv",
    log:
        "logs/claims.log",
    localrule: True
    conda:
        ENV
    params:
        cfg=cfg_json("claims"),
    shell:
        "python -m cbev claims --results {input.tables:q} {input.runs:q} --out-md {output.md:q} "
        "--out-csv {output.csv:q} --config-json {params.cfg:q} > {log:q} 2>&1"


# `snakemake baselines`: has every stage-1 training of the grid stopped rising on its validation
# (claims.fair_baseline; cbev/report/baselines.py)? Read off the trainings' log.csv files.
rule baselines:
    input:
        stage1_logs,
    output:
        md=report("tables/baselines.md", category="Claims"),
        csv="tables/baselines.csv",
    log:
        "logs/baselines.log",
    localrule: True
    conda:
        ENV
    params:
        cfg=cfg_json("claims"),
    shell:
        "python -m cbev baselines --logs {input:q} --out-md {output.md:q} --out-csv {output.csv:q} "
        "--config-json {params.cfg:q} > {log:q} 2>&1"


# `snakemake update_expected`: accept the current numbers as this flavour's expected ones (review
# `git diff tests/expected` before committing). The file is deliberately no declared output: as
# one, Snakemake would rewrite it whenever results change, and compare could never fail.
rule update_expected:
    input:
        RESULT_TABLES,
    log:
        "logs/update_expected.log",
    localrule: True
    conda:
        ENV
    params:
        flavour=lambda wc: config["flavour"],
        out=lambda wc: COMPARE_REFERENCE,
    shell:
        "python -m cbev update-expected --results {input:q} --flavour {params.flavour} "
        "--out {params.out:q} 2>&1 | tee {log:q}"
