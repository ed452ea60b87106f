#!/usr/bin/env bash
# Run a command inside the project's environment, creating it first if it is missing.
#
#   bash scripts/in-env.sh snakemake -c2 all
#   bash scripts/in-env.sh pytest
#
# The environment is .venv/ built from environment.lock (every package pinned exactly) with
# the project installed in editable mode. It is rebuilt when environment.lock changes.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
python="${NNEMS_PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3
venv="$root/.venv"
stamp="$venv/.environment.lock.sha256"
want="$(sha256sum environment.lock | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "in-env: building $venv from environment.lock (a few minutes the first time)" >&2
  "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  "$venv/bin/python" -m pip install --quiet -r environment.lock
  "$venv/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e .
  echo "$want" >"$stamp"
fi
export PATH="$venv/bin:$PATH"
export VIRTUAL_ENV="$venv"
exec "$@"
