# Figures of the paper (PNG + PDF each): summary bars (fig. 5), reranking examples (fig. 4), pose maps
# (fig. 6), panorama -> BEV (fig. 3) and dataset maps (appendix). The model figures use the VIGOR
# same-area models of the default variant. Beside them, the run's training curves (loss and validation
# per epoch of every training job of the grid, every seed).

FIGURE_NAMES = ["summary_bars", "reranking_examples", "pose_maps", "bev_illustration", "dataset_maps"]
FIGURE_FILES = expand("figures/{name}.{ext}", name=FIGURE_NAMES, ext=["png", "pdf"])
FIGURE_CFG = cfg_json("seed", "device", "eval")
TRAINING_CURVE_FILES = expand("figures/training_curves.{ext}", ext=["png", "pdf"])


# Fig. 4 and fig. 6 show unknown orientation (as in the paper), fig. 3 a north-aligned panorama, each
# when the grid trains the VIGOR same-area models for it (else the other orientation).
FIGURE_TRAINED = set(
    TRAINS[(TRAINS.train == "vigor-same") & (TRAINS.stage == "stage2") & (TRAINS.variant == "default")].orientation
)
FIGURE_ORIENTATION = "unknown" if "unknown" in FIGURE_TRAINED else "known"
BEV_FIGURE_ORIENTATION = "known" if "known" in FIGURE_TRAINED else "unknown"


rule figure_summary_bars:
    input:
        published="results/published.csv",
        results=["results/data/table1.csv", "results/data/table2.csv"],
    output:
        png=report("figures/summary_bars.png", caption="../report/summary_bars.rst", category="Figures"),
        pdf="figures/summary_bars.pdf",
    log:
        "logs/figures/summary_bars.log",
    conda:
        ENV
    shell:
        "python -m cbev figure summary_bars --published {input.published:q} --results {input.results:q} "
        "--out {output.png:q} > {log:q} 2>&1"


rule figure_dataset_maps:
    input:
        expand(f"{PREPARED}/{{dataset}}/{{table}}.csv", dataset=DATASETS, table=["queries", "references"]),
    output:
        png=report("figures/dataset_maps.png", caption="../report/dataset_maps.rst", category="Figures"),
        pdf="figures/dataset_maps.pdf",
    log:
        "logs/figures/dataset_maps.log",
    conda:
        ENV
    params:
        prepared=[f"{d}={PREPARED}/{d}" for d in DATASETS],  # one quoted argument each
    shell:
        "python -m cbev figure dataset_maps --prepared {params.prepared:q} --out {output.png:q} > {log:q} 2>&1"


rule figure_training_curves:
    input:
        training_logs,
    output:
        png=report("figures/training_curves.png", caption="../report/training_curves.rst", category="Figures"),
        pdf="figures/training_curves.pdf",
    log:
        "logs/figures/training_curves.log",
    conda:
        ENV
    shell:
        "python -m cbev figure training_curves --logs {input:q} --out {output.png:q} > {log:q} 2>&1"


rule figure_reranking_examples:
    input:
        prepared=prepared_inputs("vigor"),
        stage1=model_path("vigor-same", FIGURE_ORIENTATION, "stage1", "default"),
        stage2=model_path("vigor-same", FIGURE_ORIENTATION, "stage2", "default"),
    output:
        png=report("figures/reranking_examples.png", caption="../report/reranking_examples.rst", category="Figures"),
        pdf="figures/reranking_examples.pdf",
    log:
        "logs/figures/reranking_examples.log",
    benchmark:
        "results/benchmarks/figure_reranking_examples.tsv"
    conda:
        ENV
    threads: 1
    resources:
        gpu=1,
        mem_mb=16000,
        runtime=60,
    params:
        prepared=lambda wc, input: str(Path(input.prepared[0]).parent),
        orientation=FIGURE_ORIENTATION,
        cfg=FIGURE_CFG,
    shell:
        "python -m cbev figure reranking_examples --prepared {params.prepared:q} --benchmark same "
        "--orientation {params.orientation} --stage1 {input.stage1:q} --stage2 {input.stage2:q} -n 4 "
        "--threads {threads} --config-json {params.cfg:q} --out {output.png:q} > {log:q} 2>&1"


rule figure_pose_maps:
    input:
        prepared=prepared_inputs("vigor"),
        stage2=model_path("vigor-same", FIGURE_ORIENTATION, "stage2", "default"),
    output:
        png=report("figures/pose_maps.png", caption="../report/pose_maps.rst", category="Figures"),
        pdf="figures/pose_maps.pdf",
    log:
        "logs/figures/pose_maps.log",
    benchmark:
        "results/benchmarks/figure_pose_maps.tsv"
    conda:
        ENV
    threads: 1
    resources:
        gpu=1,
        mem_mb=16000,
        runtime=60,
    params:
        prepared=lambda wc, input: str(Path(input.prepared[0]).parent),
        orientation=FIGURE_ORIENTATION,
        cfg=FIGURE_CFG,
    shell:
        "python -m cbev figure pose_maps --prepared {params.prepared:q} --benchmark same "
        "--orientation {params.orientation} --stage2 {input.stage2:q} -n 6 --threads {threads} "
        "--config-json {params.cfg:q} --out {output.png:q} > {log:q} 2>&1"


rule figure_bev_illustration:
    input:
        prepared=prepared_inputs("vigor"),
        stage2=model_path("vigor-same", BEV_FIGURE_ORIENTATION, "stage2", "default"),
    output:
        png=report("figures/bev_illustration.png", caption="../report/bev_illustration.rst", category="Figures"),
        pdf="figures/bev_illustration.pdf",
    log:
        "logs/figures/bev_illustration.log",
    benchmark:
        "results/benchmarks/figure_bev_illustration.tsv"
    conda:
        ENV
    threads: 1
    resources:
        mem_mb=8000,
        runtime=30,
    params:
        prepared=lambda wc, input: str(Path(input.prepared[0]).parent),
        orientation=BEV_FIGURE_ORIENTATION,
        cfg=FIGURE_CFG,
    shell:
        "python -m cbev figure bev_illustration --prepared {params.prepared:q} --benchmark same "
        "--orientation {params.orientation} --stage2 {input.stage2:q} --threads {threads} "
        "--config-json {params.cfg:q} --out {output.png:q} > {log:q} 2>&1"


rule paper_figures:
    input:
        FIGURE_FILES,


localrules:
    figure_summary_bars,
    figure_dataset_maps,
    figure_training_curves,
