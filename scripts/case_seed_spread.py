"""The paper's charging and discharging cases with every network of one formulation and K.

Usage::

    python scripts/case_seed_spread.py [--run paper] [--steps 20] [--formulation central]
                                       [--out spread.json]

Runs each ``{formulation}_K{K}_h{hidden}_s{seed}`` of the ablation grid (``learning.hidden`` x
``learning.seeds``) as the NN-EMS of the ``charging`` and ``discharging`` cases (as its
closed-loop controller: ``nn_central``, ``nn_central_soc``, ``nn_central_load`` or
``nn_decentral_soc``), with the
case settings of the scenario ``--run`` (``config.yaml`` with its overrides), and prints the
P_bat spread cut against the case's fixed droop trace
(``results/{run}/sim/{case}/fixed_droop.metrics.json``, written by ``snakemake -c2 simulate``).
It shows how much the case result depends on the network drawn, rather than on the one
configured as ``nn_central``. Two processes.
"""

from __future__ import annotations

import argparse
import json
from multiprocessing import Pool
from pathlib import Path

import yaml

from nnems.closed_loop.dynamics import Case, SimulationParameters, simulate
from nnems.closed_loop.metrics import case_metrics
from nnems.closed_loop.registry import CaseContext, build_case_controller
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.config import SOC_AWARE_CONTROLLERS, scenario_config

CASES = ("charging", "discharging")
MODEL_SECTIONS = ("bases", "network", "droop", "power_flow", "battery", "period", "opf")


# The formulations with a closed-loop controller of their own, and that controller (central
# or local, as the pipeline runs it).
CONTROLLERS = {
    "central": "nn_central",
    "central-pset": "nn_central",
    **{formulation: controller for controller, formulation in SOC_AWARE_CONTROLLERS.items()},
}


def _one(job: tuple[str, str, str, str, dict]) -> tuple[str, str, dict]:
    case_name, variant, controller_name, run, cfg = job
    model = {k: cfg[k] for k in MODEL_SECTIONS}
    sim = cfg["simulation"]
    network = f"results/{run}/network/network.json"
    case = Case.from_config(case_name, sim["cases"][case_name])
    pv_line = json.loads(Path(f"results/{run}/pv/pv_fit.json").read_text())
    params = SimulationParameters.from_config(sim["dynamics"], pv_line, cfg["pv"]["n_panels"])
    microgrid = case.microgrid_of(Microgrid.from_config(model, network))
    model_file = f"results/{run}/models/{variant}/model.pt"
    controller = build_case_controller(
        controller_name, CaseContext(case, microgrid, sim["controllers"], model_file, model)
    )
    frame = simulate(case, controller, microgrid, params)
    return case_name, variant, case_metrics(frame, metrics_cfg=sim["metrics"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--formulation", default="central", choices=sorted(CONTROLLERS))
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cfg = scenario_config(yaml.safe_load(Path(args.config).read_text()), args.run)
    learning = cfg["learning"]
    variants = [
        f"{args.formulation}_K{args.steps}_h{h}_s{s}"
        for h in learning["hidden"]
        for s in learning["seeds"]
    ]
    fixed = {
        case: json.loads(
            Path(f"results/{args.run}/sim/{case}/fixed_droop.metrics.json").read_text()
        )
        for case in CASES
    }
    controller = CONTROLLERS[args.formulation]
    jobs = [(case, variant, controller, args.run, cfg) for case in CASES for variant in variants]
    with Pool(2) as pool:
        results = pool.map(_one, jobs)
    report: dict[str, dict[str, dict[str, float | None]]] = {}
    for case, variant, metrics in results:
        base = fixed[case]
        cut = 100.0 * (1.0 - metrics["spread_after_kw"] / base["spread_after_kw"])
        after_step = None
        if "spread_after_load_step_mean_kw" in metrics:
            after_step = 100.0 * (
                1.0
                - metrics["spread_after_load_step_mean_kw"] / base["spread_after_load_step_mean_kw"]
            )
        report.setdefault(variant, {})[case] = {
            "cut_pct": cut,
            "cut_after_load_step_pct": after_step,
            "settling_time_s": metrics["settling_time_s"],
        }
        step = "" if after_step is None else f", after the load step {after_step:.1f} %"
        print(f"{case:12s} {variant:26s} cut {cut:6.1f} %{step}")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
