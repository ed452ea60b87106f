"""Time one month of the OPF for one band count K through Snakemake, from scratch.

Usage::

    python benchmarks/bench_opf_month.py [--steps 20] [--cores 2] [--run paper]
                                         [--out results/benchmarks/opf_month_K20.json]

Removes ``results/{run}/opf/K{K}/`` (the day files, the dataset and its summary), runs
``snakemake -c{cores} results/{run}/opf/K{K}/dataset.parquet`` and records its wall time,
then reads the rules' own benchmark files and the dataset:

- wall time of the month, including model building and every job's start-up;
- HiGHS time (the sum of the solver's own run times over all steps) beside the summed CPU
  time of the jobs: their ratio is the modelling overhead (cvxpy, the exact re-solves,
  Python start-up);
- peak resident memory of the largest job.
The profiles and the network must exist (they are built first if not).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--run", default="paper")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    out = args.out or Path(f"results/benchmarks/opf_month_K{args.steps}.json")
    snakemake = str(Path(sys.executable).with_name("snakemake"))
    base = Path(f"results/{args.run}")
    prerequisites = [
        str(base / "opf/day_starts.json"),
        str(base / "network/network.json"),
        str(base / "profiles/profiles_5min.parquet"),
    ]
    subprocess.run(
        [snakemake, f"-c{args.cores}", "--quiet", "all", "--", *prerequisites], check=True
    )
    shutil.rmtree(base / f"opf/K{args.steps}", ignore_errors=True)
    for old in (base / "benchmarks").glob(f"*/K{args.steps}_*.tsv"):
        old.unlink()
    target = str(base / f"opf/K{args.steps}/dataset.parquet")
    started = time.perf_counter()
    subprocess.run([snakemake, f"-c{args.cores}", "--quiet", "all", "--", target], check=True)
    wall = time.perf_counter() - started

    day_benchmarks = sorted((base / "benchmarks/solve_opf_days").glob(f"K{args.steps}_*.tsv"))
    jobs = [pd.read_csv(path, sep="\t") for path in day_benchmarks]
    jobs.append(pd.read_csv(base / f"benchmarks/assemble_opf_dataset/K{args.steps}.tsv", sep="\t"))
    table = pd.concat(jobs, ignore_index=True)
    dataset = pd.read_parquet(target)
    highs = float(dataset["solve_time_s"].sum())
    cpu = float(table["cpu_time"].sum())
    result = {
        "K": args.steps,
        "cores": args.cores,
        "steps": len(dataset),
        "wall_s": round(wall, 2),
        "jobs": len(table),
        "jobs_cpu_s": round(cpu, 2),
        "highs_s": round(highs, 2),
        "modelling_overhead_ratio": round(cpu / highs, 2),
        "per_step_ms_cpu": round(1000 * cpu / len(dataset), 3),
        "peak_rss_mb": float(table["max_rss"].max()),
        # The performance targets: the month per K in at most 15 s at -c2, the modelling
        # overhead (job CPU over HiGHS) at most 2.
        "target_wall_s": 15,
        "target_overhead_ratio": 2,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
