#!/usr/bin/env bash
# Status of a job started by submit.sh: prints running, success or failed (Snakemake's
# generic cluster executor protocol). A job whose process is gone without an exit code
# (killed) counts as failed.
set -euo pipefail
job=".snakemake/local-cluster/$1"
if [ -f "$job.rc" ]; then
  if [ "$(cat "$job.rc")" = 0 ]; then echo success; else echo failed; fi
elif kill -0 "$(cat "$job.pid" 2>/dev/null || echo 0)" 2>/dev/null; then
  echo running
elif [ -f "$job.rc" ]; then
  # It ended between the two checks.
  if [ "$(cat "$job.rc")" = 0 ]; then echo success; else echo failed; fi
else
  echo failed
fi
