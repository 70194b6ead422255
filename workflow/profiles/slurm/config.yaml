# A SLURM cluster through snakemake-executor-plugin-slurm: `snakemake tables --workflow-profile workflow/profiles/slurm --configfile config/paper.yaml`.
# Training and evaluation jobs ask for one GPU each; cheap rules run on the submit host (localrules).
executor: slurm
jobs: 50
rerun-incomplete: true
latency-wait: 60
default-resources:
  slurm_partition: gpu      # set to your cluster's partition
  runtime: 60
  mem_mb: 8000
set-resources:
  train:
    gpu: 1
    runtime: 1440
    mem_mb: 64000
    cpus_per_task: 8
  evaluate:
    gpu: 1
    runtime: 240
    mem_mb: 64000
    cpus_per_task: 8
  prepare_dataset:
    runtime: 480
    mem_mb: 32000
    cpus_per_task: 16
set-threads:
  train: 8
  evaluate: 8
  prepare_dataset: 16
