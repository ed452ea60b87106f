# Snakemake workflow profile for a SLURM cluster (snakemake-executor-plugin-slurm, pinned in
# environment.lock). Run from the repository root on the login node:
#
#   snakemake --workflow-profile profiles/slurm opf
#
# Proven on one machine by scripts/slurm_integration.sh (a single-node SLURM on localhost,
# 2 CPUs). The values marked "node" fit that node; raise them on a real cluster.
#
# MLflow: point every job at a tracking server by exporting its URI before snakemake,
#
#   mlflow server --backend-store-uri sqlite:///$PWD/results/mlflow/server.db \
#       --serve-artifacts --artifacts-destination $PWD/results/mlflow/server-artifacts \
#       --host <login-node> --port 5000 &
#   export MLFLOW_TRACKING_URI=http://<login-node>:5000
#   snakemake --workflow-profile profiles/slurm opf
#
# The plugin submits with `sbatch --export=ALL`, so every job inherits MLFLOW_TRACKING_URI
# (it wins over tracking.tracking_uri; src/nnems/tracking.py); no --envvars is needed. The
# SQLite default store must not be used from several nodes: its file lock serialises writers
# on one machine only.

executor: slurm

# At most this many SLURM jobs (a group job counts once) queued or running at a time.
jobs: 20
# node: the most cores a group job may ask for. A group job asks for the sum of the cores of
# its jobs that can run at once; above the node's CPUs it stays PENDING forever.
cores: 2
# Local rules (start_tracking, the stage targets) run on the submitting host.
local-cores: 1

# Every job that a rule does not size itself; sbatch gets --mem and -t from these.
default-resources:
  mem_mb: 1000
  runtime: 15 # minutes
  # slurm_partition: <partition>  # the cluster's default partition when unset

# Per rule, above the defaults' measured peaks (results/*/benchmarks/, max_rss: 210-330 MB
# for every rule of the OPF stage; one OPF day solves in about 8 s on one core).
set-resources:
  solve_opf_day:
    mem_mb: 600
    runtime: 10
  train_models:
    mem_mb: 1500
    runtime: 60
set-threads:
  solve_opf_day: 1 # = HiGHS threads

# The per-day OPF jobs go to SLURM as group jobs of up to 8 days each: a month of 5 band
# counts is 155 solves in 20 submissions instead of 155. Inside a group job the days run
# side by side on the group's cores (the cores value above).
groups:
  solve_opf_day: opf_days
group-components:
  opf_days: 8

# The SLURM plugin.
slurm-no-account: true # no accounting on the single node; the plugin's guess fails there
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
