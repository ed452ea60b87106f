"""The compiled kernels built into numba's on-disk cache before the pipeline's jobs need them.

Three modules are compiled by numba with ``cache=True``: the droop power flow's Newton
iteration and its loop over a batch of operating points (:mod:`nnems.grid.droop_newton`),
the dynamic model's integration step
(:mod:`nnems.closed_loop.droop_inverter_step`) and its load-bus iteration
(:mod:`nnems.closed_loop.load_bus_iteration`). The first process that calls a kernel compiles
it and writes the machine code to ``__pycache__`` beside its source; every later process loads
it, in about a second. A fresh clone has no such cache, so the pipeline's first jobs compiled
them: the Newton iteration took 3.9 s here and the integration step 11.7 s, inside whichever
OPF and case jobs came first, and two jobs that start together under ``-c2`` each compile the
same kernel (numba writes the cache only once a compilation has finished).

``scripts/in-env.sh`` runs this module once per state of the kernels' sources (and of the
environment), so that the jobs find the kernels compiled::

    python -m nnems.pipeline.kernel_cache [--configfile config.yaml]

It compiles by running the code paths the jobs run, on the configured microgrid: a flat and
a warm-started droop power flow, a batch of them, and a short 40 s-case integration with the
compiled network kernel. The same calls give the same argument types, so the same compiled
signatures (``tests/test_kernel_cache.py`` checks that the jobs' calls add none). Numba
itself decides whether a cached kernel is still valid (a hash of its source file, and of its
callees' files where :func:`nnems.numba_cache.cache_depends_on` adds them); this module only
moves the compilation earlier, it never changes what is computed.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["KernelStatus", "compile_kernels", "kernel_dispatchers", "kernel_status", "main"]


def kernel_dispatchers() -> dict[str, Any]:
    """The cached numba kernels the pipeline's jobs call from Python, by qualified name.

    The kernels these call (the Newton iteration's mismatch, Jacobian and LU solve; the
    integration step's summation and load-bus solve) are compiled into their callers' code and
    cached with them; no job calls them from Python.
    """
    from nnems.closed_loop.droop_inverter_step import plant_step
    from nnems.grid.droop_newton import solve_droop_newton, solve_droop_newton_rows

    return {
        "nnems.grid.droop_newton.solve_droop_newton": solve_droop_newton,
        "nnems.grid.droop_newton.solve_droop_newton_rows": solve_droop_newton_rows,
        "nnems.closed_loop.droop_inverter_step.plant_step": plant_step,
    }


@dataclass(frozen=True)
class KernelStatus:
    """One kernel's compiled signatures in this process and where each came from."""

    name: str
    signatures: int
    loaded_from_cache: int
    compiled: int
    cache_path: str


def kernel_status() -> list[KernelStatus]:
    """Every kernel of :func:`kernel_dispatchers`: signatures, cache hits and misses so far."""
    rows = []
    for name, dispatcher in kernel_dispatchers().items():
        stats = dispatcher.stats
        rows.append(
            KernelStatus(
                name=name,
                signatures=len(dispatcher.signatures),
                loaded_from_cache=sum(stats.cache_hits.values()),
                compiled=sum(stats.cache_misses.values()),
                cache_path=str(stats.cache_path),
            )
        )
    return rows


def compile_kernels(config: Mapping[str, Any]) -> list[KernelStatus]:
    """Run the jobs' kernel calls once on the configured microgrid; return their status.

    Parameters
    ----------
    config : mapping
        A configuration with the sections ``bases``, ``network``, ``droop``, ``battery`` and
        ``power_flow`` (``config.yaml``'s top level).

    Returns
    -------
    list of KernelStatus
        After the calls: each kernel has at least one signature, loaded or compiled.
    """
    from nnems.closed_loop.controllers import FixedDroop
    from nnems.closed_loop.dynamics import SimulationParameters, charging_case, simulate
    from nnems.grid.microgrid import Microgrid

    microgrid = Microgrid.from_config(config)
    n_dg = microgrid.n_dg
    f_n = np.full(n_dg, 1.0)
    # The Newton iteration: a flat start, a warm start (the month's and the OPF's label
    # checks) and the learning stage's batch.
    flat = microgrid.solve(f_n, load_scale=1.0)
    microgrid.solve(f_n, load_scale=1.1, x0=flat)
    microgrid.solve_batch(np.full((2, n_dg), 1.0), np.array([1.0, 1.1]))
    # The integration step and its load-bus solve: a few milliseconds of the charging case.
    case = charging_case()
    short = replace(case, duration_s=0.005, events=())
    simulate(short, FixedDroop(float(np.mean(case.f_n))), microgrid, SimulationParameters())
    status = kernel_status()
    missing = [row.name for row in status if row.signatures == 0]
    if missing:
        raise RuntimeError(f"kernels not compiled by the warm-up calls: {', '.join(missing)}")
    return status


def main(argv: list[str] | None = None) -> int:
    """Compile (or load) the kernels for ``--configfile``; print each one's status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configfile", type=Path, default=Path("config.yaml"))
    arguments = parser.parse_args(argv)
    import yaml

    start = time.perf_counter()
    config = yaml.safe_load(arguments.configfile.read_text())
    status = compile_kernels(config)
    for row in status:
        print(
            f"{row.name}: {row.signatures} signature(s), {row.compiled} compiled, "
            f"{row.loaded_from_cache} loaded from {row.cache_path}"
        )
    print(f"kernels ready in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
