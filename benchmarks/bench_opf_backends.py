"""Time one OPF day with both step backends, in one process, and check they give the same labels.

Usage::

    python benchmarks/bench_opf_backends.py [--run paper] [--steps 20] [--day 2020-05-02]
                                            [--config config.yaml]
                                            [--out results/benchmarks/opf_backends_K20.json]

Reads the scenario's profiles, network and day starts (``results/{run}/``, built by
``snakemake -c2 results/{run}/opf/day_starts.json``), solves the day once with each backend to
warm up (imports, model compilation, the persistent HiGHS instance), then once timed, and
reports per step: the wall time of ``solve_day`` and HiGHS's own run time. Their ratio is the
modelling overhead the performance target is about. Both backends run on the same machine in
the same minute, so the ratio between them is what to read; the absolute times move with the
machine's load. The labels of the two backends are compared (largest |f_n| and |P_inv|
differences), so a faster backend that solves a different problem shows here.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from nnems.grid.microgrid import Microgrid
from nnems.opf.days import day_problems, solve_day
from nnems.opf.step import StepSolver
from nnems.pipeline.config import scenario_config


def _timed_day(config: dict, backend: str, microgrid: Microgrid, problem, start) -> tuple:
    settings = copy.deepcopy(config)
    settings["opf"]["solver"]["backend"] = backend
    solver = StepSolver.from_config(settings, microgrid)
    solve_day(solver, problem, start, progress_every=0)  # warm-up: build and compile
    started = time.perf_counter()
    frame = solve_day(solver, problem, start, progress_every=0)
    wall = time.perf_counter() - started
    return frame, wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--day", default=None, help="YYYY-MM-DD; default the period's second day")
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    base = Path("results") / args.run
    config = scenario_config(yaml.safe_load(Path(args.config).read_text()), args.run)
    microgrid = Microgrid.from_config(config, base / "network" / "network.json")
    profiles = pd.read_parquet(base / "profiles" / "profiles_5min.parquet")
    problems = day_problems(profiles, args.steps, config["opf"]["fn_band"])
    starts = json.loads((base / "opf" / "day_starts.json").read_text())
    day = args.day or sorted(problems)[1]
    if day not in problems:
        raise SystemExit(f"day {day} is not in the period ({min(problems)} .. {max(problems)})")
    rows = {}
    frames = {}
    for backend in ("cvxpy", "highs"):
        frame, wall = _timed_day(config, backend, microgrid, problems[day], starts[day])
        frames[backend] = frame
        steps = len(frame)
        highs = float(frame["solve_time_s"].sum())
        rows[backend] = {
            "steps": steps,
            "wall_ms_per_step": wall / steps * 1e3,
            "highs_ms_per_step": highs / steps * 1e3,
            "overhead_ratio": wall / highs,
        }
        print(
            f"{backend:6s}: {rows[backend]['wall_ms_per_step']:.2f} ms a step, HiGHS "
            f"{rows[backend]['highs_ms_per_step']:.3f} ms of it (wall / HiGHS "
            f"{rows[backend]['overhead_ratio']:.1f})"
        )
    f_n = [c for c in frames["highs"].columns if c.startswith("f_n_")]
    p_inv = [c for c in frames["highs"].columns if c.startswith("P_inv_")]
    diff = {
        "f_n_pu": float(
            np.abs(frames["highs"][f_n].to_numpy() - frames["cvxpy"][f_n].to_numpy()).max()
        ),
        "P_inv_kW": float(
            np.abs(frames["highs"][p_inv].to_numpy() - frames["cvxpy"][p_inv].to_numpy()).max()
        ),
    }
    speedup = rows["cvxpy"]["wall_ms_per_step"] / rows["highs"]["wall_ms_per_step"]
    print(
        f"highs is {speedup:.1f} times faster a step; labels differ by at most "
        f"{diff['f_n_pu']:.1e} p.u. (f_n) and {diff['P_inv_kW']:.1e} kW (P_inv)"
    )
    out = args.out or Path(f"results/benchmarks/opf_backends_K{args.steps}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "run": args.run,
                "K": args.steps,
                "day": day,
                "backends": rows,
                "speedup": speedup,
                "label_difference": diff,
            },
            indent=2,
        )  # fmt: skip
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
