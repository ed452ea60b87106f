"""Time one month of the OPF for one band count K through Snakemake, from scratch.

Usage::

    python benchmarks/bench_opf_month.py [--steps 20] [--cores 2] [--run paper]
                                         [--configfile FILE]
                                         [--out results/benchmarks/opf_month_K20.json]

A month where the SoC limits bind on most days (the batteries a fifth of the default)::

    python benchmarks/bench_opf_month.py --configfile config/run_small_battery.yaml \
        --run small_battery

Removes the month's OPF outputs of that K (``results/{run}/opf/K{K}/days/``, the dataset, its
reconciliation record and its summary; the envelope's and the imbalance's labels and the
rebalancing study in the same folder are kept, not deleted with them), runs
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

from nnems.pipeline.config import load_yaml, scenario_config


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--run", default="paper")
    parser.add_argument("--configfile", help="a run file that selects --run (run.names)")
    parser.add_argument(
        "--target-wall-s", type=float, default=15.0,
        help="the target: 15 s for the default month, 25 s where the SoC limits bind",
    )  # fmt: skip
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    out = args.out or Path(f"results/benchmarks/opf_month_{args.run}_K{args.steps}.json")
    snakemake = [str(Path(sys.executable).with_name("snakemake")), f"-c{args.cores}", "--quiet"]
    snakemake += ["all"] + (["--configfile", args.configfile] if args.configfile else [])
    base = Path(f"results/{args.run}")
    prerequisites = [
        str(base / "opf/day_starts.json"),
        str(base / "network/network.json"),
        str(base / "profiles/profiles_5min.parquet"),
    ]
    subprocess.run([*snakemake, "--", *prerequisites], check=True)
    month = base / f"opf/K{args.steps}"
    shutil.rmtree(month / "days", ignore_errors=True)
    for name in ("dataset.parquet", "reconciliation.json", "summary.json"):
        (month / name).unlink(missing_ok=True)
    for old in (base / "benchmarks").glob(f"*/K{args.steps}_*.tsv"):
        old.unlink()
    target = str(base / f"opf/K{args.steps}/dataset.parquet")
    started = time.perf_counter()
    subprocess.run([*snakemake, "--", target], check=True)
    wall = time.perf_counter() - started

    day_benchmarks = sorted((base / "benchmarks/solve_opf_days").glob(f"K{args.steps}_*.tsv"))
    jobs = [pd.read_csv(path, sep="\t") for path in day_benchmarks]
    jobs.append(pd.read_csv(base / f"benchmarks/assemble_opf_dataset/K{args.steps}.tsv", sep="\t"))
    table = pd.concat(jobs, ignore_index=True)
    dataset = pd.read_parquet(target)
    highs = float(dataset["solve_time_s"].sum())
    cpu = float(table["cpu_time"].sum())
    reconciliation = json.loads((base / f"opf/K{args.steps}/reconciliation.json").read_text())
    battery = scenario_config(load_yaml("config.yaml"), args.run)["battery"]
    soc = dataset.filter(regex=r"^SoC_\d+$").to_numpy()
    # How often the limits bind: a battery within 0.01 % of its SoC floor or ceiling.
    at_limit = (soc <= battery["soc_min_pct"] + 0.01) | (soc >= battery["soc_max_pct"] - 0.01)
    days = pd.DatetimeIndex(dataset["time"]).tz_convert("UTC").strftime("%Y-%m-%d")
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
        "days_resolved": reconciliation["days_resolved"],
        "days_with_a_battery_at_its_soc_limit": int(
            pd.Series(at_limit.any(axis=1)).groupby(days).any().sum()
        ),
        # The performance targets: the month per K in at most 15 s at -c2 (25 s where the SoC
        # limits bind), the modelling overhead (job CPU over HiGHS) at most 2.
        "target_wall_s": args.target_wall_s,
        "target_overhead_ratio": 2,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
