"""Stage 6: closed-loop simulation, the paper's 40 s cases and the month in closed loop.

- :func:`simulate_case`: one case x controller in the reduced-order dynamic model
  (``nnems.closed_loop.dynamics``), ``results/{run}/sim/{case}/{controller}.parquet`` and
  ``{controller}.metrics.json``;
- :func:`summarise_sim_cases`: every case's metrics against fixed droop and the targets,
  ``results/{run}/sim/cases_summary.json``;
- :func:`plot_sim_case`: the paper's figure of a case (NN-EMS dotted, fixed droop solid);
- :func:`simulate_month`: one controller over the month, quasi-static
  (``nnems.closed_loop.quasi_static``), ``results/{run}/sim/month/{controller}.parquet``;
- :func:`summarise_sim_month`: the month's table, regret against the OPF, loop stability and
  SoC drift (``nnems.closed_loop.month``), ``sim/month/summary.json`` and ``summary.md``;
- :func:`plot_sim_month`: SoC spread over the month per controller.

The controllers are built by name from ``nnems.closed_loop.registry``.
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

from nnems.grid.battery import initial_soc_pct
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import atomic_path, write_json_atomic, write_parquet_atomic
from nnems.pipeline.tracking import flatten_metrics

logger = logging.getLogger(__name__)


def simulate_case(
    *,
    case: str,
    controller: str,
    case_spec: Mapping[str, Any],
    dynamics: Mapping[str, Any],
    controllers: Mapping[str, Any],
    metrics: Mapping[str, Any],
    model: Mapping[str, Any],
    n_panels: int,
    network: str,
    pv_fit: str | None,
    model_file: str | None,
    out_frame: str,
    out_metrics: str,
    job: Job,
) -> dict[str, Any]:
    """Simulate one case with one controller; write the trace and its metrics.

    Parameters
    ----------
    case, controller : str
        The case's name and the controller's (``nnems.closed_loop.registry``).
    case_spec : mapping
        ``simulation.cases.<case>``.
    dynamics, controllers, metrics : mapping
        ``simulation.dynamics``, ``simulation.controllers``, ``simulation.metrics``.
    model : mapping
        The scenario's microgrid and OPF sections.
    n_panels : int
        PV panels per DG (``pv.n_panels``).
    """
    from nnems.closed_loop.dynamics import Case, SimulationParameters, simulate
    from nnems.closed_loop.metrics import case_metrics
    from nnems.closed_loop.registry import CaseContext, build_case_controller

    with job.tracked() as run:
        the_case = Case.from_config(case, case_spec)
        pv_line = json.loads(Path(pv_fit).read_text()) if pv_fit is not None else None
        microgrid = the_case.microgrid_of(Microgrid.from_config(model, network))
        ctrl = build_case_controller(
            controller,
            CaseContext(the_case, microgrid, controllers, model_file, model),
        )
        started = time.perf_counter()
        frame = simulate(
            the_case, ctrl, microgrid, SimulationParameters.from_config(dynamics, pv_line, n_panels)
        )
        wall_s = time.perf_counter() - started
        result = case_metrics(frame, metrics_cfg=metrics)
        result.update({"case": case, "controller": controller, "wall_s": wall_s})
        opf_log = getattr(getattr(ctrl, "inner", None), "log", None)
        if opf_log is not None:
            result["opf"] = _opf_log_summary(opf_log)
        write_parquet_atomic(frame, out_frame)
        write_json_atomic(result, out_metrics)
        run.log_metrics(flatten_metrics(result, finite_only=True))
        run.log_artifact(out_metrics)
        logger.info(
            "%s / %s: P_bat spread %.3f -> %.3f kW (%.1f %%), settling %.2f s, loop %s, "
            "%.1f s wall",
            case,
            controller,
            result["spread_before_kw"],
            result["spread_after_kw"],
            result["spread_reduction_pct"],
            result["settling_time_s"],
            "converged" if result["loop_converged"] else "not converged",
            wall_s,
        )
    return result


def _opf_log_summary(log: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """What the OPF in the loop decided beyond f_n (recorded, not applied by the model)."""
    solved = [entry for entry in log if "failed" not in entry]
    return {
        "samples": len(log),
        "failed": len(log) - len(solved),
        "curtail_kw_max": max((e["curtail_kw"] for e in solved), default=None),
        "shed_kw_max": max((e["shed_kw"] for e in solved), default=None),
        "solve_time_s_total": float(sum(e["solve_time_s"] for e in solved)),
        "slacks_applied": False,
    }


def summarise_sim_cases(
    *, metrics: Sequence[str], targets: Mapping[str, Any], out: str, job: Job
) -> dict[str, Any]:
    """Collect every ``{controller}.metrics.json`` into ``cases_summary.json``.

    ``targets`` is ``simulation.metrics`` (the reduction target and the settling window).
    """
    from nnems.closed_loop.metrics import summarise_cases

    with job.tracked() as run:
        table: dict[str, dict[str, Any]] = {}
        for path in metrics:
            m = json.loads(Path(path).read_text())
            table.setdefault(m["case"], {})[m["controller"]] = m
        summary = summarise_cases(
            table,
            target_reduction_pct=targets["target_reduction_pct"],
            target_within_s=targets["settle_s"],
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


def plot_sim_case(*, case: str, fixed: str, ems: str, ems_label: str, out: str, job: Job) -> None:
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


def simulate_month(
    *,
    controller: str,
    start: str | None = None,
    profiles: str,
    month: Mapping[str, Any],
    controllers: Mapping[str, Any],
    model: Mapping[str, Any],
    network: str,
    model_file: str | None,
    out: str,
    job: Job,
) -> None:
    """One controller driving the month (``simulation.month``) from ``battery.soc_initial_pct``
    or, for the start named ``start``, from ``month["start_soc_pct"]`` (that start's SoC of
    ``simulation.month.starts``, given by the rule); write its trace."""
    from nnems.closed_loop.quasi_static import resample_profiles
    from nnems.closed_loop.registry import MonthContext, build_month_driver

    with job.tracked() as run:
        microgrid = Microgrid.from_config(model, network)
        drive = build_month_driver(
            controller,
            MonthContext(
                microgrid=microgrid,
                controllers=controllers,
                month=month,
                model_file=model_file,
                config=model,
                soc_initial=(
                    initial_soc_pct(model["battery"], microgrid.n_dg)
                    if month.get("start_soc_pct") is None
                    else np.asarray(month["start_soc_pct"], dtype=float)
                ),
            ),
        )
        started = time.perf_counter()
        frame = drive(
            resample_profiles(pd.read_parquet(profiles), month["step_minutes"]),
            label=f"month {controller}" + (f" from {start}" if start else ""),
            progress_every=1000,
        )
        wall_s = time.perf_counter() - started
        frame.attrs["wall_s"] = wall_s
        write_parquet_atomic(frame, out)
        run.log_metrics({"wall_s": wall_s, "steps": float(len(frame))})
        logger.info("month %s: %d steps in %.1f s", controller, len(frame), wall_s)


def study_soc_droop_gain(
    *,
    start: str,
    profiles: str,
    reference: str | None = None,
    month: Mapping[str, Any],
    controllers: Mapping[str, Any],
    gains: Sequence[float],
    model: Mapping[str, Any],
    network: str,
    out: str,
    job: Job,
) -> dict[str, Any]:
    """The SoC-adaptive droop's month from the start ``start`` (its SoC is
    ``month["start_soc_pct"]``) at every gain of ``gains`` [p.u. per %]
    (:mod:`nnems.closed_loop.soc_droop_gain`); JSON of each gain's month metrics, with the
    regret and the rebalancing against ``reference`` (the OPF's month from that start)."""
    from nnems.closed_loop.quasi_static import resample_profiles
    from nnems.closed_loop.registry import MonthContext, judged_month

    with job.tracked() as run:
        microgrid = Microgrid.from_config(model, network)
        steps = resample_profiles(pd.read_parquet(profiles), month["step_minutes"])
        opf_month = pd.read_parquet(reference) if reference is not None else None
        results = []
        for k in gains:
            droop = {**controllers["soc_adaptive_droop"], "k_soc_pu_per_pct": float(k)}
            _, metrics = judged_month(
                "soc_adaptive_droop",
                MonthContext(
                    microgrid=microgrid,
                    controllers={**controllers, "soc_adaptive_droop": droop},
                    month=month,
                    model_file=None,
                    config=model,
                    soc_initial=np.asarray(month["start_soc_pct"], dtype=float),
                ),
                steps,
                reference=opf_month,
                label=f"month SoC droop k = {k:g} from {start}",
            )
            results.append({"k_soc_pu_per_pct": float(k), "metrics": metrics})
            logger.info(
                "SoC droop k = %g from %s: rebalanced after %s h, V %.2e p.u. above the ceiling, "
                "%s steps beyond the sharing limit",
                k,
                start,
                metrics["rebalancing"]["time_h"],
                metrics["limits"]["v_excess_max_pu"],
                metrics["limits"]["sharing_beyond_limit_steps"],
            )
        result = {"start": start, "soc_initial_pct": list(month["start_soc_pct"]), "gains": results}
        write_json_atomic(result, out)
        run.log_artifact(out)
    return result


def summarise_soc_droop_gain(
    *,
    study_files: Mapping[str, str],
    start_summaries: Mapping[str, str],
    limits: Mapping[str, Any],
    out_summary: str,
    out_table: str,
    out_figure: str,
    job: Job,
) -> dict[str, Any]:
    """Every start's gain study and every controller's month from the same starts, judged by
    the same limits; the fastest gain within them; the table and its figure."""
    from nnems.closed_loop.soc_droop_gain import (
        ControlLimits,
        gain_study_summary,
        gain_study_table,
    )
    from nnems.figures.simulation import plot_soc_droop_gain_study

    with job.tracked() as run:
        per_start = {}
        for start, path in study_files.items():
            study = json.loads(Path(path).read_text())
            if study["start"] != start:
                raise ValueError(
                    f"{path} is the gain study from start {study['start']!r}, not {start!r}"
                )
            per_start[start] = {g["k_soc_pu_per_pct"]: g["metrics"] for g in study["gains"]}
        summary = gain_study_summary(
            per_start,
            {start: json.loads(Path(p).read_text()) for start, p in start_summaries.items()},
            ControlLimits.from_config(limits),
        )
        write_json_atomic(summary, out_summary)
        table = gain_study_table(summary)
        with atomic_path(out_table) as tmp:
            table.to_csv(tmp, index=False)
        plot_soc_droop_gain_study(summary, out=out_figure)
        chosen = summary["fastest_gain_within_limits"]
        if chosen is not None:
            tracked = {"fastest_gain_within_limits": float(chosen)}
            for start, entry in summary["starts"].items():
                if entry["chosen"]["rebalancing_h"] is not None:
                    tracked[f"{start}.rebalancing_h"] = float(entry["chosen"]["rebalancing_h"])
            run.log_metrics(tracked)
        for artefact in (out_summary, out_table, out_figure):
            run.log_artifact(artefact)
        logger.info(
            "SoC droop: the fastest gain within the limits is %s p.u./%%",
            summary["fastest_gain_within_limits"],
        )
    return summary


def summarise_sim_month(
    *,
    frames: Sequence[str],
    month: Mapping[str, Any],
    model: Mapping[str, Any],
    network: str,
    out_summary: str,
    out_table: str,
    job: Job,
) -> dict[str, Any]:
    """Summarise every controller's month; JSON summary and a Markdown table."""
    from nnems.closed_loop.month import month_summary, month_table

    with job.tracked() as run:
        microgrid = Microgrid.from_config(model, network)
        summary = month_summary(
            {Path(path).stem: pd.read_parquet(path) for path in frames},
            battery=microgrid.battery,
            rating_kva=microgrid.rating_kva,
            opf=model["opf"],
            drift_target_pp=month["drift_target_pp"],
            rebalancing_threshold_pp=month["rebalancing_threshold_pp"],
        )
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


def plot_sim_month(*, frames: Sequence[str], out: str, job: Job) -> None:
    """SoC spread over the month, one line per controller."""
    from nnems.figures.simulation import plot_month_soc_spread

    with job.tracked() as run:
        loaded = {Path(path).stem: pd.read_parquet(path) for path in frames}
        plot_month_soc_spread(loaded, out=out)
        run.log_artifact(out)


def compare_controllers(
    *,
    cases_summary: str,
    month_summary: str,
    start_summaries: Mapping[str, str],
    start_frames: Mapping[str, Sequence[str]],
    certificates: str | None,
    models: Mapping[str, str],
    gain_study: str | None = None,
    target_pct: float,
    threshold_pp: float,
    out_csv: str,
    out_md: str,
    out_figure: str,
    job: Job,
) -> pd.DataFrame:
    """Every controller on the same cases in one table and one figure
    (:mod:`nnems.closed_loop.comparison`).

    ``start_summaries`` maps each start of ``simulation.month.starts`` to its summary and
    ``start_frames`` to its months.
    ``certificates`` is the loop-gain certificate file of the learning stage (per variant);
    ``models`` maps the NN controllers to their variants; ``gain_study`` is the SoC droop's
    gain study (``sim/soc_droop_gain_study.json``), where the months have other starts.
    """
    from nnems.closed_loop.comparison import comparison_markdown, controller_comparison
    from nnems.figures.simulation import plot_controller_comparison

    with job.tracked() as run:
        certified = {}
        if certificates:
            per_variant = json.loads(Path(certificates).read_text())["variants"]
            for controller, variant in models.items():
                if variant in per_variant:
                    certified[controller] = per_variant[variant]
        starts = {
            name: json.loads(Path(path).read_text()) for name, path in start_summaries.items()
        }
        table = controller_comparison(
            json.loads(Path(cases_summary).read_text()),
            json.loads(Path(month_summary).read_text()),
            starts,
            certificates=certified,
            gain_study=json.loads(Path(gain_study).read_text()) if gain_study else None,
        )
        with atomic_path(out_csv) as tmp:
            table.to_csv(tmp, index=False)
        with atomic_path(out_md) as tmp:
            Path(tmp).write_text(comparison_markdown(table))
        plot_controller_comparison(
            table,
            {
                start: {Path(path).stem: pd.read_parquet(path) for path in paths}
                for start, paths in start_frames.items()
            },
            target_pct=target_pct,
            threshold_pp=threshold_pp,
            out=out_figure,
        )
        for artefact in (out_csv, out_md, out_figure):
            run.log_artifact(artefact)
        logger.info("compared %d controllers:\n%s", len(table), table.to_string(index=False))
    return table
