"""What the OPF's labels are: the month's figures against the paper, the label check against
the exact droop power flow, and the same for the operating envelope (docs/stages/opf.md)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from nnems.grid.microgrid import sharing_error_pct

__all__ = ["envelope_summary", "label_errors", "opf_summary", "soc_rebalancing"]


def label_errors(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Each label against its exact re-solve: the largest ``|P_inv_i - P_inv_exact_i|`` over
    the DGs [kW] and ``|f - f_exact|`` [p.u.], per row of a dataset (:func:`step_row`)."""
    n_dg = sum(1 for c in frame.columns if c.startswith("P_inv_exact_"))
    p_inv = frame[[f"P_inv_{i + 1}" for i in range(n_dg)]].to_numpy(float)
    p_exact = frame[[f"P_inv_exact_{i + 1}" for i in range(n_dg)]].to_numpy(float)
    dp_kw = np.abs(p_inv - p_exact).max(axis=1)
    df_pu = np.abs(frame["f"].to_numpy(float) - frame["f_exact"].to_numpy(float))
    return dp_kw, df_pu


def _quantiles(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=float)
    return {
        "p50": float(np.quantile(values, 0.5)),
        "p99": float(np.quantile(values, 0.99)),
        "max": float(values.max()),
        "mean": float(values.mean()),
    }


def opf_summary(
    frame: pd.DataFrame,
    *,
    rating_kva: np.ndarray,
    step_hours: float,
    label_check: Mapping[str, float],
) -> dict[str, Any]:
    """The month's figures: battery powers, sharing, SoC spread, slacks, labels, solver.

    The power-sharing error of DG i is ``|P_inv_i - P_share_i| / P_share_i`` against its
    rated share (:func:`nnems.grid.microgrid.sharing_error_pct`; the paper's P_i-err with
    ``P_avg`` for equal ratings); its mean is over all DGs and steps, as the paper's
    P_err-avg.

    Parameters
    ----------
    frame : pandas.DataFrame
        A dataset of :func:`nnems.opf.days.step_row` rows.
    rating_kva : numpy.ndarray
        The DGs' ratings [kVA].
    step_hours : float
        Step length [h].
    label_check : mapping
        ``opf.label_check``: ``p_inv_tol_kw`` [kW], ``f_tol_pu`` [p.u.].
    """
    n_dg = len(rating_kva)
    dt_h = step_hours
    cols = lambda name: [f"{name}_{i + 1}" for i in range(n_dg)]  # noqa: E731
    p_bat = frame[cols("P_bat")].to_numpy()
    p_inv = frame[cols("P_inv")].to_numpy()
    # The sharing error is undefined where the inverters carry (almost) nothing: every load
    # shed at the SoC floor. Those steps are counted, not averaged.
    defined = np.abs(p_inv.mean(axis=1)) >= 0.1
    sharing = sharing_error_pct(p_inv[defined], rating_kva)
    soc = frame[cols("SoC")].to_numpy()
    spread = soc.max(axis=1) - soc.min(axis=1)
    dp_exact, df_exact = label_errors(frame)
    dv_exact = np.abs(frame["V_min"].to_numpy() - frame["V_min_exact"].to_numpy())
    check = label_check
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
        "soc_rebalancing": soc_rebalancing(spread, dt_h),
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
        **_limit_excess(frame, dt_h),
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


def envelope_summary(frame: pd.DataFrame, label_check: Mapping[str, float]) -> dict[str, float]:
    """Counts and the label check of an envelope dataset (for its summary and MLflow)."""
    n_dg = sum(1 for c in frame.columns if c.startswith("P_inv_exact_"))
    p_err, f_err = label_errors(frame)
    within = (p_err <= float(label_check["p_inv_tol_kw"])) & (
        f_err <= float(label_check["f_tol_pu"])
    )
    p_bat = frame[[f"P_bat_{i + 1}" for i in range(n_dg)]].to_numpy(float)
    return {
        "points": int(len(frame)),
        "rows_shedding": int((frame["shed_kW"] > 1e-6).sum()),
        "rows_curtailment": int((frame["curtail_kW"] > 1e-6).sum()),
        "label_within_tolerance_pct": float(100.0 * within.mean()) if len(frame) else float("nan"),
        "label_p_inv_err_max_kw": float(p_err.max()) if len(frame) else float("nan"),
        "label_f_err_max_pu": float(f_err.max()) if len(frame) else float("nan"),
        "p_bat_spread_mean_kw": float(np.ptp(p_bat, axis=1).mean()) if len(frame) else float("nan"),
        "f_min_pu": float(frame["f"].min()) if len(frame) else float("nan"),
        "f_max_pu": float(frame["f"].max()) if len(frame) else float("nan"),
    }


def _limit_excess(frame: pd.DataFrame, dt_h: float) -> dict[str, Any]:
    """Use of the soft limits' slacks: steps and size beyond the pairwise SoC limit [%], steps
    and energy beyond the sharing limit [kWh]."""
    out: dict[str, Any] = {}
    if "dsoc_excess_pct" in frame:
        dsoc = frame["dsoc_excess_pct"].to_numpy(float)
        out["dsoc_limit_excess"] = {
            "steps_flagged": int((dsoc > 1e-9).sum()),
            "max_pct": float(dsoc.max()) if len(dsoc) else 0.0,
        }
    if "sharing_excess_kW" in frame:
        sharing = frame["sharing_excess_kW"].to_numpy(float)
        out["sharing_limit_excess"] = {
            "steps_flagged": int((sharing > 1e-6).sum()),
            "energy_kWh": float(sharing.sum() * dt_h),
        }
    return out


def soc_rebalancing(
    spread_pp: np.ndarray, step_hours: float, threshold_pp: float = 1.0
) -> dict[str, float | None]:
    """How long the batteries take to rebalance: the first time the SoC spread is below
    ``threshold_pp``.

    Parameters
    ----------
    spread_pp : numpy.ndarray
        ``max_i SoC_i - min_i SoC_i`` after each step [percentage points].
    step_hours : float
        Step length [h].
    threshold_pp : float
        The spread that counts as balanced [pp].

    Returns
    -------
    dict
        ``spread_first_pp`` (after the first step), ``threshold_pp``, ``time_h`` (the end of
        the first step below the threshold, ``None`` if the spread never falls below it) and
        ``spread_max_after_pp`` (the largest spread from then on, ``None`` likewise).
    """
    spread = np.asarray(spread_pp, dtype=float)
    below = np.flatnonzero(spread < threshold_pp)
    first = int(below[0]) if below.size else None
    return {
        "spread_first_pp": float(spread[0]) if spread.size else float("nan"),
        "threshold_pp": float(threshold_pp),
        "time_h": None if first is None else float((first + 1) * step_hours),
        "spread_max_after_pp": None if first is None else float(spread[first:].max()),
    }
