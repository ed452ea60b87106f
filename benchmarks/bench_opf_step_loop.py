"""Where an OPF step's time goes: HiGHS, the exact re-solve of its label, and the modelling.

Usage::

    python benchmarks/bench_opf_step_loop.py [--run paper] [--steps 20] [--days 6]
                                             [--repeats 3] [--out FILE]

Solves the scenario's first ``--days`` days with K = ``--steps`` in this process (after one
day to warm up: imports, the model's compilation, numba's cache), ``--repeats`` times, and
splits the CPU time of the step loop into

- HiGHS's own run time (the steps' ``solve_time_s``);
- the exact droop power flow that re-solves every label (``StepSolver.exact``, timed around
  each call; with it each day's first expansion point, one solve in 288), the check that the
  issue's "every label still exact" asks for;
- the rest: the modelling, that is the linearisation, the parameters, the LP's data passed to
  HiGHS, reading its solution back, and the dataset row.

The modelling's ratio to HiGHS is the overhead the step model itself costs. The month's job
CPU over HiGHS (``benchmarks/bench_opf_month.py``) adds what lies outside the step loop: each
job's start (the interpreter, numpy, pandas, cvxpy's import and compilation), the
reconciliation and the files. Reads ``results/{run}/profiles`` and ``network`` (built by
``snakemake -c2 results/{run}/opf/day_starts.json``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pandas as pd

from nnems.grid.battery import initial_soc_pct
from nnems.grid.microgrid import Microgrid
from nnems.opf.days import day_problems, solve_days
from nnems.opf.step import StepSolver
from nnems.pipeline.config import load_yaml, scenario_config


def _timed_exact(solver: StepSolver) -> list[float]:
    """Time every exact re-solve of ``solver`` (CPU seconds, appended to the list returned)."""
    times: list[float] = []
    exact = solver.exact

    def timed(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202 - a transparent wrapper
        started = time.process_time()
        try:
            return exact(*args, **kwargs)
        finally:
            times.append(time.process_time() - started)

    solver.exact = timed  # an instance attribute: only this solver is timed
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--days", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    config = scenario_config(load_yaml(args.config), args.run)
    base = Path(f"results/{args.run}")
    problems = day_problems(
        pd.read_parquet(base / "profiles/profiles_5min.parquet"),
        args.steps,
        config["opf"]["fn_band"],
    )
    days = sorted(problems)[: args.days]
    if len(days) < args.days:
        parser.error(f"--days {args.days}: scenario {args.run} has only {len(days)} days")
    microgrid = Microgrid.from_config(config, base / "network/network.json")
    start = initial_soc_pct(config["battery"], microgrid.n_dg)
    solver = StepSolver.from_config(config, microgrid)
    solve_days(solver, [problems[days[0]]], start)  # warm-up
    exact_times = _timed_exact(solver)
    repeats = []
    for _ in range(args.repeats):
        exact_times.clear()
        cpu, wall = time.process_time(), time.perf_counter()
        frame = pd.concat(solve_days(solver, [problems[day] for day in days], start))
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        highs = float(frame["solve_time_s"].sum())
        check = float(sum(exact_times))
        modelling = cpu - highs - check
        steps = len(frame)
        repeats.append(
            {
                "steps": steps,
                "wall_ms_per_step": round(1e3 * wall / steps, 4),
                "cpu_ms_per_step": round(1e3 * cpu / steps, 4),
                "highs_ms_per_step": round(1e3 * highs / steps, 4),
                "label_check_ms_per_step": round(1e3 * check / steps, 4),
                "modelling_ms_per_step": round(1e3 * modelling / steps, 4),
                "modelling_over_highs": round(modelling / highs, 3),
                "cpu_over_highs": round(cpu / highs, 3),
            }
        )
        print(json.dumps(repeats[-1]))
    result = {"run": args.run, "K": args.steps, "days": days, "repeats": repeats}
    out = args.out or Path(f"results/benchmarks/opf_step_loop_{args.run}_K{args.steps}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
