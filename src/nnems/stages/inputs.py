"""Stages 1-2: the PV panel line, its figure, and the 5-minute profiles."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from nnems.data import profiles as profile_data
from nnems.data.profiles import PlausibilitySettings
from nnems.data.pv import PanelLineFit, cec_crosscheck, fit_panel_line, read_panel_table
from nnems.figures import pv_fit as pv_fit_figure
from nnems.pipeline.job import Job
from nnems.pipeline.outputs import write_json_atomic

logger = logging.getLogger(__name__)


def fit_pv_panel(*, table: str, pv: Mapping[str, Any], out: str, job: Job) -> dict[str, Any]:
    """Fit ``P_panel = c1 Irr + c2`` to the module table and cross-check it with pvlib's CEC.

    Writes ``pv_fit.json``: ``c1`` [W per W/m2], ``c2`` [W], ``r2``, ``max_abs_err_W`` and the
    CEC single-diode comparison (per point and its largest deviations).
    """
    with job.tracked() as run:
        panel_table = read_panel_table(table)
        fit = fit_panel_line(panel_table)
        cec = cec_crosscheck(
            panel_table, module=pv["cec_module"], temp_cell_c=pv["cec_cell_temperature_c"]
        )
        summary = {**asdict(fit), "cec_crosscheck": cec}
        logger.info(
            "P_panel = %.4f Irr %+.4f W (R2 %.6f, largest residual %.3f W); CEC at %.0f C "
            "deviates by at most %.2f W (%.2f %%)",
            fit.c1,
            fit.c2,
            fit.r2,
            fit.max_abs_err_W,
            cec["temp_cell_C"],
            cec["max_abs_dev_W"],
            100 * cec["max_rel_dev"],
        )
        write_json_atomic(summary, out)
        run.log_metrics(
            {
                **asdict(fit),
                "cec_max_abs_dev_W": cec["max_abs_dev_W"],
                "cec_max_rel_dev": cec["max_rel_dev"],
            }
        )
        run.log_artifact(out)
    return summary


def plot_pv_fit(*, table: str, fit: str, out: str, job: Job) -> None:
    """The paper's "Actual vs fitted values for P_panel" figure, with the CEC curve."""
    with job.tracked() as run:
        summary = json.loads(Path(fit).read_text())
        line = PanelLineFit(**{k: summary[k] for k in ("c1", "c2", "r2", "max_abs_err_W")})
        pv_fit_figure.plot_pv_fit(
            read_panel_table(table), line, summary.get("cec_crosscheck"), out=out
        )
        run.log_artifact(out)


def build_profiles(
    *,
    irradiance: str,
    load: str,
    pv_fit: str,
    period: Mapping[str, Any],
    profiles: Mapping[str, Any],
    n_panels: int,
    n_dg: int,
    seed: int,
    out: str,
    job: Job,
) -> None:
    """Validate the hourly inputs, draw the per-DG gains, interpolate, compute P_pv per DG.

    Repairs (short gaps filled, a file read as cp1252, a row dropped) are logged as
    warnings, counted in MLflow and listed in the run's ``repairs`` tag; implausible series
    accepted by ``profiles.plausibility.accept`` likewise, as the metric and tag
    ``implausible_accepted``. Anything else wrong stops the job with an error naming the
    file, the row or the time range.
    """
    with job.tracked() as run:
        fit = json.loads(Path(pv_fit).read_text())
        frame, report = profile_data.build_profiles(
            irradiance_path=irradiance,
            irradiance_format=profiles["irradiance"]["format"],
            load_path=load,
            load_format=profiles["load"]["format"],
            irradiance_timezone=profiles["irradiance"]["timezone"],
            load_timezone=profiles["load"]["timezone"],
            period_start=period["start"],
            period_end=period["end"],
            step_minutes=period["step_minutes"],
            max_gap_hours=profiles["max_gap_hours"],
            n_dg=n_dg,
            gain_low=profiles["gains"]["low"],
            gain_high=profiles["gains"]["high"],
            seed=seed,
            load_rescale=profiles["load"]["rescale_pu"],
            c1=fit["c1"],
            c2=fit["c2"],
            n_panels=n_panels,
            plausibility=PlausibilitySettings.from_config(profiles["plausibility"]),
        )
        repairs, accepted = report.repairs, report.accepted
        profile_data.write_profiles(frame, out)
        p_pv = frame[[f"P_pv_{i + 1}" for i in range(n_dg)]]
        logger.info(
            "%d steps from %s to %s; P_pv peak %.1f kW, load %.3f..%.3f p.u.; %d repairs; "
            "%d implausible finding(s) accepted",
            len(frame),
            frame["time"].iloc[0],
            frame["time"].iloc[-1],
            float(p_pv.to_numpy().max()),
            float(frame["load_pu"].min()),
            float(frame["load_pu"].max()),
            len(repairs),
            len(accepted),
        )
        run.log_metrics(
            {
                "steps": len(frame),
                "repairs": len(repairs),
                "implausible_accepted": len(accepted),
                "p_pv_peak_kW": float(p_pv.to_numpy().max()),
                "p_pv_energy_kWh": float(p_pv.to_numpy().sum() * period["step_minutes"] / 60),
                "load_pu_min": float(frame["load_pu"].min()),
                "load_pu_max": float(frame["load_pu"].max()),
            }
        )
        if repairs:
            run.set_tags({"repairs": "; ".join(repairs)})
        if accepted:
            run.set_tags({"implausible_accepted": "; ".join(accepted)})
        run.log_artifact(out)


def build_network(*, model: Mapping[str, Any], out: str, job: Job) -> None:
    """Write the per-unit network (buses, lines, loads, DGs) as JSON.

    ``model`` holds the sections ``bases`` and ``network``. A pandapower network is islanded
    at its DG buses (:func:`nnems.grid.network.islanded_from_pandapower`); what islanding
    drops is logged and tagged on the job's run.
    """
    from nnems.grid.microgrid import build_network as build_the_network
    from nnems.grid.network import network_to_dict

    with job.tracked() as run:
        net, dropped = build_the_network(model)
        for message in dropped:
            logger.info("islanding dropped %s", message)
        write_json_atomic(network_to_dict(net), out)
        run.log_metrics(
            {
                "n_bus": net.n_bus,
                "n_line": net.n_line,
                "n_dg": net.n_dg,
                "total_rated_load_kW": net.total_rated_load_kw,
                "total_rated_load_kvar": net.total_rated_load_kvar,
            }
        )
        if dropped:
            run.set_tags({"islanding_dropped": "; ".join(dropped)})
        run.log_artifact(out)
