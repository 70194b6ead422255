# The C-BEV reproduction suite: `snakemake -j2 tables` runs the paper on the configured data
# (the embedded synthetic world by default). See README.md for targets and profiles.
from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


include: "workflow/rules/common.smk"


wildcard_constraints:
    dataset="|".join(DATASETS),
    train="[a-z]+-[a-z]+",
    test="[a-z]+-[a-z]+",
    orientation="known|unknown",
    stage="stage1|stage2",
    variant="[a-z0-9]+",
    seed="[0-9]+",


include: "workflow/rules/data.smk"
include: "workflow/rules/weights.smk"
include: "workflow/rules/pretrain.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/eval.smk"
include: "workflow/rules/figures.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/bench.smk"


localrules:
    collect_table,
    render_table,
    side_lengths,
    sample_figure,


rule all:
    default_target: True
    input:
        rules.tables.input,
        # The comparison needs a reference: the paper's numbers, or the flavour's expected numbers.
        rules.compare.input if has_reference() else [],
