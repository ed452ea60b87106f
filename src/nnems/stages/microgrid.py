"""Build the modelled microgrid (network, droop, loads) from a scenario's configuration."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nnems.grid.network import Network, cigre_lv_microgrid, network_from_dict, network_to_dict
from nnems.grid.powerflow import DroopParams, LoadModel
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import write_json_atomic


def build_network(config: Mapping[str, Any]) -> Network:
    """The CIGRE LV residential feeder of the configuration (imports pandapower)."""
    bases, network = config["bases"], config["network"]
    return cigre_lv_microgrid(
        loads_kw_kvar={
            int(x["bus"]): (float(x["p_kw"]), float(x["q_kvar"])) for x in network["loads"]
        },
        dg_buses=list(network["dg_buses"]),
        s_base_kva=bases["s_base_kva"],
        v_base_kv=bases["v_base_v"] / 1000.0,
        f_base_hz=bases["f_base_hz"],
    )


def microgrid_from_config(
    config: Mapping[str, Any], network_file: str | Path | None = None
) -> tuple[Network, DroopParams, LoadModel]:
    """Network, droop parameters and load model of the sections ``bases``, ``network``,
    ``droop`` (the rest of the configuration is not read).

    ``network_file`` (written by the rule ``build_network``) spares a job the import of
    pandapower, which costs more than a day of OPF steps.
    """
    bases, network, droop = config["bases"], config["network"], config["droop"]
    if network_file is not None:
        net = network_from_dict(json.loads(Path(network_file).read_text()))
    else:
        net = build_network(config)
    droop_params = DroopParams.from_physical(
        droop["m_p_rad_s_per_kw"],
        droop["n_q_v_per_kvar"],
        v_n_pu=droop["v_n_pu"],
        s_base_kva=bases["s_base_kva"],
        v_base_v=bases["v_base_v"],
        f_base_hz=bases["f_base_hz"],
    )
    load_model = LoadModel(**{k: float(v) for k, v in network["load_model"].items()})
    return net, droop_params, load_model


def step_solver_from_config(
    config: Mapping[str, Any],
    network_file: str | Path | None = None,
    *,
    threads: int = 1,
    capacity_ah: float | None = None,
    step_hours: float | None = None,
):
    """The step OPF (:class:`nnems.opf.step.StepSolver`) of the sections ``bases``, ``network``,
    ``droop``, ``power_flow``, ``battery``, ``period`` and ``opf``.

    ``capacity_ah`` [Ah] and ``step_hours`` [h] replace the battery's capacity and the
    period's step (the closed-loop cases' small batteries and EMS sample period).
    """
    from dataclasses import replace

    from nnems.opf.step import OpfSettings, StepSolver  # cvxpy: only for the jobs that solve

    net, droop, load_model = microgrid_from_config(config, network_file)
    settings = OpfSettings.from_config(config, threads=threads)
    if capacity_ah is not None:
        settings = replace(settings, capacity_ah=capacity_ah)
    if step_hours is not None:
        settings = replace(settings, step_hours=step_hours)
    return StepSolver(
        net,
        droop,
        settings,
        load_model,
        power_flow_tol=config["power_flow"]["tolerance_pu"],
        power_flow_max_iter=config["power_flow"]["max_iterations"],
    )


def build_network_job(*, model: Mapping[str, Any], out: str, job: Job) -> None:
    """Write the per-unit network (buses, lines, loads, DGs) as JSON."""
    with job.tracked() as run:
        net = build_network(model)
        write_json_atomic(network_to_dict(net), out)
        run.log_metrics(
            {
                "n_bus": net.n_bus,
                "n_line": net.n_line,
                "total_rated_load_kW": net.total_rated_load_kw,
                "total_rated_load_kvar": net.total_rated_load_kvar,
            }
        )
        run.log_artifact(out)
