"""Stages 3-4: the month of OPF steps per band count K, its labels checked, its summary."""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from nnems.grid.battery import initial_soc_pct
from nnems.grid.microgrid import Microgrid
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import write_json_atomic, write_parquet_atomic
from nnems.pipeline.tracking import flatten_metrics

if TYPE_CHECKING:  # imported by the jobs that solve (cvxpy, highspy)
    from nnems.opf.envelope import EnvelopeSpec
    from nnems.opf.step import StepSolver

logger = logging.getLogger(__name__)


def plan_opf_days(
    *, profiles: str, model: Mapping[str, Any], network: str, out: str, job: Job
) -> None:
    """Assume each day's starting SoC from the aggregate energy balance (the pre-pass)."""
    from nnems.opf.days import plan_day_starts

    with job.tracked():
        microgrid = Microgrid.from_config(model, network)
        starts = plan_day_starts(
            pd.read_parquet(profiles),
            soc_initial=initial_soc_pct(model["battery"], microgrid.n_dg),
            battery=microgrid.battery,
            step_hours=model["period"]["step_minutes"] / 60.0,
            rated_load_kw=microgrid.network.total_rated_load_kw,
            loss_frac=model["opf"]["days"]["prepass_loss_frac"],
        )
        logger.info("assumed day starts from %s to %s", starts[min(starts)], starts[max(starts)])
        write_json_atomic(starts, out)


def solve_opf_days(
    *,
    profiles: str,
    plan: str,
    first_day: str,
    last_day: str,
    steps: int,
    model: Mapping[str, Any],
    network: str,
    threads: int,
    out: str,
    job: Job,
) -> None:
    """Solve the days ``first_day``..``last_day`` (a parallel job; one step model for all):
    the first from its assumed starting SoC, each later one from the day before's end."""
    from nnems.opf.days import day_problems, days_between, solve_days
    from nnems.opf.step import StepSolver

    with job.tracked():
        problems = day_problems(pd.read_parquet(profiles), steps, model["opf"]["fn_band"])
        days = days_between(problems, first_day, last_day)
        starts = json.loads(Path(plan).read_text())
        solver = StepSolver.from_config(
            model, Microgrid.from_config(model, network), threads=threads
        )
        logger.info(
            "K=%d, days %s..%s from the assumed SoC %s", steps, days[0], days[-1],
            np.round(starts[days[0]], 6),
        )  # fmt: skip
        frames = solve_days(solver, [problems[day] for day in days], starts[days[0]])
        write_parquet_atomic(pd.concat(frames, ignore_index=True), out)


def assemble_opf_dataset(
    *,
    days: Sequence[str],
    profiles: str,
    steps: int,
    model: Mapping[str, Any],
    network: str,
    out_dataset: str,
    out_reconciliation: str,
    job: Job,
) -> None:
    """Chain the days against their true starts (re-solving where needed) into the dataset."""
    from nnems.opf.days import assemble_month, split_days

    with job.tracked():
        microgrid = Microgrid.from_config(model, network)
        dataset, report = assemble_month(
            split_days([pd.read_parquet(path) for path in days]),
            profiles=pd.read_parquet(profiles),
            soc_initial=initial_soc_pct(model["battery"], microgrid.n_dg),
            steps=steps,
            band=model["opf"]["fn_band"],
            days_settings=model["opf"]["days"],
            microgrid=microgrid,
            solver_config=model,
        )
        logger.info(
            "K=%d: %d days kept, %d shifted, %d solved again %s",
            steps,
            len(report.kept),
            len(report.shifted),
            len(report.resolved),
            report.resolved,
        )
        write_parquet_atomic(dataset, out_dataset)
        write_json_atomic(report.as_dict(), out_reconciliation)


def solve_opf_envelope(
    *,
    profiles: str,
    pv_fit: str,
    network: str,
    steps: int,
    model: Mapping[str, Any],
    envelope: Mapping[str, Any],
    out_dataset: str,
    out_summary: str,
    job: Job,
) -> dict[str, Any]:
    """OPF labels over the operating envelope for one K (:mod:`nnems.opf.envelope`).

    ``envelope`` holds ``opf.envelope`` plus ``gains`` (``profiles.gains``) and
    ``n_panels`` (``pv.n_panels``).
    """
    from nnems.opf.envelope import EnvelopeSpec
    from nnems.opf.step import StepSolver
    from nnems.opf.summary import envelope_summary

    with job.tracked() as run:
        spec = EnvelopeSpec.from_config(envelope)
        solver = StepSolver.from_config(model, Microgrid.from_config(model, network))
        month = pd.read_parquet(profiles)
        frame = _label_points(spec, solver, month, pv_fit, envelope, steps, model, "envelope")
        summary = envelope_summary(frame, model["opf"]["label_check"])
        summary["K"] = steps
        write_parquet_atomic(frame, out_dataset)
        write_json_atomic(summary, out_summary)
        run.log_metrics({f"envelope.{k}": v for k, v in summary.items()})
        run.log_artifact(out_summary)
        logger.info(
            "K=%d envelope: %d points (load %.2f..%.2f p.u.), %d with shedding, %d with "
            "curtailment, labels within tolerance %.2f %%",
            steps,
            summary["points"],
            *spec.load_pu,
            summary["rows_shedding"],
            summary["rows_curtailment"],
            summary["label_within_tolerance_pct"],
        )
    return summary


def summarise_opf(
    *,
    dataset: str,
    reconciliation: str,
    steps: int,
    model: Mapping[str, Any],
    network: str,
    out: str,
    job: Job,
) -> dict[str, Any]:
    """The month against the paper, per K: a JSON summary and one MLflow child run."""
    from nnems.opf.summary import opf_summary

    with job.tracked() as run:
        microgrid = Microgrid.from_config(model, network)
        summary = opf_summary(
            pd.read_parquet(dataset),
            rating_kva=microgrid.rating_kva,
            step_hours=model["period"]["step_minutes"] / 60.0,
            label_check=model["opf"]["label_check"],
        )
        summary["K"] = steps
        summary["reconciliation"] = json.loads(Path(reconciliation).read_text())
        write_json_atomic(summary, out)
        run.log_metrics(flatten_metrics(summary))
        run.log_artifact(out)
        run.log_artifact(dataset)
        logger.info(
            "K=%d: P_bat %.2f..%.2f kW, sharing error mean %.2f %% max %.2f %%, SoC spread "
            "max %.2e %%, label check %.2f %% of rows within tolerance",
            steps,
            summary["p_bat_kW"]["min"],
            summary["p_bat_kW"]["max"],
            summary["sharing_error_pct"]["mean"],
            summary["sharing_error_pct"]["max"],
            summary["soc_spread_pct"]["max"],
            100 * summary["label_check"]["share_within_both"],
        )
    return summary


def solve_opf_imbalance(
    *,
    profiles: str,
    pv_fit: str,
    network: str,
    steps: int,
    model: Mapping[str, Any],
    imbalance: Mapping[str, Any],
    out_envelope: str,
    out_perturbed: str,
    out_summary: str,
    job: Job,
) -> dict[str, Any]:
    """Labels with imbalance for one K (:mod:`nnems.opf.imbalance`): the month's first days
    from each perturbed start, and the SoC-deviation envelope.

    ``imbalance`` holds ``opf.imbalance`` plus ``base_envelope`` (``opf.envelope``, whose
    box it shares), ``gains`` and ``n_panels``.
    """
    from nnems.opf.days import day_problems
    from nnems.opf.envelope import EnvelopeSpec
    from nnems.opf.imbalance import ImbalanceSpec, first_days, imbalance_summary, solve_from_starts
    from nnems.opf.step import StepSolver

    with job.tracked() as run:
        spec = ImbalanceSpec.from_config(imbalance)
        microgrid = Microgrid.from_config(model, network)
        solver = StepSolver.from_config(model, microgrid)
        month = pd.read_parquet(profiles)
        problems = first_days(day_problems(month, steps, model["opf"]["fn_band"]), spec.days)
        perturbed = solve_from_starts(solver, problems, spec.starts)
        perturbed.insert(1, "K", steps)
        step_hours = model["period"]["step_minutes"] / 60.0
        envelope_spec = EnvelopeSpec.with_soc_deviation(
            imbalance["base_envelope"], imbalance["envelope"]
        )
        if envelope_spec.samples > 0:
            envelope = _label_points(
                envelope_spec, solver, month, pv_fit, imbalance, steps, model, "envelope_soc"
            )
        else:
            envelope = perturbed.iloc[:0].drop(columns=["start"]).assign(source="envelope_soc")
        summary = {
            "K": steps,
            **imbalance_summary(
                perturbed,
                envelope,
                spec,
                envelope_spec,
                label_check=model["opf"]["label_check"],
                step_hours=step_hours,
                v_max_pu=float(model["opf"]["v_max_pu"]),
            ),
        }
        write_parquet_atomic(perturbed, out_perturbed)
        write_parquet_atomic(envelope, out_envelope)
        write_json_atomic(summary, out_summary)
        run.log_metrics(flatten_metrics(summary, finite_only=True))
        run.log_artifact(out_summary)
        for row in summary["perturbed"]["rebalancing"]:
            logger.info(
                "K=%d from start %d: spread %.2f pp, below %.1f pp after %s h; shed %.1f kWh, "
                "sharing slack %d steps",
                steps,
                row["start"],
                row["spread_initial_pp"],
                spec.threshold_pp,
                "never" if row["time_h"] is None else f"{row['time_h']:.2f}",
                row["shed_kWh"],
                row["sharing_excess_steps"],
            )
    return summary


def _label_points(
    spec: EnvelopeSpec,
    solver: StepSolver,
    month: pd.DataFrame,
    pv_fit: str,
    params: Mapping[str, Any],
    steps: int,
    model: Mapping[str, Any],
    source: str,
) -> pd.DataFrame:
    """The step OPF's labels of an :class:`~nnems.opf.envelope.EnvelopeSpec`'s points (with
    ``params``' PV gains and panel count and the month's bands), marked ``source``."""
    from nnems.opf.envelope import label_envelope

    labels = label_envelope(
        spec,
        solver,
        month=month,
        pv_line=json.loads(Path(pv_fit).read_text()),
        gains=params["gains"],
        n_panels=int(params["n_panels"]),
        steps=steps,
        band=model["opf"]["fn_band"],
    )
    labels["source"] = source
    return labels


def solve_opf_small_deviations(
    *,
    profiles: str,
    pv_fit: str,
    network: str,
    steps: int,
    model: Mapping[str, Any],
    small: Mapping[str, Any],
    out_envelope: str,
    out_summary: str,
    job: Job,
) -> dict[str, Any]:
    """Labels at small SoC deviations for one K: the SoC-deviation envelope's box with
    log-scaled deviations (``opf.imbalance.small_deviations``,
    :meth:`nnems.opf.envelope.EnvelopeSpec.with_small_deviations`), ``source`` =
    ``envelope_soc_small``; the summary holds their label check and how far they spread the
    batteries' powers per decade of deviation (:func:`nnems.opf.imbalance.spread_by_deviation`).

    ``small`` holds ``small_deviations`` (``opf.imbalance.small_deviations``), ``box``
    (``opf.envelope`` without its samples and seed), ``soc_deviation_pp``
    (``opf.imbalance.envelope``'s), ``gains`` and ``n_panels``.
    """
    from nnems.opf.envelope import EnvelopeSpec
    from nnems.opf.imbalance import spread_by_deviation
    from nnems.opf.step import StepSolver
    from nnems.opf.summary import envelope_summary

    with job.tracked() as run:
        spec = EnvelopeSpec.with_small_deviations(
            small["box"], small["soc_deviation_pp"], small["small_deviations"]
        )
        if spec.samples == 0:
            raise ValueError(
                "opf.imbalance.small_deviations.samples is 0: there are no labels at small "
                "deviations to solve (learning.small_deviation_formulations must then be empty)"
            )
        microgrid = Microgrid.from_config(model, network)
        solver = StepSolver.from_config(model, microgrid)
        month = pd.read_parquet(profiles)
        labels = _label_points(
            spec, solver, month, pv_fit, small, steps, model, "envelope_soc_small"
        )
        summary = {
            "K": steps,
            "soc_deviation_min_pp": spec.soc_deviation_min_pp,
            "soc_deviation_pp": spec.soc_deviation_pp,
            "labels": envelope_summary(labels, model["opf"]["label_check"]),
            "dsoc_excess_rows": int((labels["dsoc_excess_pct"] > 1e-9).sum()),
            "p_bat_spread_by_deviation": spread_by_deviation(labels),
        }
        write_parquet_atomic(labels, out_envelope)
        write_json_atomic(summary, out_summary)
        run.log_metrics(flatten_metrics(summary, finite_only=True))
        run.log_artifact(out_summary)
        for row in summary["p_bat_spread_by_deviation"]:
            upper = row["deviation_to_pp"]
            logger.info(
                "K=%d, SoC spread %g pp to %s: %d labels, P_bat spread median %s kW",
                steps,
                row["deviation_from_pp"],
                "any" if upper is None else f"{upper:g} pp",
                row["rows"],
                row["p_bat_spread_median_kW"],
            )
    return summary


def study_opf_rebalancing(
    *,
    profiles: str,
    network: str,
    perturbed: str,
    steps: int,
    model: Mapping[str, Any],
    imbalance: Mapping[str, Any],
    out_summary: str,
    out_spread: str,
    out_figure: str,
    job: Job,
) -> dict[str, Any]:
    """How fast the OPF rebalances each perturbed start against the voltage ceiling and with
    unequal capacities (``opf.imbalance.study``); not training data.

    The scenario's own physics is the perturbed runs (read from ``perturbed``); every other
    ceiling, and every capacity set at the scenario's ceiling, is solved again.
    """
    from nnems.figures.opf import plot_rebalancing
    from nnems.opf.days import day_problems
    from nnems.opf.imbalance import ImbalanceSpec, first_days, rebalancing_study

    with job.tracked() as run:
        spec = ImbalanceSpec.from_config(imbalance)
        step_hours = model["period"]["step_minutes"] / 60.0
        problems = first_days(
            day_problems(pd.read_parquet(profiles), steps, model["opf"]["fn_band"]), spec.days
        )
        rows, spread = rebalancing_study(
            model,
            network,
            problems,
            spec,
            pd.read_parquet(perturbed),
            study=imbalance["study"],
            step_hours=step_hours,
        )
        summary = {"K": steps, "starts": [list(s) for s in spec.starts], "runs": rows}
        write_json_atomic(summary, out_summary)
        write_parquet_atomic(spread, out_spread)
        plot_rebalancing(spread, threshold_pp=spec.threshold_pp, out=out_figure)
        # MLflow's metric names: letters, digits and _ - . space : / only.
        run.log_metrics(
            {
                re.sub(r"[^\w\-. :/]", "_", f"rebalancing_time_h.{r['run']}"): r["time_h"]
                for r in rows
                if r["time_h"] is not None
            }
        )
        run.log_artifact(out_summary)
        run.log_artifact(out_figure)
    return summary
