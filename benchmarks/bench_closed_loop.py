"""Run and time the closed-loop stage without Snakemake: the 40 s cases and the month.

Usage::

    python benchmarks/bench_closed_loop.py [--models results/paper/models]
        [--run paper] [--out results/paper/benchmarks/closed_loop.json]
        [--cases charging,discharging,charging_decentralised] [--month]
        [--month-controllers fixed_droop,nn_central,...]

``--cases ""`` runs no case (the month only).

Reads ``config.yaml`` (its ``simulation`` section), then calls the stage functions of
``nnems.stages.simulation``
with the same inputs and outputs as the rules (``results/{run}/sim/...``,
``results/{run}/figures/fig_sim_*.png``). ``--models`` is the folder holding
``{variant}/model.pt`` (a stand-in folder may be given while the learning stage runs).
The JSON report holds the wall time of every case x controller (target: at most 20 s for
one 40 s case with one controller) and of every controller's month (target: 60 s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import yaml

from nnems.pipeline.config import scenario_config
from nnems.pipeline.job import untracked
from nnems.stages.simulation import (
    plot_sim_case,
    plot_sim_month,
    simulate_case,
    simulate_month,
    summarise_sim_cases,
    summarise_sim_month,
)

MODEL_SECTIONS = ("bases", "network", "droop", "power_flow", "battery", "period", "opf")


def load_config(root: Path, run: str) -> dict:
    """The scenario's configuration: config.yaml with its overrides."""
    return scenario_config(yaml.safe_load((root / "config.yaml").read_text()), run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument("--models", default=None)
    parser.add_argument("--out", default=None)
    parser.add_argument("--cases", default=None)
    parser.add_argument("--month", action="store_true")
    parser.add_argument("--month-controllers", default=None)
    args = parser.parse_args()
    root = Path(__file__).resolve().parents[1]
    os.chdir(root)
    config = load_config(root, args.run)
    sim = config["simulation"]
    model = {key: config[key] for key in MODEL_SECTIONS}
    run = args.run
    base = Path(f"results/{run}")
    models = Path(args.models) if args.models else base / "models"
    network = str(base / "network/network.json")
    pv_fit = str(base / "pv/pv_fit.json")
    report: dict = {
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpu_count": os.cpu_count(),
        },
        "models": str(models),
        "cases": {},
        "month": {},
    }

    def model_file(controller: str) -> str | None:
        variant = sim["controllers"]["models"].get(controller)
        return None if variant is None else str(models / variant / "model.pt")

    if args.cases is None:
        cases = list(sim["cases"])
    else:
        cases = [case for case in args.cases.split(",") if case]
    metric_files = []
    for case in cases:
        spec = sim["cases"][case]
        for controller in spec["controllers"]:
            out = base / f"sim/{case}/{controller}"
            started = time.perf_counter()
            metrics = simulate_case(
                case=case, controller=controller, case_spec=spec, dynamics=sim["dynamics"],
                controllers=sim["controllers"], metrics=sim["metrics"], model=model,
                n_panels=config["pv"]["n_panels"],
                network=network, pv_fit=pv_fit, model_file=model_file(controller),
                out_frame=f"{out}.parquet", out_metrics=f"{out}.metrics.json",
                job=untracked("simulate_case"),
            )  # fmt: skip
            wall = time.perf_counter() - started
            report["cases"].setdefault(case, {})[controller] = {
                "wall_s_job": wall,
                "wall_s_simulate": metrics["wall_s"],
                "spread_before_kw": metrics["spread_before_kw"],
                "spread_after_kw": metrics["spread_after_kw"],
                "spread_reduction_pct": metrics["spread_reduction_pct"],
            }
            metric_files.append(f"{out}.metrics.json")
        plot_sim_case(
            case=case, fixed=str(base / f"sim/{case}/fixed_droop.parquet"),
            ems=str(base / f"sim/{case}/{spec['ems']}.parquet"), ems_label=spec["ems"],
            out=str(base / f"figures/fig_sim_{case}.png"), job=untracked("plot_sim_case"),
        )  # fmt: skip
    if metric_files:
        summary = summarise_sim_cases(
            metrics=metric_files, targets=sim["metrics"], out=str(base / "sim/cases_summary.json"),
            job=untracked("summarise_sim_cases"),
        )  # fmt: skip
        report["case_targets"] = summary["targets"]
    if args.month:
        names = (
            args.month_controllers.split(",")
            if args.month_controllers
            else sim["month"]["controllers"]
        )
        for controller in names:
            started = time.perf_counter()
            simulate_month(
                controller=controller, profiles=str(base / "profiles/profiles_5min.parquet"),
                month=sim["month"], controllers=sim["controllers"], model=model, network=network,
                model_file=model_file(controller),
                out=str(base / f"sim/month/{controller}.parquet"),
                job=untracked("simulate_month"),
            )  # fmt: skip
            report["month"][controller] = {"wall_s": time.perf_counter() - started}
        frames = [str(base / f"sim/month/{c}.parquet") for c in sim["month"]["controllers"]]
        frames = [f for f in frames if Path(f).exists()]
        summarise_sim_month(
            frames=frames, month=sim["month"], model=model, network=network,
            out_summary=str(base / "sim/month/summary.json"),
            out_table=str(base / "sim/month/summary.md"), job=untracked("summarise_month"),
        )  # fmt: skip
        plot_sim_month(
            frames=frames, out=str(base / "figures/fig_sim_month_soc_spread.png"),
            job=untracked("plot_month"),
        )  # fmt: skip
    out = Path(args.out) if args.out else base / "benchmarks/closed_loop.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
