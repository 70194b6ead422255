# A SLURM cluster through snakemake-executor-plugin-slurm:
#   snakemake tables --workflow-profile workflow/profiles/slurm --configfile config/paper.yaml
# Set the two partitions (and the account, where the cluster asks for one) below. CPU rules (world
# generation, preprocessing) go to `slurm_partition` of default-resources; the rules that run models go to
# the GPU partition with as many GPUs as train.launcher starts processes (the rules' `gpu` resource);
# cheap rules (tables, figures from result files, the weights download) run on the submit host (localrules).
executor: slurm
jobs: 50
rerun-incomplete: true
latency-wait: 60
default-resources:
  slurm_partition: cpu          # your cluster's CPU partition
  # slurm_account: my_account   # uncomment where the cluster requires an account
  runtime: 60
  mem_mb: 8000
set-resources:
  train:
    slurm_partition: gpu        # your cluster's GPU partition
    runtime: 1440
    mem_mb: 64000
    cpus_per_task: 8
  pretrain:
    slurm_partition: gpu
    runtime: 1440
    mem_mb: 16000
    cpus_per_task: 8
  evaluate:
    slurm_partition: gpu
    runtime: 240
    cpus_per_task: 8
  figure_reranking_examples:
    slurm_partition: gpu
  figure_pose_maps:
    slurm_partition: gpu
  bench_runtime:
    slurm_partition: gpu
  prepare_dataset:
    runtime: 480
    mem_mb: 32000
    cpus_per_task: 16
set-threads:
  train: 8
  evaluate: 8
  prepare_dataset: 16
