"""Stages 3-4: the month of OPF steps per band count K, its labels checked, its summary."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from nnems.opf.days import (
    OpfDayFailed,
    day_problems,
    label_errors,
    plan_day_starts,
    reconcile_days,
    solve_day,
)
from nnems.opf.envelope import EnvelopeSpec, envelope_summary, sample_envelope, solve_envelope
from nnems.opf.step import OpfSettings
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import write_json_atomic, write_parquet_atomic
from nnems.pipeline.tracking import flatten_metrics
from nnems.stages.microgrid import microgrid_from_config, step_solver_from_config

logger = logging.getLogger(__name__)


def plan_opf_days(
    *, profiles: str, model: Mapping[str, Any], network: str, out: str, job: Job
) -> None:
    """Assume each day's starting SoC from the aggregate energy balance (the pre-pass)."""
    with job.tracked():
        frame = pd.read_parquet(profiles)
        net, _, _ = microgrid_from_config(model, network)
        starts = plan_day_starts(
            frame,
            soc_initial=model["battery"]["soc_initial_pct"],
            settings=OpfSettings.from_config(model),
            rated_load_kw=net.total_rated_load_kw,
            loss_frac=model["opf"]["days"]["prepass_loss_frac"],
        )
        logger.info("assumed day starts from %s to %s", starts[min(starts)], starts[max(starts)])
        write_json_atomic(starts, out)


def solve_opf_day_job(
    *,
    profiles: str,
    plan: str,
    day: str,
    steps: int,
    model: Mapping[str, Any],
    network: str,
    threads: int,
    out: str,
    job: Job,
) -> None:
    """Solve one day of steps from its assumed starting SoC (a parallel job)."""
    with job.tracked():
        problems = day_problems(pd.read_parquet(profiles), steps, model["opf"]["fn_band"])
        if day not in problems:
            raise OpfDayFailed(
                f"day {day} is not in the profiles ({min(problems)}..{max(problems)})"
            )
        starts = json.loads(Path(plan).read_text())
        solver = step_solver_from_config(model, network, threads=threads)
        logger.info("K=%d, day %s from SoC %s", steps, day, np.round(starts[day], 6))
        frame = solve_day(solver, problems[day], starts[day])
        write_parquet_atomic(frame, out)


def assemble_opf_dataset(
    *,
    days: Sequence[str],
    profiles: str,
    plan: str,
    steps: int,
    model: Mapping[str, Any],
    network: str,
    out_dataset: str,
    out_reconciliation: str,
    job: Job,
) -> None:
    """Chain the days against their true starts (re-solving where needed) into the dataset."""
    with job.tracked():
        problems = day_problems(pd.read_parquet(profiles), steps, model["opf"]["fn_band"])
        starts = json.loads(Path(plan).read_text())
        frames = {Path(path).stem: pd.read_parquet(path) for path in days}
        missing = sorted(set(problems) - set(frames))
        if missing:
            raise OpfDayFailed(f"K={steps}: no solution for days {missing}")
        frames = {day: frames[day] for day in problems}
        solver = None

        def resolve(day: str, soc_start: np.ndarray) -> pd.DataFrame:
            nonlocal solver
            solver = solver or step_solver_from_config(model, network)
            return solve_day(solver, problems[day], soc_start)

        days_cfg = model["opf"]["days"]
        dataset, report = reconcile_days(
            frames,
            starts,
            model["battery"]["soc_initial_pct"],
            resolve,
            OpfSettings.from_config(model),
            deviation_tol_pct=days_cfg["start_deviation_tol_pct"],
            limit_margin_pct=days_cfg["soc_limit_margin_pct"],
        )
        dataset.insert(1, "K", steps)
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


def solve_opf_envelope_job(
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
    with job.tracked() as run:
        spec = EnvelopeSpec.from_config(envelope)
        if spec.samples == 0:
            raise ValueError("opf.envelope.samples is 0: there is no envelope to label")
        month = pd.read_parquet(profiles)
        n_dg = len(model["network"]["dg_buses"])
        fit = json.loads(Path(pv_fit).read_text())
        irr_max = float(month[[f"irr_{i + 1}" for i in range(n_dg)]].to_numpy(float).max())
        points = sample_envelope(
            spec,
            n_dg=n_dg,
            gains=envelope["gains"],
            c1=float(fit["c1"]),
            c2=float(fit["c2"]),
            n_panels=int(envelope["n_panels"]),
            month_irradiance_max_w_m2=irr_max,
        )
        solver = step_solver_from_config(model, network)
        frame = solve_envelope(
            solver,
            points,
            steps=steps,
            band=model["opf"]["fn_band"],
            load_norm_pu=float(month["load_pu"].max()),
            soc_pct=spec.soc_pct,
        )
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
    out: str,
    job: Job,
) -> dict[str, Any]:
    """The month against the paper, per K: a JSON summary and one MLflow child run."""
    with job.tracked() as run:
        frame = pd.read_parquet(dataset)
        summary = opf_summary(frame, model)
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


def _quantiles(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=float)
    return {
        "p50": float(np.quantile(values, 0.5)),
        "p99": float(np.quantile(values, 0.99)),
        "max": float(values.max()),
        "mean": float(values.mean()),
    }


def opf_summary(frame: pd.DataFrame, model: Mapping[str, Any]) -> dict[str, Any]:
    """The month's figures: battery powers, sharing, SoC spread, slacks, labels, solver.

    The power-sharing error of DG i is ``|P_inv_i - P_avg| / P_avg`` (the paper's
    P_i-err); its mean is over all DGs and steps, as the paper's P_err-avg.
    """
    n_dg = len(model["network"]["dg_buses"])
    dt_h = model["period"]["step_minutes"] / 60.0
    cols = lambda name: [f"{name}_{i + 1}" for i in range(n_dg)]  # noqa: E731
    p_bat = frame[cols("P_bat")].to_numpy()
    p_inv = frame[cols("P_inv")].to_numpy()
    p_avg = p_inv.mean(axis=1, keepdims=True)
    # The sharing error is undefined where the inverters carry (almost) nothing: every load
    # shed at the SoC floor. Those steps are counted, not averaged.
    defined = np.abs(p_avg[:, 0]) >= 0.1
    sharing = 100 * np.abs(p_inv[defined] - p_avg[defined]) / np.abs(p_avg[defined])
    soc = frame[cols("SoC")].to_numpy()
    spread = soc.max(axis=1) - soc.min(axis=1)
    dp_exact, df_exact = label_errors(frame)
    dv_exact = np.abs(frame["V_min"].to_numpy() - frame["V_min_exact"].to_numpy())
    check = model["opf"]["label_check"]
    within_p = dp_exact <= check["p_inv_tol_kw"]
    within_f = df_exact <= check["f_tol_pu"]
    curtail = frame["curtail_kW"].to_numpy()
    shed = frame["shed_kW"].to_numpy()
    slack_eps_kw = 1e-6
    statuses = frame["status"].value_counts().to_dict()
    return {
        "steps": len(frame),
        "p_pv_kW": {"max": float(frame[cols("P_pv")].to_numpy().max())},
        "p_bat_kW": {"max": float(p_bat.max()), "min": float(p_bat.min())},
        "charging_share": float((p_bat.sum(axis=1) < 0).mean()),
        "sharing_error_pct": {
            "mean": float(sharing.mean()),
            "max": float(sharing.max()),
            "mean_of_step_max": float(sharing.max(axis=1).mean()),
            "steps_undefined": int((~defined).sum()),
        },
        "soc_spread_pct": {"max": float(spread.max()), "mean": float(spread.mean())},
        "soc_final_pct": soc[-1].tolist(),
        "soc_range_pct": [float(soc.min()), float(soc.max())],
        "f_pu": {"min": float(frame["f"].min()), "max": float(frame["f"].max())},
        "v_min_pu": float(frame["V_min_exact"].min()),
        "curtailment": {
            "energy_kWh": float(curtail.sum() * dt_h),
            "steps_flagged": int((curtail > slack_eps_kw).sum()),
        },
        "shedding": {
            "energy_kWh": float(shed.sum() * dt_h),
            "steps_flagged": int((shed > slack_eps_kw).sum()),
        },
        "status_counts": {str(k): int(v) for k, v in statuses.items()},
        "steps_not_optimal": int((frame["status"] != "optimal").sum()),
        "steps_lp_relaxation": int((frame["solved_as"] == "lp_relaxation").sum()),
        "linearisation": {
            "iterations_mean": float(frame["lin_iterations"].mean()),
            "not_converged": int((~frame["lin_converged"]).sum()),
        },
        "label_check": {
            "p_inv_abs_err_kW": _quantiles(dp_exact),
            "f_abs_err_pu": _quantiles(df_exact),
            "v_min_abs_err_pu": _quantiles(dv_exact),
            "share_within_p": float(within_p.mean()),
            "share_within_f": float(within_f.mean()),
            "share_within_both": float((within_p & within_f).mean()),
            "p_inv_tol_kW": check["p_inv_tol_kw"],
            "f_tol_pu": check["f_tol_pu"],
        },
        "solve_time_s": {
            **_quantiles(frame["solve_time_s"].to_numpy()),
            "total": float(frame["solve_time_s"].sum()),
        },
    }
