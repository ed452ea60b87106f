# Snakemake workflow profile: the cluster path without a cluster, for CI.
#
#   snakemake --workflow-profile profiles/cluster-generic opf
#
# Snakemake's generic cluster executor submits every job (a group job for the grouped OPF
# days) through submit.sh, which runs the job script in the background on this machine, and
# polls status.sh. The grouping and resources are those of profiles/slurm/config.yaml, so CI
# exercises the same grouped, resource-declared DAG that a SLURM cluster receives.
# MLflow: export MLFLOW_TRACKING_URI before snakemake; the jobs inherit the environment
# (see profiles/slurm/config.yaml).

executor: cluster-generic
cluster-generic-submit-cmd: submit.sh # resolved against this directory by Snakemake
cluster-generic-status-cmd: status.sh

# At most this many jobs (a group job counts once) at a time: this machine has 2 CPUs.
jobs: 2
# The cores of one "node": a group job asks for the cores of its jobs that can run at once,
# at most this many.
cores: 2
# Memory [MB] of the jobs running at once; a group job asks the sum of its parallel jobs'.
resources:
  mem_mb: 4000

# Every job that a rule does not size itself.
default-resources:
  mem_mb: 1000
  runtime: 15 # minutes

# Measured peaks (benchmarks/, max_rss): 210-330 MB for every rule of the OPF stage.
set-resources:
  solve_opf_days:
    mem_mb: 600
    runtime: 10
  train_models:
    mem_mb: 1500
    runtime: 30

# The OPF jobs (run.opf_days_per_job days each; 1 gives a job per day) run as group jobs of
# up to 8 each; inside a group job they run two at a time on the group's cores.
groups:
  solve_opf_days: opf_days
group-components:
  opf_days: 8

# Status polling: the local "scheduler" answers at once.
seconds-between-status-checks: 1
latency-wait: 10
