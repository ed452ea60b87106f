"""The kernels' warm-up (nnems.pipeline.kernel_cache) compiles what the pipeline's jobs call.

Both processes get an empty numba cache of their own (NUMBA_CACHE_DIR), so what the second one
finds is exactly what the warm-up wrote: a kernel the jobs call with other argument types, or a
kernel the warm-up does not reach, would be compiled there and fail the test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

# The calls of the jobs that run the kernels: the OPF's and the month's warm-started label
# checks, the learning stage's batch, and both 40 s cases through the compiled network kernel
# (the discharging case with its load step, so with a second network).
JOB_CALLS = """
import json, sys
from pathlib import Path
import numpy as np, yaml
from nnems.closed_loop.controllers import SampledController, SocAdaptiveDroop
from nnems.closed_loop.dynamics import SimulationParameters, simulate
from nnems.closed_loop.dynamics import charging_case, discharging_case
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.kernel_cache import kernel_status

microgrid = Microgrid.from_config(yaml.safe_load(Path(sys.argv[1]).read_text()))
n_dg = microgrid.n_dg
rows = np.array([[1.001, 1.0, 0.999], [1.002, 1.001, 1.0]])[:, :n_dg]
start = microgrid.solve(rows[0], load_scale=1.2)
microgrid.solve(rows[1], load_scale=1.3, x0=start)
microgrid.solve_batch(rows, np.array([1.2, 1.3]))
for case in (charging_case(), discharging_case()):
    f_n = float(np.mean(case.f_n))
    soc = SocAdaptiveDroop(f_n, soc_ref_pct=float(np.mean(case.soc_pct)))
    controller = SampledController(soc, sample_period_s=0.1, delay_s=0.02)
    simulate(case, controller, microgrid, SimulationParameters())
print(json.dumps([row.__dict__ for row in kernel_status()]))
"""


def test_jobs_compile_no_kernel_after_the_warm_up(tmp_path: Path, repo: Path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    config = str(repo / "config.yaml")
    warm = subprocess.run(
        [sys.executable, "-m", "nnems.pipeline.kernel_cache", "--configfile", config],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    # A fresh cache: the warm-up compiled each kernel itself.
    assert warm.stdout.count(" 1 compiled,") == 3, warm.stdout
    jobs = subprocess.run(
        [sys.executable, "-c", JOB_CALLS, config],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    status = json.loads(jobs.stdout.strip().splitlines()[-1])
    assert {row["name"] for row in status} == {
        "nnems.grid.droop_newton.solve_droop_newton",
        "nnems.grid.droop_newton.solve_droop_newton_rows",
        "nnems.closed_loop.droop_inverter_step.plant_step",
    }
    for row in status:
        assert row["compiled"] == 0, row
        assert row["loaded_from_cache"] >= 1, row
        assert row["cache_path"].startswith(str(tmp_path)), row
