# Local runs: `snakemake -j2 tables`. An interrupted run resumes: incomplete outputs are redone and
# training jobs continue from their last checkpoint.
rerun-incomplete: true
printshellcmds: false
