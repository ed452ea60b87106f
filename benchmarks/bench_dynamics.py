"""Time one 40 s closed-loop case of the reduced-order droop-inverter model.

Usage::

    python benchmarks/bench_dynamics.py [--case charging|discharging] [--run paper]
                                        [--out results/benchmarks/dynamics.json]

Two runs of the same case (40,000 RK4 steps of 1 ms): fixed droop throughout, and a
``SampledController`` (T_s = 0.1 s, 20 ms delay) around a cheap policy, the SoC-adaptive
droop, enabled at the case's 6 s. Each runs with the compiled integration step (the
default: the RK4 stages and their load-bus solves in one call) and with the numpy reference
(``network_kernel="numpy"``), in one process. The JSON
report holds the wall times, the steps per second and the balancing metrics of every run, the
ratio of the two implementations' times and the largest difference of their traces.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from nnems.closed_loop.controllers import (
    Controller,
    FixedDroop,
    SampledController,
    SocAdaptiveDroop,
)
from nnems.closed_loop.dynamics import (
    Case,
    SimulationParameters,
    charging_case,
    discharging_case,
    simulate,
)
from nnems.closed_loop.metrics import balancing_metrics
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.config import scenario_config


def time_case(
    case: Case, controller: Controller, microgrid: Microgrid, params: SimulationParameters
) -> tuple[dict[str, object], pd.DataFrame]:
    """Simulate ``case`` once; wall time [s], steps per second and the metrics, and the trace."""
    start = time.perf_counter()
    frame = simulate(case, controller, microgrid, params)
    wall_s = time.perf_counter() - start
    n_steps = int(round(case.duration_s / params.dt_s))
    return {
        "wall_s": wall_s,
        "n_steps": n_steps,
        "steps_per_s": n_steps / wall_s,
        "us_per_step": wall_s / n_steps * 1e6,
        "metrics": balancing_metrics(frame),
    }, frame


def run_benchmark(*, case_name: str, run: str, out: Path) -> dict[str, object]:
    """Run both controllers on the case, write the JSON report to ``out`` and return it."""
    import yaml

    config = scenario_config(yaml.safe_load(Path("config.yaml").read_text()), run)
    microgrid = Microgrid.from_config(config)  # the scenario's network, built here
    case = {"charging": charging_case, "discharging": discharging_case}[case_name]()
    params = SimulationParameters()
    f_n_fixed = float(np.mean(case.f_n))
    enable = case.enable_t_s if case.enable_t_s is not None else 0.0

    def controllers() -> dict[str, Controller]:
        """Fresh controllers (a sampled one keeps state between calls)."""
        return {
            "fixed_droop": FixedDroop(f_n_fixed),
            "sampled_soc_adaptive": SampledController(
                SocAdaptiveDroop(f_n_fixed, soc_ref_pct=float(np.mean(case.soc_pct))),
                sample_period_s=0.1,
                delay_s=0.02,
                enable_t_s=enable,
            ),
        }

    # Warm-up: the first simulation of a process loads the compiled code and fills caches.
    for kernel in ("compiled", "numpy"):
        short = replace(case, duration_s=0.2, events=())
        simulate(short, FixedDroop(f_n_fixed), microgrid, replace(params, network_kernel=kernel))
    runs: dict[str, object] = {}
    for name in controllers():
        compiled, compiled_frame = time_case(case, controllers()[name], microgrid, params)
        reference, reference_frame = time_case(
            case, controllers()[name], microgrid, replace(params, network_kernel="numpy")
        )
        numeric = compiled_frame.select_dtypes("number").columns
        difference = np.abs(
            compiled_frame[numeric].to_numpy() - reference_frame[numeric].to_numpy()
        ).max()
        runs[name] = compiled
        runs[f"{name}_numpy"] = reference
        runs[f"{name}_ratio_numpy_to_compiled"] = reference["wall_s"] / compiled["wall_s"]
        runs[f"{name}_max_abs_trace_difference"] = float(difference)
    report: dict[str, object] = {
        "case": case.name,
        "duration_s": case.duration_s,
        "dt_s": params.dt_s,
        "method": params.method,
        "capacity_ah": case.capacity_ah,
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
        },
        "runs": runs,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=("charging", "discharging"), default="charging")
    parser.add_argument("--run", default="paper", help="scenario whose microgrid to simulate")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks/dynamics.json"))
    arguments = parser.parse_args()
    report = run_benchmark(case_name=arguments.case, run=arguments.run, out=arguments.out)
    runs = report["runs"]
    assert isinstance(runs, dict)
    for name, run in runs.items():
        if not isinstance(run, dict):
            print(f"{name}: {run:.3g}")
            continue
        metrics = run["metrics"]
        print(
            f"{name}: {run['wall_s']:.2f} s wall for {run['n_steps']} steps "
            f"({run['us_per_step']:.0f} us/step); P_bat spread {metrics['spread_before_kw']:.2f}"
            f" -> {metrics['spread_after_kw']:.2f} kW"
        )
    print(f"written to {arguments.out}")


if __name__ == "__main__":
    main()
