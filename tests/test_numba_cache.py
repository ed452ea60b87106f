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
    (kernels / "callee.py").write_text(CALLEE.format(factor=factor))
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


def _compiled_callees(dispatcher, seen: set[int] | None = None) -> set[str]:
    """The modules of the compiled functions a kernel calls, directly or through others."""
    from numba.core.registry import CPUDispatcher

    seen = set() if seen is None else seen
    modules: set[str] = set()
    function = dispatcher.py_func
    for name in function.__code__.co_names:
        callee = function.__globals__.get(name)
        if isinstance(callee, CPUDispatcher) and id(callee) not in seen:
            seen.add(id(callee))
            modules.add(callee.py_func.__module__)
            modules |= _compiled_callees(callee, seen)
    return modules - {function.__module__}


def test_every_cached_kernel_stamps_the_files_of_its_compiled_callees(repo: Path) -> None:
    """Every ``cache=True`` kernel of the package whose code calls into another module's
    compiled function carries that module's stamp (a new cross-module call without
    cache_depends_on fails here)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    from nnems.numba_cache import source_stamp

    sources = [
        path
        for path in (repo / "src" / "nnems").rglob("*.py")
        if "from numba import" in path.read_text()
    ]
    checked = 0
    for path in sources:
        relative = path.relative_to(repo / "src").with_suffix("")
        module = importlib.import_module(".".join(relative.parts))
        for kernel in vars(module).values():
            if not isinstance(kernel, CPUDispatcher) or kernel.__module__ != module.__name__:
                continue
            callees = _compiled_callees(kernel)
            if not callees:
                continue
            stamp = kernel._cache._cache_file._source_stamp
            stamped = set(stamp[1:]) if isinstance(stamp, tuple) else set()
            wanted = {source_stamp(importlib.import_module(name)) for name in callees}
            assert wanted <= stamped, f"{module.__name__}.{kernel.py_func.__name__}: {callees}"
            checked += 1
    # plant_step calls the load-bus solve; it is the one such kernel today.
    assert checked >= 1
