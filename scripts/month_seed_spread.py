"""The month in closed loop with every network of one formulation and K, from every start.

Usage::

    python scripts/month_seed_spread.py [--run paper] [--steps 20] [--formulation central-soc]
                                        [--starts default centred] [--out spread.json]

Runs each ``{formulation}_K{K}_h{hidden}_s{seed}`` of the ablation grid (``learning.hidden`` x
``learning.seeds``) as the closed-loop controller of its formulation (``nn_central``,
``nn_central_soc``, ``nn_central_load`` or ``nn_decentral_soc``; central or local as the
pipeline runs it) over the month of the scenario ``--run``, from the default start and from
each start of ``simulation.month.starts`` named (all by default), and prints what the pipeline's
month summary reports: the largest SoC spread, the hours to rebalance, the largest difference
from the OPF's spread after both have rebalanced, the voltage above the ceiling, the steps
beyond the sharing limit and the loop gain. The OPF's months are read from
``results/{run}/sim/month/`` (written by ``snakemake -c2 simulate``). It shows how much the
month depends on the network drawn, rather than on the one configured. Two processes.
"""

from __future__ import annotations

import argparse
import json
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from nnems.closed_loop.quasi_static import resample_profiles
from nnems.closed_loop.registry import MonthContext, judged_month
from nnems.grid.battery import initial_soc_pct
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.config import SOC_AWARE_CONTROLLERS, scenario_config

# Every formulation with a closed-loop controller that runs its networks.
CONTROLLERS = {
    "central": "nn_central",
    "central-pset": "nn_central",
    **{formulation: controller for controller, formulation in SOC_AWARE_CONTROLLERS.items()},
}


def _one(job: tuple[str, str, str, str, dict]) -> tuple[str, str, dict]:
    start, variant, controller, run, cfg = job
    sim = cfg["simulation"]
    microgrid = Microgrid.from_config(cfg, f"results/{run}/network/network.json")
    month = {k: v for k, v in sim["month"].items() if k != "starts"}
    soc = (
        initial_soc_pct(cfg["battery"], microgrid.n_dg)
        if start == "default"
        else np.asarray(sim["month"]["starts"][start], dtype=float)
    )
    profiles = pd.read_parquet(f"results/{run}/profiles/profiles_5min.parquet")
    folder = f"results/{run}/sim/month" + ("" if start == "default" else f"/start-{start}")
    _, metrics = judged_month(
        controller,
        MonthContext(
            microgrid, sim["controllers"], month, f"results/{run}/models/{variant}/model.pt",
            cfg, soc,
        ),
        resample_profiles(profiles, month["step_minutes"]),
        reference=pd.read_parquet(f"{folder}/opf.parquet"),
    )  # fmt: skip
    return start, variant, metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--formulation", default="central-soc", choices=sorted(CONTROLLERS))
    parser.add_argument(
        "--starts", nargs="*", default=None, help="default, names of simulation.month.starts"
    )
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cfg = scenario_config(yaml.safe_load(Path(args.config).read_text()), args.run)
    known = ["default", *cfg["simulation"]["month"]["starts"]]
    starts = known if args.starts is None else args.starts
    unknown = sorted(set(starts) - set(known))
    if unknown:
        parser.error(f"unknown starts {unknown}; known: {known}")
    learning = cfg["learning"]
    variants = [
        f"{args.formulation}_K{args.steps}_h{h}_s{s}"
        for h in learning["hidden"]
        for s in learning["seeds"]
    ]
    controller = CONTROLLERS[args.formulation]
    jobs = [(start, variant, controller, args.run, cfg) for start in starts for variant in variants]
    with Pool(2) as pool:
        results = pool.map(_one, jobs)
    report: dict[str, dict[str, dict]] = {}
    for start, variant, m in results:
        after = m["rebalancing_vs_reference"]["max_abs_diff_after_pp"]
        row = {
            "spread_max_pp": m["soc_spread_pct"]["max"],
            "rebalancing_h": m["rebalancing"]["time_h"],
            "after_max_diff_pp": after,
            "after_max_excess_pp": m["rebalancing_vs_reference"]["max_excess_after_pp"],
            "v_excess_max_pu": m["limits"]["v_excess_max_pu"],
            "sharing_beyond_limit_steps": m["limits"]["sharing_beyond_limit_steps"],
            "gain_max": m["loop"]["gain_max"],
        }
        report.setdefault(variant, {})[start] = row
        print(
            f"{start:10s} {variant:28s} spread max {row['spread_max_pp']:6.3f} pp, "
            f"rebalanced after {row['rebalancing_h']} h, then off the OPF's by {after} pp "
            f"(above it by at most {row['after_max_excess_pp']} pp), "
            f"V {row['v_excess_max_pu']:.2e} p.u. above the ceiling, "
            f"{row['sharing_beyond_limit_steps']} steps beyond the sharing limit, "
            f"gain max {row['gain_max']}"
        )
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
