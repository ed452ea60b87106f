# Snakemake workflow profile for a SLURM cluster (snakemake-executor-plugin-slurm, pinned in
# environment.lock). Run from the repository root on the login node:
#
#   snakemake --workflow-profile profiles/slurm opf
#
# Proven on one machine by scripts/slurm_integration.sh (a single-node SLURM on localhost,
# 2 CPUs); on a real cluster set the partition and raise jobs.
#
# MLflow: point every job at a tracking server by exporting its URI before snakemake,
#
#   MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false mlflow server \
#       --backend-store-uri sqlite:///$PWD/results/mlflow/server.db \
#       --serve-artifacts --artifacts-destination $PWD/results/mlflow/server-artifacts \
#       --host <login-node> --port 5000 &
#   export MLFLOW_TRACKING_URI=http://<login-node>:5000
#   snakemake --workflow-profile profiles/slurm opf --configfile server.yaml
#
# with server.yaml holding `tracking: {artifact_root: "mlflow-artifacts:///nnems"}`, so that
# artefacts are uploaded through the server's proxy rather than written to a path of the
# submitting host. The plugin submits with `sbatch --export=ALL`: every job inherits
# MLFLOW_TRACKING_URI (it wins over tracking.tracking_uri); no --envvars is needed. The SQLite
# default store must not be used from several nodes: its file lock holds on one machine only.

executor: slurm

# At most this many SLURM jobs (a group job counts once) queued or running at a time.
jobs: 20
# The most cores one SLURM job asks for. A group job asks for the summed cores of its jobs
# that could run at once, capped here (above the node's CPUs it would stay PENDING forever).
# 1, because the slurm-jobstep plugin (0.6.1) runs the jobs of a group job one after another
# (it calls Snakemake with --jobs 1 inside the allocation; snakemake-executor-plugin-slurm
# issue #469): a group job of 8 one-thread days asks for 1 CPU and 8 x the day's runtime,
# and SLURM runs several group jobs side by side. Every rule of this workflow uses 1 thread.
cores: 1
# Local rules (start_tracking, the stage targets) run on the submitting host.
local-cores: 1

# Every job that a rule does not size itself; sbatch gets --mem and -t from these.
default-resources:
  mem_mb: 1000
  runtime: 15 # minutes
  # slurm_partition: <partition>  # the cluster's default partition when unset

# Per rule, above the defaults' measured peaks (results/*/benchmarks/, max_rss: 210-330 MB
# for every rule of the OPF stage; a job of 16 OPF days takes about 10 s on one core).
set-resources:
  solve_opf_days:
    mem_mb: 600
    runtime: 10
  train_models:
    mem_mb: 1500
    runtime: 60
set-threads:
  solve_opf_days: 1 # = HiGHS threads

# The OPF jobs go to SLURM as group jobs of up to 8 each. With a job per day
# (run.opf_days_per_job: 1, for many cores) a month of 5 band counts is 155 jobs in 20
# submissions instead of 155; with the default 16 days a job it is 10 jobs in 2.
groups:
  solve_opf_days: opf_days
group-components:
  opf_days: 8

# The SLURM plugin.
# No account: the single node has no accounting. Plugin 2.6.1 ignores this flag (it guesses
# an account through sacct, fails and submits without one: harmless warnings); 2.8.0 honours
# it but needs numpy 2.4, so the pin stays at 2.6.1. On a cluster with accounts set
# slurm_account in default-resources instead.
slurm-no-account: true
# Without slurmdbd `sacct` fails ("accounting storage is disabled") and every status check
# would fail quietly, leaving Snakemake waiting forever: ask squeue. squeue forgets a job
# MinJobAge seconds after it ends; keep MinJobAge >= 3 x the first check's delay (the
# integration script's slurm.conf has MinJobAge=300). With slurmdbd, use sacct.
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 5
slurm-keep-successful-logs: true
seconds-between-status-checks: 5

# Shared file system: a job's outputs may appear on the login node a little later.
latency-wait: 30
