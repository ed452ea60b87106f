"""Figures of merit of a closed-loop simulation (frames of ``nnems.closed_loop.dynamics.simulate``).

How well a controller balances the batteries, read from one trace:

- the spread of P_bat across DGs, ``max_i P_bat_i - min_i P_bat_i`` [kW], averaged over the
  second before the controller acts and over a window after it has settled, and their
  relative reduction;
- the slope of ``max_i |SoC_dif_i|`` [%/s] (least-squares line), before and after;
- the settling time of the spread after the enable instant;
- the spread just before and just after a load step;
- frequency and voltage extremes.

A window ``[a, b)`` holds the samples with ``a <= t < b`` (the last window of the trace
also holds its final sample).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "balancing_metrics",
    "case_metrics",
    "p_bat_spread",
    "settling_time",
    "summarise_cases",
    "window_mean",
]

# Window edges are compared with this slack, so that samples at k * dt computed in floating
# point fall on the intended side [s].
_T_EPS = 1e-9


def _dg_columns(frame: pd.DataFrame, prefix: str) -> list[str]:
    columns = [name for name in frame.columns if name.startswith(f"{prefix}_")]
    numbered = [name for name in columns if name.removeprefix(f"{prefix}_").isdigit()]
    if not numbered:
        raise KeyError(f"the frame has no {prefix}_1..n columns")
    return sorted(numbered, key=lambda name: int(name.removeprefix(f"{prefix}_")))


def p_bat_spread(frame: pd.DataFrame) -> pd.Series:
    """Spread of the battery powers across DGs, ``max_i P_bat_i - min_i P_bat_i``.

    Batteries of unequal energy (``frame.attrs["battery_energy_kwh"]``, one per DG) keep
    their SoCs together when their powers are in proportion to their energy, so each power
    is first scaled to a battery of the mean energy, ``P_bat_i E_mean / E_i``; with equal
    batteries the spread is that of the powers themselves.

    Parameters
    ----------
    frame : pandas.DataFrame
        Columns ``P_bat_1..n`` [kW].

    Returns
    -------
    pandas.Series
        Spread [kW], on the frame's index.
    """
    p_bat = frame[_dg_columns(frame, "P_bat")]
    energy = np.asarray(frame.attrs.get("battery_energy_kwh") or [1.0], dtype=float)
    if not np.all(energy == energy[0]):
        p_bat = p_bat * (energy.mean() / energy)
    return p_bat.max(axis=1) - p_bat.min(axis=1)


def _mask(t: np.ndarray, start: float, stop: float) -> np.ndarray:
    inside = (t >= start - _T_EPS) & (t < stop - _T_EPS)
    if stop >= t[-1] - _T_EPS:
        inside |= np.isclose(t, t[-1], rtol=0.0, atol=_T_EPS) & (t >= start - _T_EPS)
    return inside


def window_mean(t: np.ndarray, values: np.ndarray, start: float, stop: float) -> float:
    """Mean of ``values`` over the samples with ``start <= t < stop``.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times [s], increasing.
    values : numpy.ndarray
        Samples, same length as ``t``.
    start, stop : float
        Window [s]; a window that reaches the last sample includes it.

    Returns
    -------
    float
        The mean; NaN for an empty window.
    """
    inside = _mask(np.asarray(t, dtype=float), start, stop)
    return float(np.mean(values[inside])) if inside.any() else float("nan")


def _slope(t: np.ndarray, values: np.ndarray, start: float, stop: float) -> float:
    inside = _mask(t, start, stop)
    if inside.sum() < 2:
        return float("nan")
    return float(np.polyfit(t[inside], values[inside], 1)[0])


def settling_time(
    t: np.ndarray,
    values: np.ndarray,
    start: float,
    stop: float,
    *,
    initial: float,
    final: float,
    band_frac: float = 0.10,
    band_floor: float = 1e-3,
) -> float:
    """Time after ``start`` from which ``values`` stay within a band around ``final``.

    The band is ``max(band_frac |initial - final|, band_floor)`` wide on either side: a
    fraction of the change, as for a step response (a band relative to ``final`` alone
    would vanish when the controller balances perfectly).

    Parameters
    ----------
    t : numpy.ndarray
        Sample times [s], increasing.
    values : numpy.ndarray
        Samples.
    start, stop : float
        The horizon [s]: from the step to the end of the settled stretch.
    initial, final : float
        Value before the step and settled value, in the units of ``values``.
    band_frac : float
        Half-width of the band as a fraction of ``|initial - final|`` [-].
    band_floor : float
        Smallest half-width, in the units of ``values``.

    Returns
    -------
    float
        Settling time [s]: 0 if the values never leave the band, NaN if they are outside it
        at the last sample of the horizon.
    """
    t = np.asarray(t, dtype=float)
    inside = _mask(t, start, stop)
    times = t[inside]
    band = max(band_frac * abs(initial - final), band_floor)
    outside = np.abs(np.asarray(values, dtype=float)[inside] - final) > band
    if not outside.any():
        return 0.0
    last_out = int(np.flatnonzero(outside)[-1])
    if last_out == times.size - 1:
        return float("nan")
    return float(times[last_out + 1] - start)


def balancing_metrics(
    frame: pd.DataFrame,
    enable_t_s: float | None = None,
    *,
    load_step_t_s: float | None = None,
    before_window_s: float = 1.0,
    settle_s: float = 5.0,
    load_step_settle_s: float = 2.0,
    final_window_s: float = 1.0,
    band_frac: float = 0.10,
) -> dict[str, float]:
    """Balancing figures of merit of one simulated case.

    Parameters
    ----------
    frame : pandas.DataFrame
        A ``simulate`` frame: ``t`` [s], ``f``, ``V_min``, ``V_max`` [p.u.], ``P_bat_i``
        [kW], ``SoC_dif_i`` [%].
    enable_t_s : float, optional
        When the controller acts [s]; default ``frame.attrs["enable_t_s"]``.
    load_step_t_s : float, optional
        Time of a load step [s]; default ``frame.attrs.get("load_step_t_s")``. With a load
        step, the "after" window and the settling horizon end at it.
    before_window_s : float
        Length of the window before the enable instant (and before the load step) [s].
    settle_s : float
        The "after" window starts this long after the enable instant [s].
    load_step_settle_s : float
        The window after the load step starts this long after it and lasts
        ``before_window_s`` [s].
    final_window_s : float
        The settled spread is the mean over this last stretch of the settling horizon [s].
    band_frac : float
        Settling band as a fraction of the change of the spread [-].

    Returns
    -------
    dict of str to float
        ``spread_before_kw``: mean P_bat spread over ``[enable - before_window_s, enable)``;
        ``spread_after_kw``: over ``[enable + settle_s, end)``, where ``end`` is the load
        step or the last sample; ``spread_reduction_pct``: ``100 (before - after) / before``;
        ``soc_dif_slope_before_pct_per_s`` and ``soc_dif_slope_after_pct_per_s``: slopes of
        ``max_i |SoC_dif_i|`` over the same windows; ``settling_time_s``: of the spread,
        after the enable instant, within ``band_frac`` of its change around the mean over
        the last ``final_window_s`` before ``end``; with a load step,
        ``spread_before_load_step_kw`` over ``[t_ls - before_window_s, t_ls)`` and
        ``spread_after_load_step_kw`` over ``[t_ls + load_step_settle_s,
        t_ls + load_step_settle_s + before_window_s)``; ``f_min``, ``f_max``, ``v_min``,
        ``v_max`` [p.u.] over the whole trace.

    Raises
    ------
    ValueError
        If no enable time is given or stored in the frame.
    """
    if enable_t_s is None:
        enable_t_s = frame.attrs.get("enable_t_s")
    if enable_t_s is None:
        raise ValueError("no enable time: pass enable_t_s or simulate a case with one")
    if load_step_t_s is None:
        load_step_t_s = frame.attrs.get("load_step_t_s")
    t = frame["t"].to_numpy(dtype=float)
    spread = p_bat_spread(frame).to_numpy()
    soc_dif_max = frame[_dg_columns(frame, "SoC_dif")].abs().max(axis=1).to_numpy()
    end = float(t[-1]) if load_step_t_s is None else float(load_step_t_s)

    before = (enable_t_s - before_window_s, enable_t_s)
    after = (enable_t_s + settle_s, end)
    spread_before = window_mean(t, spread, *before)
    spread_after = window_mean(t, spread, *after)
    final = window_mean(t, spread, end - final_window_s, end)
    metrics: dict[str, float] = {
        "spread_before_kw": spread_before,
        "spread_after_kw": spread_after,
        "spread_reduction_pct": 100.0 * (spread_before - spread_after) / spread_before
        if spread_before != 0.0
        else float("nan"),
        "soc_dif_slope_before_pct_per_s": _slope(t, soc_dif_max, *before),
        "soc_dif_slope_after_pct_per_s": _slope(t, soc_dif_max, *after),
        "settling_time_s": settling_time(
            t,
            spread,
            enable_t_s,
            end,
            initial=spread_before,
            final=final,
            band_frac=band_frac,
        ),
    }
    if load_step_t_s is not None:
        metrics["spread_before_load_step_kw"] = window_mean(
            t, spread, load_step_t_s - before_window_s, load_step_t_s
        )
        start = load_step_t_s + load_step_settle_s
        metrics["spread_after_load_step_kw"] = window_mean(
            t, spread, start, start + before_window_s
        )
    metrics["f_min"] = float(frame["f"].min())
    metrics["f_max"] = float(frame["f"].max())
    metrics["v_min"] = float(frame["V_min"].min())
    metrics["v_max"] = float(frame["V_max"].max())
    return metrics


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
