"""The PV-feedforward droop's month at other SoC gains, from every unequal start.

Usage::

    python scripts/pv_feedforward_gain.py [--run paper] [--gains 0 1e-6 3e-6 5e-6 7e-6 1e-5]
                                          [--starts imbalanced centred] [--out gains.json]

Runs ``pv_feedforward_droop`` (``f_n_i = f_ref + m_p,i P_pv_i / S_base + k (SoC_i - SoC_ref)``,
``nnems.closed_loop.controllers.PvFeedforwardDroop``) over the month of the scenario ``--run``
from each named start of ``simulation.month.starts`` at each gain ``k`` [p.u. per %], and prints
the hours to rebalance below ``simulation.month.rebalancing_threshold_pp``, the voltage above the
ceiling and the steps beyond the sharing limit, judged as the pipeline judges every month
(``nnems.closed_loop.registry.judged_month``, against the OPF's month from that start in
``results/{run}/sim/month/start-{start}/opf.parquet``, written by ``snakemake -c2 simulate``).
It tells how fast the communication-free structure of ``decentral-soc`` rebalances with a
proportional SoC term at the voltage excess a learned share runs at. Two processes.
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
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.config import scenario_config


def _one(job: tuple[str, float, str, dict]) -> tuple[str, float, dict]:
    start, gain, run, cfg = job
    sim = cfg["simulation"]
    microgrid = Microgrid.from_config(cfg, f"results/{run}/network/network.json")
    month = {k: v for k, v in sim["month"].items() if k != "starts"}
    settings = {**sim["controllers"]["pv_feedforward_droop"], "k_soc_pu_per_pct": gain}
    profiles = pd.read_parquet(f"results/{run}/profiles/profiles_5min.parquet")
    _, metrics = judged_month(
        "pv_feedforward_droop",
        MonthContext(
            microgrid, {**sim["controllers"], "pv_feedforward_droop": settings}, month, None,
            cfg, np.asarray(sim["month"]["starts"][start], dtype=float),
        ),
        resample_profiles(profiles, month["step_minutes"]),
        reference=pd.read_parquet(f"results/{run}/sim/month/start-{start}/opf.parquet"),
    )  # fmt: skip
    return start, gain, metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument(
        "--gains", nargs="+", type=float, default=[0.0, 1e-6, 3e-6, 5e-6, 7e-6, 1e-5]
    )
    parser.add_argument(
        "--starts", nargs="*", default=None, help="names of simulation.month.starts"
    )
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cfg = scenario_config(yaml.safe_load(Path(args.config).read_text()), args.run)
    known = list(cfg["simulation"]["month"]["starts"])
    starts = known if args.starts is None else args.starts
    unknown = sorted(set(starts) - set(known))
    if unknown:
        parser.error(f"unknown starts {unknown}; known: {known}")
    negative = [g for g in args.gains if g < 0]
    if negative:
        parser.error(f"the SoC gains must not be negative, got {negative}")
    jobs = [(start, gain, args.run, cfg) for start in starts for gain in args.gains]
    with Pool(2) as pool:
        results = pool.map(_one, jobs)
    report: dict[str, dict[str, dict]] = {}
    for start, gain, m in results:
        row = {
            "rebalancing_h": m["rebalancing"]["time_h"],
            "v_excess_max_pu": m["limits"]["v_excess_max_pu"],
            "sharing_beyond_limit_steps": m["limits"]["sharing_beyond_limit_steps"],
        }
        report.setdefault(start, {})[f"{gain:g}"] = row
        print(
            f"{start:10s} k {gain:8.1e} p.u./%: rebalanced after {row['rebalancing_h']} h, "
            f"V {row['v_excess_max_pu']:.2e} p.u. above the ceiling, "
            f"{row['sharing_beyond_limit_steps']} steps beyond the sharing limit"
        )
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
