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
# The numba kernels (cache=True) compiled into their on-disk cache once per content of their
# sources and state of the environment, so that the pipeline's first jobs load them instead of each
# compiling them (src/nnems/pipeline/kernel_cache.py). Numba still checks every cached kernel
# against its source; if this step fails, it says so and the jobs compile on demand as before.
# The kernels' sources are the package's modules that import numba (the rule
# tests/test_numba_cache.py walks them by), so a new kernel module is covered without a list.
kernel_stamp="$venv/.kernels.sha256"
kernel_state="$(
  {
    echo "$want"
    grep -rl --include='*.py' 'from numba import' src/nnems | LC_ALL=C sort | xargs cat
  } | sha256sum | cut -d' ' -f1
)"
if [ "$(cat "$kernel_stamp" 2>/dev/null)" != "$kernel_state" ]; then
  echo "in-env: compiling the numba kernels into their cache (about 15 s the first time)" >&2
  if "$venv/bin/python" -m nnems.pipeline.kernel_cache >&2; then
    echo "$kernel_state" >"$kernel_stamp"
  else
    echo "in-env: compiling the kernels failed (above); the jobs will compile them" >&2
  fi
fi
export PATH="$venv/bin:$PATH"
export VIRTUAL_ENV="$venv"
exec "$@"
