#!/usr/bin/env bash
# A stand-in for a batch scheduler's submit command, for Snakemake's generic cluster executor.
#
#   submit.sh JOBSCRIPT     runs JOBSCRIPT in the background and prints its job id
#
# The job's output goes to .snakemake/local-cluster/<id>.log, its process id to <id>.pid and,
# when it ends, its exit code to <id>.rc; status.sh reads them. Snakemake calls this from the
# working directory.
set -euo pipefail
jobscript="$1"
dir=".snakemake/local-cluster"
mkdir -p "$dir"
id="$(date +%s%N)"
# Keep a copy of the job script: its "# properties" line names the job or group job and the
# resources it asked for.
cp "$jobscript" "$dir/$id.sh"
nohup bash -c 'bash "$1" >"$2.log" 2>&1; echo $? >"$2.rc.tmp"; mv "$2.rc.tmp" "$2.rc"' \
  _ "$dir/$id.sh" "$dir/$id" </dev/null >/dev/null 2>&1 &
echo $! >"$dir/$id.pid"
echo "$id"
