#!/usr/bin/env bash
# Prove the SLURM path on this machine: a single-node SLURM and an MLflow tracking server on
# loopback, the OPF stage of a small scenario (two days, K = 1 and 20) through them, and the
# same scenario run locally; the results must be equal and the server must hold the runs.
#
#   sudo bash scripts/slurm_integration.sh          (as root, Debian 12, from the repo root)
#
# Installs Debian's slurm-wlm and munge when missing (apt-get). The cluster is private to
# this script: state, spool and logs live in a temporary directory and it listens on free
# ports. Its slurm.conf must be /etc/slurm/slurm.conf (the slurm-jobstep plugin drops
# SLURM_CONF from the environment of the srun inside each job); an existing file is moved
# aside and put back on exit. Everything the script starts (munged unless already running,
# slurmctld, slurmd, the MLflow server, SLURM jobs) is stopped on exit, also on failure.
# Exit status 0 only when every check passes.
#
# Environment: NNEMS_SLURM_TIMEOUT (seconds, default 900) bounds each snakemake call, which
# is killed with SIGKILL (a hung SLURM status check does not answer SIGTERM);
# NNEMS_KEEP_TMP=1 keeps the temporary directory on success too.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv"
timeout_s="${NNEMS_SLURM_TIMEOUT:-900}"
t_start=$SECONDS
log() { printf '[slurm-integration %4ds] %s\n' "$((SECONDS - t_start))" "$*"; }
die() {
  log "FAILED: $*"
  exit 1
}

[ "$(id -u)" = 0 ] || die "run as root (installs packages, starts munged and SLURM daemons)"
[ -x "$venv/bin/snakemake" ] || die "no $venv; build it with: bash scripts/in-env.sh true"
export PATH="$venv/bin:$PATH"

tmp="$(mktemp -d /tmp/nnems-slurm.XXXXXX)"
started_pids=() # daemons this script started, stopped in reverse order
mlflow_pid=""
etc_conf=/etc/slurm/slurm.conf
etc_backup=""   # where an existing /etc/slurm/slurm.conf was moved aside
etc_written=0
ok=0

cleanup() {
  local rc=$?
  set +e
  if [ -n "${SLURM_CONF:-}" ] && [ -f "$SLURM_CONF" ]; then
    local jobs
    jobs="$(squeue -h -o %i 2>/dev/null)"
    [ -n "$jobs" ] && log "cancelling SLURM jobs $(echo $jobs)" && scancel $jobs
  fi
  [ -n "$mlflow_pid" ] && kill -- "-$mlflow_pid" 2>/dev/null # its own process group
  for ((i = ${#started_pids[@]} - 1; i >= 0; i--)); do
    kill "${started_pids[i]}" 2>/dev/null
  done
  for pid in $mlflow_pid "${started_pids[@]}"; do
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$pid" 2>/dev/null && kill -9 "$pid" 2>/dev/null
  done
  [ -n "$mlflow_pid" ] && kill -9 -- "-$mlflow_pid" 2>/dev/null
  if [ "$etc_written" = 1 ]; then
    rm -f "$etc_conf"
    [ -n "$etc_backup" ] && mv "$etc_backup" "$etc_conf"
  fi
  log "stopped everything this script started"
  if [ "$ok" = 1 ] && [ "${NNEMS_KEEP_TMP:-0}" != 1 ]; then
    rm -rf "$tmp"
  else
    log "kept $tmp (logs: $tmp/slurm/*.log, $tmp/mlflow.log, $tmp/*-run/run.log)"
  fi
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# N distinct free TCP ports on loopback.
free_ports() {
  python - "$1" <<'PY'
import socket, sys
sockets = [socket.socket() for _ in range(int(sys.argv[1]))]
for s in sockets:
    s.bind(("127.0.0.1", 0))
print(" ".join(str(s.getsockname()[1]) for s in sockets))
PY
}

# --- 1. packages ------------------------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null ||
  ! command -v munged >/dev/null; then
  log "installing slurm-wlm and munge (apt-get)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends slurm-wlm munge >"$tmp/apt.log" 2>&1 ||
    { tail -20 "$tmp/apt.log"; die "apt-get install failed"; }
fi
log "$(slurmctld -V), munge $(munged --version 2>&1 | awk '{print $2}')"

# --- 2. the MLflow tracking server (slow to boot; SLURM comes up meanwhile) --------------------
read -r port slurmctld_port slurmd_port <<<"$(free_ports 3)"
export MLFLOW_TRACKING_URI="http://127.0.0.1:$port"
mkdir -p "$tmp/mlflow"
# The server's job runner (GenAI jobs, a dozen worker processes) is not needed for tracking.
MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false setsid mlflow server \
  --backend-store-uri "sqlite:///$tmp/mlflow/server.db" \
  --serve-artifacts --artifacts-destination "$tmp/mlflow/artifacts" \
  --host 127.0.0.1 --port "$port" --workers 1 >"$tmp/mlflow.log" 2>&1 &
mlflow_pid=$!

# --- 3. munge ---------------------------------------------------------------------------------
if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  log "munged already running; using it"
else
  [ -f /etc/munge/munge.key ] || die "no /etc/munge/munge.key (the munge package creates it)"
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown munge:munge /run/munge /var/log/munge /var/lib/munge
  rm -f /run/munge/munged.pid
  runuser -u munge -- munged
  for _ in $(seq 50); do [ -s /run/munge/munged.pid ] && break; sleep 0.1; done
  started_pids+=("$(cat /run/munge/munged.pid)")
  munge -n | unmunge >/dev/null || die "munged does not answer"
  log "munged started (pid ${started_pids[-1]})"
fi

# --- 4. slurm.conf and the daemons ------------------------------------------------------------
if pgrep -x slurmctld >/dev/null || pgrep -x slurmd >/dev/null; then
  die "a SLURM daemon is already running here; this script starts its own single-node cluster"
fi
mkdir -p "$tmp/slurm/state" "$tmp/slurm/spool"
# The node as slurmd sees it, named localhost, with a little memory kept for the system.
node_line="$(slurmd -C | head -1)"
cpus="$(sed -n 's/.*CPUs=\([0-9]*\).*/\1/p' <<<"$node_line")"
mem="$(sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' <<<"$node_line")"
node_line="$(sed -e 's/^NodeName=[^ ]*/NodeName=localhost/' \
  -e "s/RealMemory=[0-9]*/RealMemory=$((mem * 9 / 10))/" <<<"$node_line")"
export SLURM_CONF="$etc_conf"
if [ -e "$etc_conf" ]; then
  etc_backup="$etc_conf.nnems-backup.$$"
  mv "$etc_conf" "$etc_backup"
fi
etc_written=1
mkdir -p /etc/slurm
cat >"$SLURM_CONF" <<EOF
# Written by scripts/slurm_integration.sh: one node, controller and node on localhost.
ClusterName=nnems
SlurmctldHost=localhost
SlurmctldPort=$slurmctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
ReturnToService=2
# squeue forgets a job MinJobAge s after it ends; the status checks use squeue (no slurmdbd).
MinJobAge=300
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
StateSaveLocation=$tmp/slurm/state
SlurmdSpoolDir=$tmp/slurm/spool
SlurmctldPidFile=$tmp/slurm/slurmctld.pid
SlurmdPidFile=$tmp/slurm/slurmd.pid
SlurmctldLogFile=$tmp/slurm/slurmctld.log
SlurmdLogFile=$tmp/slurm/slurmd.log
$node_line State=UNKNOWN
PartitionName=main Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
slurmctld -D -i -f "$SLURM_CONF" >"$tmp/slurm/slurmctld.out" 2>&1 &
started_pids+=("$!")
slurmd -D -N localhost -f "$SLURM_CONF" >"$tmp/slurm/slurmd.out" 2>&1 &
started_pids+=("$!")
for _ in $(seq 100); do
  state="$(sinfo -h -N -o %t 2>/dev/null || true)"
  [ "$state" = idle ] && break
  sleep 0.2
done
[ "$state" = idle ] || { tail -5 "$tmp"/slurm/*.log; die "the node is not idle (state '$state')"; }
srun -N1 -n1 true || die "srun of a trivial job failed"
log "SLURM up: node localhost, $cpus CPUs, $((mem * 9 / 10)) MB; srun works"

# --- 5. wait for the MLflow server --------------------------------------------------------------
for _ in $(seq 240); do
  curl -sf "$MLFLOW_TRACKING_URI/health" >/dev/null 2>&1 && break
  kill -0 "$mlflow_pid" 2>/dev/null || { tail -20 "$tmp/mlflow.log"; die "mlflow server exited"; }
  sleep 0.5
done
curl -sf "$MLFLOW_TRACKING_URI/health" >/dev/null || die "mlflow server does not answer"
log "MLflow server at $MLFLOW_TRACKING_URI (artefacts proxied to $tmp/mlflow/artifacts)"

# --- 6. the scenario, through SLURM and locally ------------------------------------------------
scenario() {
  mkdir -p "$1"
  for name in Snakefile config.yaml config workflow data environment.lock profiles; do
    cp -a "$repo/$name" "$1/"
  done
  cat >"$1/small.yaml" <<'EOF'
period: {start: "2020-05-01T00:00:00+00:00", end: "2020-05-03T00:00:00+00:00"}
opf: {fn_band: {steps: [1, 20]}, envelope: {samples: 32},
      imbalance: {days: 1, envelope: {samples: 16}, study: {v_max_pu: [1.0], capacity_ah: []}}}
figures: {opf_steps: [20]}
EOF
}
scenario "$tmp/slurm-run"
# With a server, the experiment's artefacts go through its proxy (mlflow-artifacts:), not to a
# path of the submitting host.
echo 'tracking: {artifact_root: "mlflow-artifacts:///nnems"}' >>"$tmp/slurm-run/small.yaml"
scenario "$tmp/local-run"

log "OPF stage through SLURM: snakemake --workflow-profile profiles/slurm opf"
t0=$SECONDS
rc=0
(cd "$tmp/slurm-run" && timeout -s KILL "$timeout_s" snakemake --workflow-profile profiles/slurm \
  opf --configfile small.yaml >run.log 2>&1) || rc=$?
[ "$rc" = 0 ] || { tail -40 "$tmp/slurm-run/run.log"; die "the SLURM run failed (exit $rc)"; }
t_slurm=$((SECONDS - t0))
submitted="has been submitted with SLURM jobid"
n_sbatch="$(grep -c "$submitted" "$tmp/slurm-run/run.log" || true)"
n_group="$(grep -c "$submitted.*/group_opf_days" "$tmp/slurm-run/run.log" || true)"
# What SLURM granted the first group job (slurmctld keeps it MinJobAge s after its end).
group_id="$(sed -n "s/.*$submitted \([0-9]*\) .*\/group_opf_days.*/\1/p" \
  "$tmp/slurm-run/run.log" | head -1)"
group_alloc=""
if [ -n "$group_id" ]; then
  group_alloc="$(scontrol show job "$group_id" |
    grep -oE "(JobState|NumCPUs|TimeLimit|MinMemoryNode)=[^ ]*" | tr '\n' ' ')"
fi
log "SLURM run done in ${t_slurm}s: $n_sbatch sbatch submissions, $n_group group jobs opf_days"
log "group job $group_id: $group_alloc"

log "the same scenario locally: snakemake -c2 opf"
t0=$SECONDS
(cd "$tmp/local-run" && env -u MLFLOW_TRACKING_URI timeout -s KILL "$timeout_s" \
  snakemake -c2 opf --configfile small.yaml >run.log 2>&1) ||
  { tail -40 "$tmp/local-run/run.log"; die "the local run failed"; }
t_local=$((SECONDS - t0))
log "local run done in ${t_local}s"

# --- 7. checks ---------------------------------------------------------------------------------
checks=0
python "$repo/scripts/check_cluster_run.py" --cluster "$tmp/slurm-run" --local "$tmp/local-run" \
  --steps 1 20 --tracking-uri "$MLFLOW_TRACKING_URI" --artifacts "$tmp/mlflow/artifacts" ||
  checks=1
if [ "$n_group" -ge 1 ] && grep -q "JobState=COMPLETED" <<<"$group_alloc"; then
  echo "ok   the OPF days ran as SLURM group jobs ($n_group; $group_alloc)"
else
  echo "FAIL the OPF days did not run as group jobs"
  checks=1
fi

echo
echo "== SLURM integration summary =="
echo "  SLURM run  ${t_slurm}s ($n_sbatch sbatch jobs, $n_group group jobs), local run ${t_local}s"
echo "  total      $((SECONDS - t_start))s"
if [ "$checks" = 0 ]; then
  echo "  result     PASS: SLURM results equal the local run's; MLflow server holds the runs"
  ok=1
else
  echo "  result     FAIL (see the checks above)"
  exit 1
fi
