"""Time one NN-EMS decision against one OPF step, in the same run.

Usage::

    python benchmarks/bench_decision.py [--run paper] [--variant central_K20_h10_s0]
                                        [--steps 40] [--out results/benchmarks/decision.json]

The decision is the exported model ``results/{run}/models/{variant}/model.pt`` on one
``(4,)`` float64 sample ``(P_pv_1..3 [kW], f [p.u.])``, timed through the folded numpy
network (:class:`nnems.learning.NumpyMLP`, the controller's default path), through the
TorchScript module with numpy in and out, and with a tensor in and out; medians over
repeated blocks [us]. Batch throughput is over the month's 8928 rows [samples/s].

The OPF step is :meth:`nnems.opf.step.StepSolver.solve` on ``--steps`` consecutive rows of
``results/{run}/opf/K{K}/dataset.parquet`` (K from the variant), each warm-started from
the previous row's exact solution and SoC as in the pipeline, one HiGHS thread; its
median wall time [ms] gives the speed-up of a decision over an OPF step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import yaml
from timing import decision_timings  # benchmarks/timing.py

from nnems.grid.microgrid import Microgrid
from nnems.learning import load_controller
from nnems.opf.step import StepInputs, StepSolver
from nnems.pipeline.config import scenario_config


def time_opf_steps(config: dict, run: str, frame: pd.DataFrame, steps: int) -> dict:
    """Median wall time of warm-started OPF steps on consecutive dataset rows [ms]."""
    network = f"results/{run}/network/network.json"
    microgrid = Microgrid.from_config(config, network)
    solver = StepSolver.from_config(config, microgrid, threads=1)
    net = microgrid.network
    n_dg = net.n_dg
    start = 288 + 96  # day 2, 08:00 UTC: PV and load both present
    rows = frame.iloc[start - 1 : start + steps]
    avail = rows[[f"P_pv_avail_{i}" for i in range(1, n_dg + 1)]].to_numpy() / net.s_base_kva
    soc = rows[[f"SoC_{i}" for i in range(1, n_dg + 1)]].to_numpy()
    previous = None
    times, status = [], []
    for k in range(1, len(rows)):
        inputs = StepInputs(
            p_pv_avail=avail[k],
            load_pu=float(rows["load_pu"].iloc[k]),
            soc_prev=soc[k - 1],
            fn_lower=float(rows["fn_lower"].iloc[k]),
            fn_upper=float(rows["fn_upper"].iloc[k]),
        )
        began = time.perf_counter()
        result = solver.solve(inputs, previous)
        times.append(time.perf_counter() - began)
        status.append(result.status)
        previous = result.exact
    times_ms = 1e3 * np.asarray(times[1:])  # the first step also warms the compiled problem
    return {
        "rows": f"{rows['time'].iloc[1]} .. {rows['time'].iloc[-1]} ({len(times)} steps)",
        "median_ms": float(np.median(times_ms)),
        "mean_ms": float(times_ms.mean()),
        "min_ms": float(times_ms.min()),
        "max_ms": float(times_ms.max()),
        "first_step_ms": 1e3 * times[0],
        "statuses": {s: status.count(s) for s in sorted(set(status))},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default="paper")
    parser.add_argument("--variant", default="central_K20_h10_s0")
    parser.add_argument("--steps", type=int, default=40, help="OPF steps to time")
    parser.add_argument("--repeats", type=int, default=20000)
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks/decision.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)

    with open("config.yaml") as handle:
        config = scenario_config(yaml.safe_load(handle), args.run)
    steps_k = int(re.search(r"_K(\d+)_", args.variant).group(1))
    model_path = Path(f"results/{args.run}/models/{args.variant}/model.pt")
    frame = pd.read_parquet(f"results/{args.run}/opf/K{steps_k}/dataset.parquet")

    controller = load_controller(model_path, backend="torchscript")
    numpy_mlp = controller.numpy
    batch = frame[["P_pv_1", "P_pv_2", "P_pv_3", "f"]].to_numpy(dtype=np.float64)
    sample = batch[len(batch) // 2].copy()
    report: dict[str, object] = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "model": str(model_path),
    }
    report.update(decision_timings(controller, numpy_mlp, batch, sample, args.repeats))
    report["opf_step"] = time_opf_steps(config, args.run, frame, args.steps)
    opf_us = 1e3 * report["opf_step"]["median_ms"]
    report["speed_up_vs_opf_step"] = {path: opf_us / us for path, us in report["single_us"].items()}
    text = json.dumps(report, indent=2)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
