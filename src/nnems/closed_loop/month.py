"""The month in closed loop, judged: per controller, the regret against the OPF, loop stability
and SoC drift (docs/stages/closed_loop.md)."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from nnems.grid.battery import Battery
from nnems.grid.microgrid import sharing_error_pct
from nnems.opf.summary import soc_rebalancing

__all__ = [
    "month_metrics",
    "month_metrics_under_opf_limits",
    "month_summary",
    "month_table",
    "soc_spread",
]


def _cols(prefix: str, n_dg: int) -> list[str]:
    return [f"{prefix}_{i}" for i in range(1, n_dg + 1)]


def soc_spread(frame: pd.DataFrame) -> np.ndarray:
    """``max_i SoC_i - min_i SoC_i`` per step [percentage points]."""
    soc = frame[[c for c in frame.columns if re.fullmatch(r"SoC_\d+", str(c))]]
    values = soc.to_numpy(dtype=float)
    return values.max(axis=1) - values.min(axis=1)


def month_metrics(
    frame: pd.DataFrame,
    *,
    battery: Battery,
    f_band: tuple[float, float],
    v_band: tuple[float, float],
    penalties: tuple[float, float],
    reference: pd.DataFrame | None = None,
    sharing_min_p_avg_kw: float = 0.1,
    rating_kva: Sequence[float] | None = None,
    limit_tol_pct: float = 1e-3,
    violation_eps: float = 1e-6,
    sharing_max_pct: float | None = None,
    rebalancing_threshold_pp: float = 1.0,
) -> dict[str, Any]:
    """Figures of merit of one month in closed loop, and its regret against a reference.

    Parameters
    ----------
    frame : pandas.DataFrame
        A :func:`closed_loop_month` or :func:`opf_month` frame.
    battery : Battery
        For the SoC limits.
    f_band, v_band : tuple of float
        Admissible frequency and voltage [p.u.].
    penalties : tuple of float
        The OPF's curtailment and shedding weights (objective units per kW).
    reference : pandas.DataFrame, optional
        The OPF's month on the same steps: the regret is measured against it.
    sharing_min_p_avg_kw : float
        Below this mean inverter power the sharing error is undefined (not counted) [kW].
    rating_kva : sequence of float, optional
        The DGs' ratings [kVA]; the sharing error is against each rated share (default:
        equal ratings).
    limit_tol_pct : float
        A SoC within this of a limit counts as at the limit [%].
    violation_eps : float
        Band violations are counted above this [p.u.].
    sharing_max_pct : float, optional
        The power-sharing limit epsilon [%]: steps beyond it are counted.
    rebalancing_threshold_pp : float
        The SoC spread that counts as rebalanced [pp] (``rebalancing``).

    Returns
    -------
    dict
        ``soc_spread_pct`` (max, mean, final, p99), ``soc_final_pct``, ``soc_range_pct``,
        ``time_at_soc_limits`` (share of steps with any SoC at its min or max),
        ``curtailed_kWh``, ``shed_kWh``, ``unbalanced_kWh``, ``sharing_error_pct`` (mean,
        max), ``violations`` (steps with f or V outside their bands), ``loop`` (converged
        share, iterations, gain max / median / share below one), ``objective_mean`` (the
        OPF objective without its tie-break, per step: ``sum_{i<j} |SoC_i - SoC_j| + w_c
        curtail + w_s shed``) and, with a reference, ``regret``: ``soc_spread_mean_pp``
        (difference of the mean spreads), ``soc_spread_max_excess_pp`` (largest
        ``spread - spread_ref`` over the steps), ``share_within_1pp`` and
        ``objective_mean`` (difference of the per-step objectives).
    """
    n_dg = sum(1 for c in frame.columns if c.startswith("P_inv_"))
    dt_h = float(frame.attrs.get("step_hours", 5.0 / 60.0))
    spread = soc_spread(frame)
    soc = frame[_cols("SoC", n_dg)].to_numpy(dtype=float)
    at_min = (soc <= battery.soc_min_pct + limit_tol_pct).any(axis=1)
    at_max = (soc >= battery.soc_max_pct - limit_tol_pct).any(axis=1)
    p_inv = frame[_cols("P_inv", n_dg)].to_numpy(dtype=float)
    defined = np.abs(p_inv.mean(axis=1)) >= sharing_min_p_avg_kw
    rating = np.ones(n_dg) if rating_kva is None else np.asarray(rating_kva, dtype=float)
    sharing = sharing_error_pct(p_inv[defined], rating)
    f = frame["f"].to_numpy(dtype=float)
    f_out = (f < f_band[0] - violation_eps) | (f > f_band[1] + violation_eps)
    v_out = (frame["V_min"].to_numpy() < v_band[0] - violation_eps) | (
        frame["V_max"].to_numpy() > v_band[1] + violation_eps
    )
    pairs = [(i, j) for i in range(n_dg) for j in range(i + 1, n_dg)]
    pairwise = sum(np.abs(soc[:, i] - soc[:, j]) for i, j in pairs)
    objective = (
        pairwise
        + penalties[0] * frame["curtail_kW"].to_numpy()
        + penalties[1] * frame["shed_kW"].to_numpy()
    )
    gain = frame["loop_gain"].to_numpy(dtype=float)
    finite_gain = gain[np.isfinite(gain)]
    metrics: dict[str, Any] = {
        "steps": len(frame),
        "step_hours": dt_h,
        "soc_spread_pct": {
            "max": float(spread.max()),
            "mean": float(spread.mean()),
            "p99": float(np.quantile(spread, 0.99)),
            "final": float(spread[-1]),
        },
        "soc_final_pct": soc[-1].tolist(),
        "soc_range_pct": [float(soc.min()), float(soc.max())],
        "time_at_soc_limits": {
            "share_any_at_min": float(at_min.mean()),
            "share_any_at_max": float(at_max.mean()),
            "hours_any_at_limit": float((at_min | at_max).sum() * dt_h),
        },
        "curtailed_kWh": float(frame["curtail_kW"].sum() * dt_h),
        "shed_kWh": float(frame["shed_kW"].sum() * dt_h),
        "unbalanced_kWh": float(frame["unbalanced_kW"].sum() * dt_h),
        "p_bat_kW": {
            "min": float(frame[_cols("P_bat", n_dg)].to_numpy().min()),
            "max": float(frame[_cols("P_bat", n_dg)].to_numpy().max()),
        },
        "sharing_error_pct": {
            "mean": float(sharing.mean()) if sharing.size else float("nan"),
            "max": float(sharing.max()) if sharing.size else float("nan"),
            "steps_undefined": int((~defined).sum()),
        },
        "violations": {
            "f_steps": int(f_out.sum()),
            "v_steps": int(v_out.sum()),
            "f_range_pu": [float(f.min()), float(f.max())],
            "v_range_pu": [float(frame["V_min"].min()), float(frame["V_max"].max())],
        },
        "loop": {
            "share_converged": float(frame["loop_converged"].mean()),
            "iterations_mean": float(frame["loop_iterations"].mean()),
            "iterations_max": int(frame["loop_iterations"].max()),
            "gain_max": float(finite_gain.max()) if finite_gain.size else None,
            "gain_median": float(np.median(finite_gain)) if finite_gain.size else None,
            "share_gain_below_1": float((finite_gain < 1.0).mean()) if finite_gain.size else None,
            "steps_gain_not_finite": int((~np.isfinite(gain)).sum()),
        },
        "objective_mean": float(objective.mean()),
        "rebalancing": soc_rebalancing(spread, dt_h, rebalancing_threshold_pp),
        # A step whose power flow failed has no voltage or sharing to judge.
        "power_flow_failed_steps": (
            int(frame["pf_failed"].fillna(False).astype(bool).sum()) if "pf_failed" in frame else 0
        ),
        "limits": {
            "v_excess_max_pu": max(0.0, float(frame["V_max"].max()) - v_band[1]),
            "sharing_beyond_limit_steps": (
                int((sharing > sharing_max_pct + limit_tol_pct).any(axis=-1).sum())
                if sharing_max_pct is not None
                else None
            ),
            "sharing_excess_max_pct": (
                max(0.0, float(sharing.max()) - sharing_max_pct)
                if sharing_max_pct is not None and sharing.size
                else None
            ),
        },
    }
    if reference is not None:
        if len(reference) != len(frame):
            raise ValueError("the reference month has a different number of steps")
        ref_spread = soc_spread(reference)
        ref_soc = reference[_cols("SoC", n_dg)].to_numpy(dtype=float)
        ref_pairwise = sum(np.abs(ref_soc[:, i] - ref_soc[:, j]) for i, j in pairs)
        ref_objective = (
            ref_pairwise
            + penalties[0] * reference["curtail_kW"].to_numpy()
            + penalties[1] * reference["shed_kW"].to_numpy()
        )
        excess = spread - ref_spread
        ref_rebalanced = soc_rebalancing(ref_spread, dt_h, rebalancing_threshold_pp)["time_h"]
        own_rebalanced = metrics["rebalancing"]["time_h"]
        after = int(round(ref_rebalanced / dt_h)) - 1 if ref_rebalanced is not None else None
        # spread - spread_ref once both have rebalanced (None where either never does).
        excess_after = (
            excess[max(after, int(round(own_rebalanced / dt_h)) - 1) :]
            if after is not None and own_rebalanced is not None
            else None
        )
        metrics["rebalancing_vs_reference"] = {
            "reference_time_h": ref_rebalanced,
            "time_ratio": (
                own_rebalanced / ref_rebalanced
                if own_rebalanced is not None and ref_rebalanced
                else None
            ),
            # Once both have rebalanced: the largest |spread - spread_ref|, and the largest
            # spread - spread_ref (how much less balanced; negative: better balanced throughout).
            "max_abs_diff_after_pp": (
                float(np.abs(excess_after).max()) if excess_after is not None else None
            ),
            "max_excess_after_pp": float(excess_after.max()) if excess_after is not None else None,
        }
        metrics["regret"] = {
            "soc_spread_mean_pp": float(spread.mean() - ref_spread.mean()),
            "soc_spread_max_excess_pp": float(excess.max()),
            "share_within_1pp": float((excess <= 1.0).mean()),
            "first_step_beyond_1pp": int(np.argmax(excess > 1.0)) if (excess > 1.0).any() else None,
            "objective_mean": float(objective.mean() - ref_objective.mean()),
            "shed_kWh": float((frame["shed_kW"].sum() - reference["shed_kW"].sum()) * dt_h),
            "curtailed_kWh": float(
                (frame["curtail_kW"].sum() - reference["curtail_kW"].sum()) * dt_h
            ),
        }
    return metrics


def month_metrics_under_opf_limits(
    frame: pd.DataFrame,
    *,
    battery: Battery,
    rating_kva: Sequence[float],
    opf: Mapping[str, Any],
    reference: pd.DataFrame | None = None,
    rebalancing_threshold_pp: float = 1.0,
) -> dict[str, Any]:
    """:func:`month_metrics` judged by the limits and the objective of the ``opf`` section
    (its f and V bands, sharing limit and penalties), as every controller's month is."""
    return month_metrics(
        frame,
        battery=battery,
        f_band=(opf["f_min_pu"], opf["f_max_pu"]),
        v_band=(opf["v_min_pu"], opf["v_max_pu"]),
        penalties=(
            opf["penalties"]["curtailment_per_kw"],
            opf["penalties"]["shedding_per_kw"],
        ),
        reference=reference,
        rating_kva=rating_kva,
        sharing_max_pct=opf["sharing_error_max_pct"],
        rebalancing_threshold_pp=rebalancing_threshold_pp,
    )


def month_summary(
    frames: Mapping[str, pd.DataFrame],
    *,
    battery: Battery,
    rating_kva: Sequence[float],
    opf: Mapping[str, Any],
    drift_target_pp: float,
    rebalancing_threshold_pp: float = 1.0,
) -> dict[str, Any]:
    """The month's metrics per controller, the regret against the OPF, stability, drift.

    Parameters
    ----------
    frames : mapping
        Controller name -> its month (:mod:`nnems.closed_loop.quasi_static`); ``"opf"``, when
        present, is the reference of the regret and the drift.
    battery : Battery
        The SoC limits.
    rating_kva : sequence of float
        The DGs' ratings (the sharing error is against each rated share) [kVA].
    opf : mapping
        The ``opf`` section: the f and V bands and the penalties of the objective.
    drift_target_pp : float
        The largest SoC spread above the OPF's that meets the target [pp].
    rebalancing_threshold_pp : float
        The SoC spread that counts as rebalanced [pp].
    """
    reference = frames.get("opf")
    summary: dict[str, Any] = {"controllers": {}}
    for name, frame in frames.items():
        metrics = month_metrics_under_opf_limits(
            frame,
            battery=battery,
            rating_kva=rating_kva,
            opf=opf,
            reference=reference if name != "opf" else None,
            rebalancing_threshold_pp=rebalancing_threshold_pp,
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
    target = drift_target_pp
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
