"""Stage 6: closed-loop simulation, the paper's 40 s cases and the month in closed loop.

- :func:`simulate_case_job`: one case x controller in the reduced-order dynamic model
  (``nnems.closed_loop.dynamics``), ``results/{run}/sim/{case}/{controller}.parquet`` and
  ``{controller}.metrics.json`` (one metrics file per case and controller, so that every
  simulation is its own job);
- :func:`summarise_cases_job`: every case's metrics against fixed droop and the targets,
  ``results/{run}/sim/cases_summary.json``;
- :func:`plot_case_job`: the paper's figure of a case (NN-EMS dotted, fixed droop solid);
- :func:`simulate_month_job`: one controller over the month, quasi-static
  (``nnems.closed_loop.quasi_static``), ``results/{run}/sim/month/{controller}.parquet``;
- :func:`summarise_month_job`: the month's table, regret against the OPF, loop stability
  and SoC drift, ``results/{run}/sim/month/summary.json`` and ``summary.md``;
- :func:`plot_month_job`: SoC spread over the month per controller.

Controllers by name (:data:`CONTROLLERS`): ``fixed_droop``; ``nn_central`` (the paper's
centralised network, sampled every ``T_s`` with a communication delay); ``nn_decentral``
and ``nn_decentral_best`` (local: each DG samples its own frequency every
``decentral_sample_period_s``, no delay); ``soc_adaptive_droop`` (Lu et al. 2015,
local, continuous); ``opf`` (the MILP step solved at each EMS sample with the case's
capacity and ``T_s`` as its step, applied with the same delay as the central NN).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from nnems.closed_loop.controllers import (
    Controller,
    FixedDroop,
    LocalFromJoint,
    OpfInTheLoop,
    PolicyFromCallable,
    SampledController,
    SocAdaptiveDroop,
)
from nnems.closed_loop.dynamics import Case, Event, SimulationParameters, simulate
from nnems.closed_loop.metrics import balancing_metrics, p_bat_spread, window_mean
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import write_json_atomic, write_parquet_atomic
from nnems.pipeline.tracking import flatten_metrics
from nnems.stages.microgrid import microgrid_from_config, step_solver_from_config

logger = logging.getLogger(__name__)

__all__ = [
    "CONTROLLERS",
    "build_case",
    "build_case_controller",
    "case_metrics",
    "plot_case_job",
    "plot_month_job",
    "simulate_case_job",
    "simulate_month_job",
    "simulation_parameters",
    "summarise_cases_job",
    "summarise_month_job",
]

CONTROLLERS = (
    "fixed_droop",
    "nn_central",
    "nn_decentral",
    "nn_decentral_best",
    "soc_adaptive_droop",
    "opf",
)
NN_CONTROLLERS = ("nn_central", "nn_decentral", "nn_decentral_best")


# -- building cases and controllers -----------------------------------------------------------


def simulation_parameters(
    dynamics: Mapping[str, Any], model: Mapping[str, Any], network: str, pv_fit: str | None
) -> SimulationParameters:
    """``SimulationParameters`` from ``simulation.dynamics`` and the model sections.

    Battery voltage and efficiencies come from ``battery``, droop and load model from the
    microgrid, the PV line from the fitted ``pv_fit.json`` (or the paper's defaults).
    """
    _, droop, load_model = microgrid_from_config(model, network)
    pv: dict[str, float] = {}
    if pv_fit is not None:
        fit = json.loads(Path(pv_fit).read_text())
        pv = {"pv_c1": float(fit["c1"]), "pv_c2": float(fit["c2"])}
    battery = model["battery"]
    return SimulationParameters(
        omega_c_rad_s=dynamics["omega_c_rad_s"],
        tau_pv_s=dynamics["tau_pv_s"],
        dt_s=dynamics["dt_s"],
        output_interval_s=dynamics["output_interval_s"],
        method=dynamics["method"],
        network_tol_pu=dynamics["network_tol_pu"],
        network_max_iter=dynamics["network_max_iter"],
        v_bat_v=battery["v_bat_v"],
        capacity_ah=battery["capacity_ah"],
        eta_charge=battery["eta_charge"],
        eta_discharge=battery["eta_discharge"],
        droop=droop,
        load_model=load_model,
        n_panels=int(dynamics["n_panels"]),
        **pv,
    )


def build_case(name: str, spec: Mapping[str, Any]) -> Case:
    """A ``Case`` from its configuration (``simulation.cases.<name>``)."""
    events = []
    for event in spec["events"]:
        kind = event["kind"]
        if kind == "irradiation":
            events.append(Event.irradiation_step(event["t_s"], event["dg"], event["irr_w_m2"]))
        elif kind == "load":
            events.append(
                Event.load_step(event["t_s"], event["bus"], event["p_kw"], event["q_kvar"])
            )
        elif kind == "enable":
            events.append(Event.controller_enable(event["t_s"]))
        else:
            raise ValueError(f"case {name}: unknown event kind {kind!r}")
    return Case(
        name=name,
        duration_s=spec["duration_s"],
        irr_w_m2=tuple(spec["irr_w_m2"]),
        load_scale=spec["load_scale"],
        soc_pct=tuple(spec["soc_pct"]),
        f_n=spec["f_n_pu"],
        events=tuple(events),
        capacity_ah=spec["capacity_ah"],
    )


def _nn_policy(controller: str, model_file: str) -> PolicyFromCallable:
    from nnems.learning import load_controller

    joint = load_controller(model_file, backend="numpy")
    if controller == "nn_central":
        return PolicyFromCallable(joint, inputs="central")
    return PolicyFromCallable(LocalFromJoint(joint), inputs="decentral")


def build_case_controller(
    controller: str,
    case: Case,
    controllers: Mapping[str, Any],
    *,
    model_file: str | None = None,
    model: Mapping[str, Any] | None = None,
    network: str | None = None,
) -> Controller:
    """The named controller for a 40 s case (``simulation.controllers``).

    Parameters
    ----------
    controller : str
        One of :data:`CONTROLLERS`.
    case : Case
        Its fixed ``f_n``, initial SoC, enable time and capacity parameterise the
        controllers.
    controllers : mapping
        ``simulation.controllers``: ``ems`` (``sample_period_s``, ``delay_s``),
        ``soc_adaptive_droop`` and ``opf`` settings.
    model_file : str, optional
        The TorchScript model of an NN controller.
    model, network : optional
        ``opf_model_params`` and the network file, for the OPF.
    """
    enable = case.enable_t_s if case.enable_t_s is not None else 0.0
    ems = controllers["ems"]
    f_n_fixed = case.f_n
    if controller == "fixed_droop":
        return FixedDroop(f_n_fixed)
    if controller in NN_CONTROLLERS:
        if model_file is None:
            raise ValueError(f"{controller} needs a model file")
        if controller == "nn_central":
            period, delay = ems["sample_period_s"], ems["delay_s"]
        else:
            period, delay = ems["decentral_sample_period_s"], 0.0
        return SampledController(_nn_policy(controller, model_file), period, delay, enable)
    if controller == "soc_adaptive_droop":
        cfg = controllers["soc_adaptive_droop"]
        return SocAdaptiveDroop(
            f_n_fixed,
            k_soc_pu_per_pct=cfg["k_soc_pu_per_pct"],
            soc_ref_pct=float(np.mean(case.soc_pct)),
            f_n_min=cfg["f_n_min_pu"],
            f_n_max=cfg["f_n_max_pu"],
        )
    if controller == "opf":
        if model is None or network is None:
            raise ValueError("the OPF controller needs the model configuration and network")
        cfg = controllers["opf"]
        band = model["opf"]["fn_band"]
        capacity = case.capacity_ah if case.capacity_ah is not None else model["battery"][
            "capacity_ah"]  # fmt: skip
        period = cfg["sample_period_s"]
        solver = step_solver_from_config(
            model, network, capacity_ah=capacity, step_hours=period / 3600.0
        )
        policy = OpfInTheLoop(
            solver,
            cfg["steps"],
            band["low_pu"],
            band["high_pu"],
            band["higher_load_lower_band"],
            cfg["load_norm_pu"],
        )
        return SampledController(policy, period, ems["delay_s"], enable)
    raise ValueError(f"unknown controller {controller!r}; known: {CONTROLLERS}")


# -- the 40 s cases ----------------------------------------------------------------------------


def case_metrics(frame: pd.DataFrame, *, metrics_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """``balancing_metrics`` plus the hold through the load step and the loop flag.

    Added to ``nnems.closed_loop.metrics.balancing_metrics``: ``spread_max_after_kw`` (largest
    spread from ``enable + settle_s`` to the load step or the end), ``spread_after_load_step
    _mean_kw`` and ``_max_kw`` (from ``t_ls + load_step_settle_s`` to the end),
    ``loop_converged``: the set-points moved by at most ``loop_tol_pu`` over the last
    ``final_window_s`` before the load step (or the end) and before the end, with
    ``f_n_drift_final_pu`` the largest such movement.
    """
    enable = frame.attrs.get("enable_t_s")
    load_step = frame.attrs.get("load_step_t_s")
    settle = metrics_cfg["settle_s"]
    window = metrics_cfg["final_window_s"]
    metrics: dict[str, Any] = balancing_metrics(
        frame,
        settle_s=settle,
        before_window_s=metrics_cfg["before_window_s"],
        load_step_settle_s=metrics_cfg["load_step_settle_s"],
        final_window_s=window,
    )
    t = frame["t"].to_numpy()
    spread = p_bat_spread(frame).to_numpy()
    end = float(t[-1])
    stop = end if load_step is None else float(load_step)
    inside = (t >= enable + settle - 1e-9) & (t < stop - 1e-9)
    metrics["spread_max_after_kw"] = float(spread[inside].max()) if inside.any() else None
    if load_step is not None:
        start = float(load_step) + metrics_cfg["load_step_settle_s"]
        metrics["spread_after_load_step_mean_kw"] = window_mean(t, spread, start, end)
        after = t >= start - 1e-9
        metrics["spread_after_load_step_max_kw"] = float(spread[after].max())
    f_n = frame[[c for c in frame.columns if c.startswith("f_n_")]].to_numpy()
    drift = 0.0
    for stop_t in {stop, end}:
        last = (t >= stop_t - window - 1e-9) & (t < stop_t - 1e-9)
        if stop_t == end:
            last |= t >= end - 1e-9
        if last.any():
            drift = max(drift, float((f_n[last].max(axis=0) - f_n[last].min(axis=0)).max()))
    metrics["f_n_drift_final_pu"] = drift
    metrics["loop_converged"] = bool(drift <= metrics_cfg["loop_tol_pu"])
    return metrics


def simulate_case_job(
    *,
    case: str,
    controller: str,
    simulation: Mapping[str, Any],
    model: Mapping[str, Any],
    network: str,
    pv_fit: str | None,
    model_file: str | None,
    out_frame: str,
    out_metrics: str,
    job: Job,
) -> dict[str, Any]:
    """Simulate one case with one controller; write the trace and its metrics."""
    with job.tracked() as run:
        the_case = build_case(case, simulation["cases"][case])
        params = simulation_parameters(simulation["dynamics"], model, network, pv_fit)
        net, _, _ = microgrid_from_config(model, network)
        ctrl = build_case_controller(
            controller,
            the_case,
            simulation["controllers"],
            model_file=model_file,
            model=model,
            network=network,
        )
        started = time.perf_counter()
        frame = simulate(the_case, ctrl, params, net)
        wall_s = time.perf_counter() - started
        metrics = case_metrics(frame, metrics_cfg=simulation["metrics"])
        metrics.update({"case": case, "controller": controller, "wall_s": wall_s})
        inner = getattr(ctrl, "inner", None)
        if isinstance(inner, OpfInTheLoop):
            solved = [entry for entry in inner.log if "failed" not in entry]
            metrics["opf"] = {
                "samples": len(inner.log),
                "failed": len(inner.log) - len(solved),
                "curtail_kw_max": max((e["curtail_kw"] for e in solved), default=None),
                "shed_kw_max": max((e["shed_kw"] for e in solved), default=None),
                "solve_time_s_total": float(sum(e["solve_time_s"] for e in solved)),
                "slacks_applied": False,
            }
        write_parquet_atomic(frame, out_frame)
        write_json_atomic(metrics, out_metrics)
        run.log_metrics(flatten_metrics(metrics, finite_only=True))
        run.log_artifact(out_metrics)
        logger.info(
            "%s / %s: P_bat spread %.3f -> %.3f kW (%.1f %%), settling %.2f s, loop %s, "
            "%.1f s wall",
            case,
            controller,
            metrics["spread_before_kw"],
            metrics["spread_after_kw"],
            metrics["spread_reduction_pct"],
            metrics["settling_time_s"],
            "converged" if metrics["loop_converged"] else "not converged",
            wall_s,
        )
    return metrics


def summarise_cases(
    metrics: Mapping[str, Mapping[str, Mapping[str, Any]]],
    *,
    target_reduction_pct: float,
    target_within_s: float,
) -> dict[str, Any]:
    """Every case x controller against fixed droop, and the paper's balancing target.

    ``reduction_vs_fixed_pct``: ``100 (1 - spread_after / spread_after_fixed)`` over the
    same window (``enable + settle_s`` to the load step or the end); with a load step,
    ``reduction_vs_fixed_after_load_step_pct`` likewise after it. The target (issue 5):
    the central NN-EMS cuts the spread by at least ``target_reduction_pct`` within
    ``target_within_s`` of enable (the after window starts there) and holds it through
    the load step.
    """
    summary: dict[str, Any] = {"cases": {}, "targets": {}}
    for case, per_controller in metrics.items():
        fixed = per_controller.get("fixed_droop")
        rows = {}
        for controller, m in per_controller.items():
            row = {
                key: m.get(key)
                for key in (
                    "spread_before_kw",
                    "spread_after_kw",
                    "spread_reduction_pct",
                    "spread_max_after_kw",
                    "soc_dif_slope_before_pct_per_s",
                    "soc_dif_slope_after_pct_per_s",
                    "settling_time_s",
                    "spread_after_load_step_mean_kw",
                    "spread_after_load_step_max_kw",
                    "f_min",
                    "f_max",
                    "v_min",
                    "v_max",
                    "loop_converged",
                    "wall_s",
                )
                if key in m
            }
            if fixed is not None:
                row["reduction_vs_fixed_pct"] = 100.0 * (
                    1.0 - m["spread_after_kw"] / fixed["spread_after_kw"]
                )
                if "spread_after_load_step_mean_kw" in m:
                    row["reduction_vs_fixed_after_load_step_pct"] = 100.0 * (
                        1.0
                        - m["spread_after_load_step_mean_kw"]
                        / fixed["spread_after_load_step_mean_kw"]
                    )
                    row["reduction_vs_fixed_worst_after_load_step_pct"] = 100.0 * (
                        1.0
                        - m["spread_after_load_step_max_kw"]
                        / fixed["spread_after_load_step_mean_kw"]
                    )
            rows[controller] = row
        summary["cases"][case] = rows
        central = rows.get("nn_central")
        if central is not None and "reduction_vs_fixed_pct" in central:
            met = central["reduction_vs_fixed_pct"] >= target_reduction_pct
            if "reduction_vs_fixed_after_load_step_pct" in central:
                met = met and central["reduction_vs_fixed_after_load_step_pct"] >= (
                    target_reduction_pct
                )
            summary["targets"][case] = {
                "target": f"nn_central cuts the P_bat spread by >= {target_reduction_pct} % "
                f"vs fixed droop from {target_within_s} s after enable, through the load step",
                "reduction_pct": central["reduction_vs_fixed_pct"],
                "reduction_after_load_step_pct": central.get(
                    "reduction_vs_fixed_after_load_step_pct"
                ),
                "met": bool(met),
            }
    return summary


def summarise_cases_job(
    *, metrics: Sequence[str], simulation: Mapping[str, Any], out: str, job: Job
) -> dict[str, Any]:
    """Collect every ``{controller}.metrics.json`` into ``cases_summary.json``."""
    with job.tracked() as run:
        table: dict[str, dict[str, Any]] = {}
        for path in metrics:
            m = json.loads(Path(path).read_text())
            table.setdefault(m["case"], {})[m["controller"]] = m
        cfg = simulation["metrics"]
        summary = summarise_cases(
            table,
            target_reduction_pct=cfg["target_reduction_pct"],
            target_within_s=cfg["settle_s"],
        )
        write_json_atomic(summary, out)
        run.log_metrics(flatten_metrics(summary, finite_only=True))
        run.log_artifact(out)
        for case, target in summary["targets"].items():
            logger.info(
                "%s: nn_central cuts the spread by %.1f %% vs fixed droop (after the load "
                "step: %s) -> target %s",
                case,
                target["reduction_pct"],
                target["reduction_after_load_step_pct"],
                "met" if target["met"] else "NOT met",
            )
    return summary


def plot_case_job(*, case: str, fixed: str, ems: str, ems_label: str, out: str, job: Job) -> None:
    """The paper's figure of one case: the NN-EMS dotted against fixed droop solid."""
    from nnems.figures.simulation import plot_case

    with job.tracked() as run:
        plot_case(
            pd.read_parquet(fixed),
            pd.read_parquet(ems),
            out=out,
            ems_label=ems_label,
            title=f"{case}: {ems_label} (dotted) vs fixed droop (solid)",
        )
        run.log_artifact(out)


# -- the month in closed loop -------------------------------------------------------------


def _battery(model: Mapping[str, Any]):
    from nnems.closed_loop.quasi_static import BatteryLimits

    battery = model["battery"]
    return BatteryLimits(
        v_bat_v=battery["v_bat_v"],
        capacity_ah=battery["capacity_ah"],
        soc_min_pct=battery["soc_min_pct"],
        soc_max_pct=battery["soc_max_pct"],
        eta_charge=battery["eta_charge"],
        eta_discharge=battery["eta_discharge"],
    )


def run_month(
    *,
    controller: str,
    profiles: pd.DataFrame,
    simulation: Mapping[str, Any],
    model: Mapping[str, Any],
    network: str,
    model_file: str | None = None,
    progress_every: int = 0,
) -> pd.DataFrame:
    """One controller over the month (``simulation.month``), from ``battery.soc_initial``."""
    from nnems.closed_loop.quasi_static import (
        LoopSettings,
        MonthPlant,
        closed_loop_month,
        opf_month,
        resample_profiles,
    )
    from nnems.opf.days import step_bands

    month = simulation["month"]
    profiles = resample_profiles(profiles, month["step_minutes"])
    battery = _battery(model)
    soc0 = model["battery"]["soc_initial_pct"]
    f_n0 = month["fixed_droop_f_n_pu"]
    if controller == "opf":
        solver = step_solver_from_config(
            model,
            network,
            capacity_ah=model["battery"]["capacity_ah"],
            step_hours=month["step_minutes"] / 60.0,
        )
        lower, upper = step_bands(
            profiles["load_pu"].to_numpy(), month["opf_steps"], model["opf"]["fn_band"]
        )
        return opf_month(
            profiles, solver, lower, upper, battery, soc0, f_n_initial=f_n0,
            progress_every=progress_every, label=f"month {controller}",
        )  # fmt: skip
    net, droop, load_model = microgrid_from_config(model, network)
    plant = MonthPlant(
        net,
        droop,
        load_model,
        model["power_flow"]["tolerance_pu"],
        model["power_flow"]["max_iterations"],
    )
    fp = month["fixed_point"]
    loop = LoopSettings(
        sample_period_s=simulation["controllers"]["ems"]["sample_period_s"],
        tol_pu=fp["tol_pu"],
        max_iter=fp["max_iter"],
        fd_step_pu=fp["fd_step_pu"],
        loop_gain=controller in NN_CONTROLLERS,
    )
    if controller == "fixed_droop":
        ctrl: Controller = FixedDroop(f_n0)
    elif controller == "soc_adaptive_droop":
        cfg = simulation["controllers"]["soc_adaptive_droop"]
        ctrl = SocAdaptiveDroop(
            f_n0,
            k_soc_pu_per_pct=cfg["k_soc_pu_per_pct"],
            soc_ref_pct=month["soc_ref_pct"],
            f_n_min=cfg["f_n_min_pu"],
            f_n_max=cfg["f_n_max_pu"],
        )
    elif controller in NN_CONTROLLERS:
        if model_file is None:
            raise ValueError(f"{controller} needs a model file")
        ctrl = _nn_policy(controller, model_file)
    else:
        raise ValueError(f"unknown controller {controller!r}; known: {CONTROLLERS}")
    return closed_loop_month(
        profiles, ctrl, plant, battery, soc0, loop=loop, f_n_initial=f_n0,
        progress_every=progress_every, label=f"month {controller}",
    )  # fmt: skip


def simulate_month_job(
    *,
    controller: str,
    profiles: str,
    simulation: Mapping[str, Any],
    model: Mapping[str, Any],
    network: str,
    model_file: str | None,
    out: str,
    job: Job,
) -> None:
    """One controller driving the month; write its trace."""
    with job.tracked() as run:
        started = time.perf_counter()
        frame = run_month(
            controller=controller,
            profiles=pd.read_parquet(profiles),
            simulation=simulation,
            model=model,
            network=network,
            model_file=model_file,
            progress_every=1000,
        )
        wall_s = time.perf_counter() - started
        frame.attrs["wall_s"] = wall_s
        write_parquet_atomic(frame, out)
        run.log_metrics({"wall_s": wall_s, "steps": float(len(frame))})
        logger.info("month %s: %d steps in %.1f s", controller, len(frame), wall_s)


def month_summary(
    frames: Mapping[str, pd.DataFrame],
    *,
    simulation: Mapping[str, Any],
    model: Mapping[str, Any],
) -> dict[str, Any]:
    """The month's metrics per controller, the regret against the OPF, stability, drift."""
    from nnems.closed_loop.quasi_static import month_metrics, soc_spread

    opf_cfg = model["opf"]
    reference = frames.get("opf")
    battery = _battery(model)
    summary: dict[str, Any] = {"controllers": {}}
    for name, frame in frames.items():
        metrics = month_metrics(
            frame,
            battery=battery,
            f_band=(opf_cfg["f_min_pu"], opf_cfg["f_max_pu"]),
            v_band=(opf_cfg["v_min_pu"], opf_cfg["v_max_pu"]),
            penalties=(
                opf_cfg["penalties"]["curtailment_per_kw"],
                opf_cfg["penalties"]["shedding_per_kw"],
            ),
            reference=reference if name != "opf" else None,
        )
        if "wall_s" in frame.attrs:
            metrics["wall_s"] = float(frame.attrs["wall_s"])
        summary["controllers"][name] = metrics
    # Loop stability (issue 5, item 6), per learned controller.
    stability = {}
    for name, frame in frames.items():
        gain = frame["loop_gain"].to_numpy(dtype=float)
        if not np.isfinite(gain).any():
            continue
        worst = int(np.nanargmax(gain))
        row = frame.iloc[worst]
        stability[name] = {
            "gain_max": float(np.nanmax(gain)),
            "gain_median": float(np.nanmedian(gain)),
            "share_below_1": float(np.mean(gain < 1.0)),
            "steps_not_converged": int((~frame["loop_converged"].astype(bool)).sum()),
            "samples_to_settle_max": float(np.nanmax(frame["loop_samples"]))
            if "loop_samples" in frame and np.isfinite(frame["loop_samples"]).any()
            else None,
            "worst_step": {
                "index": worst,
                "time": str(row["time"]),
                "load_pu": float(row["load_pu"]),
                "P_pv_kW": [float(row[c]) for c in frame.columns if c.startswith("P_pv_avail_")],
                "f": float(row["f"]),
                "gain": float(gain[worst]),
            },
            "fails": bool(np.nanmax(gain) >= 1.0 or not frame["loop_converged"].all()),
        }
    summary["loop_stability"] = stability
    # SoC drift of the NN controllers against the OPF (item 7).
    target = simulation["month"]["drift_target_pp"]
    drift = {}
    if reference is not None:
        ref_spread = soc_spread(reference)
        for name in frames:
            if name == "opf":
                continue
            excess = soc_spread(frames[name]) - ref_spread
            drift[name] = {
                "max_excess_pp": float(excess.max()),
                "final_excess_pp": float(excess[-1]),
                "target_pp": target,
                "met": bool(excess.max() <= target),
            }
    summary["soc_drift_vs_opf"] = drift
    return summary


def month_table(summary: Mapping[str, Any]) -> str:
    """The month's table (Markdown) for the README."""
    header = (
        "| controller | SoC spread max [pp] | mean [pp] | final [pp] | at SoC limit [h] | "
        "curtailed [kWh] | shed [kWh] | sharing error mean [%] | f / V violations [steps] | "
        "regret: mean spread [pp] | regret: objective | loop gain max |"
    )
    lines = [header, "|" + "---|" * 12]
    for name, m in summary["controllers"].items():
        regret = m.get("regret", {})
        gain = m["loop"]["gain_max"]
        lines.append(
            f"| {name} | {m['soc_spread_pct']['max']:.3f} | {m['soc_spread_pct']['mean']:.3f} | "
            f"{m['soc_spread_pct']['final']:.3f} | "
            f"{m['time_at_soc_limits']['hours_any_at_limit']:.1f} | {m['curtailed_kWh']:.1f} | "
            f"{m['shed_kWh']:.1f} | {m['sharing_error_pct']['mean']:.2f} | "
            f"{m['violations']['f_steps']} / {m['violations']['v_steps']} | "
            + (f"{regret['soc_spread_mean_pp']:+.3f}" if regret else "ref")
            + " | "
            + (f"{regret['objective_mean']:+.3f}" if regret else "ref")
            + " | "
            + ("-" if gain is None else f"{gain:.4f}")
            + " |"
        )
    return "\n".join(lines) + "\n"


def summarise_month_job(
    *,
    frames: Sequence[str],
    simulation: Mapping[str, Any],
    model: Mapping[str, Any],
    out_summary: str,
    out_table: str,
    job: Job,
) -> dict[str, Any]:
    """Summarise every controller's month; JSON summary and a Markdown table."""
    from nnems.pipeline.outputs import atomic_path

    with job.tracked() as run:
        loaded = {Path(path).stem: pd.read_parquet(path) for path in frames}
        summary = month_summary(loaded, simulation=simulation, model=model)
        write_json_atomic(summary, out_summary)
        with atomic_path(out_table) as tmp:
            Path(tmp).write_text(month_table(summary))
        run.log_metrics(flatten_metrics(summary, finite_only=True))
        run.log_artifact(out_summary)
        run.log_artifact(out_table)
        for name, m in summary["controllers"].items():
            logger.info(
                "month %s: SoC spread max %.3f mean %.3f final %.3f pp, shed %.1f kWh, "
                "curtailed %.1f kWh",
                name,
                m["soc_spread_pct"]["max"],
                m["soc_spread_pct"]["mean"],
                m["soc_spread_pct"]["final"],
                m["shed_kWh"],
                m["curtailed_kWh"],
            )
    return summary


def plot_month_job(*, frames: Sequence[str], out: str, job: Job) -> None:
    """SoC spread over the month, one line per controller."""
    from nnems.figures.simulation import plot_month_soc_spread

    with job.tracked() as run:
        loaded = {Path(path).stem: pd.read_parquet(path) for path in frames}
        plot_month_soc_spread(loaded, out=out)
        run.log_artifact(out)
