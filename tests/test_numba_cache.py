"""A cached kernel follows an edit of the module it calls into (nnems.numba_cache).

Two throw-away modules in a temporary package: ``callee`` defines a compiled function,
``caller`` a cached kernel that calls it, with or without :func:`cache_depends_on`. Each run is
a new process sharing one numba cache directory, as the pipeline's jobs share
``__pycache__``; between two runs the callee's constant changes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

CALLEE = """
from numba import njit

@njit(cache=True)
def scale(value):
    return value * {factor}
"""

CALLER = """
from numba import njit

import kernels.callee as callee
from kernels.callee import scale
from nnems.numba_cache import cache_depends_on

@njit(cache=True)
def kernel(value):
    return scale(value) + 1.0

if {follow}:
    cache_depends_on(kernel, callee)
"""


def _run(package: Path, cache: Path) -> float:
    env = {
        **os.environ,
        "NUMBA_CACHE_DIR": str(cache),
        "PYTHONPATH": os.pathsep.join([str(package), *sys.path]),
    }
    probe = "from kernels.caller import kernel; print(kernel(2.0))"
    done = subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
    )
    return float(done.stdout.strip())


def _write(package: Path, *, factor: float, follow: bool) -> None:
    kernels = package / "kernels"
    kernels.mkdir(parents=True, exist_ok=True)
    (kernels / "__init__.py").write_text("")
    callee = kernels / "callee.py"
    before = callee.stat() if callee.exists() else None
    callee.write_text(CALLEE.format(factor=factor))
    if before is not None:
        # The edit as an editor leaves it: a later modification time (numba stamps the time).
        os.utime(callee, ns=(before.st_atime_ns, before.st_mtime_ns + 10**9))
    caller = kernels / "caller.py"
    if not caller.exists():  # written once: only the callee changes
        caller.write_text(CALLER.format(follow=follow))


@pytest.mark.parametrize("follow", [True, False])
def test_cached_kernel_and_an_edited_callee(tmp_path: Path, follow: bool) -> None:
    package, cache = tmp_path / "package", tmp_path / "cache"
    _write(package, factor=3.0, follow=follow)
    assert _run(package, cache) == 7.0
    assert _run(package, cache) == 7.0  # loaded from the cache
    _write(package, factor=5.0, follow=follow)
    if follow:
        assert _run(package, cache) == 11.0
    else:
        # numba's own check: the caller's cached code still runs the old callee. This is the
        # limitation cache_depends_on exists for; if numba lifts it, this assertion says so.
        assert _run(package, cache) == 7.0


def test_the_dynamic_models_step_follows_the_load_bus_solve() -> None:
    from nnems.closed_loop import droop_inverter_step, load_bus_iteration
    from nnems.numba_cache import source_stamp

    stamp = droop_inverter_step.plant_step._cache._cache_file._source_stamp
    assert stamp[1:] == (source_stamp(load_bus_iteration),)
